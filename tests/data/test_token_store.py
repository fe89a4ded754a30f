import re

import pytest
import zarr

from tests.conftest import write_synthetic_demos
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import TokenStoreError, open_token_store, precompute_tokens


class PixelEncoder:
    """Stands in for the frozen encoder: a frame's first 24 pixel values as its tokens."""

    num_tokens, token_dim, weights = 3, 8, "random-seed-0"

    def fingerprint(self):
        return {"pixels": 24}

    def fingerprint_hash(self):
        return "pixels24"

    def encode_for_storage(self, frames, dtype):
        b, v = frames.shape[:2]
        return frames.reshape(b, v, -1)[..., :24].reshape(b, v, 3, 8).to(dtype)


@pytest.fixture
def stores(tmp_path):
    demos = open_demo_store(write_synthetic_demos(tmp_path / "demos" / "reach-v3.zarr"))  # 34 frames
    tokens = tmp_path / "tokens" / "reach-v3.zarr"
    precompute_tokens(PixelEncoder(), demos, ["corner2"], tokens, batch_size=8, chunk_steps=16, progress=False)
    return demos, tokens


def _windows(demos, tokens):
    return WindowDataset(demos, ("tokens",), horizon=4, n_obs_steps=2, n_action_steps=2, tokens_path=tokens)


def test_a_written_token_store_opens_for_training(stores):
    demos, tokens = stores
    assert _windows(demos, tokens).arrays["tokens"].shape == (34, 1, 3, 8)


def test_two_swapped_token_chunk_files_are_refused_before_training(stores):
    demos, tokens = stores
    first, last = tokens / "tokens/c/0/0/0/0", tokens / "tokens/c/2/0/0/0"
    a, b = first.read_bytes(), last.read_bytes()
    first.write_bytes(b), last.write_bytes(a)
    with pytest.raises(TokenStoreError, match=rf"token store {re.escape(str(tokens))}: array tokens, chunk "
                                              r"c/0/0/0/0: its bytes differ .*delete it and rerun "
                                              r"`dvc repro tokens@reach-v3`"):
        _windows(demos, tokens)


def test_a_token_store_without_chunk_hashes_is_refused(stores):
    demos, tokens = stores
    del zarr.open_group(tokens, mode="r+").attrs["chunk_sha256"]  # as written before hashes were recorded
    with pytest.raises(TokenStoreError, match="records no chunk hashes .*delete it and rerun `dvc repro tokens@"):
        open_token_store(tokens, demos=demos)


def test_every_token_store_array_carries_a_checksum(stores):
    _, tokens = stores
    for name in ("tokens", "meta/episode_ends"):
        assert isinstance(zarr.open_array(tokens / name, mode="r").metadata.codecs[-1], zarr.codecs.Crc32cCodec)
