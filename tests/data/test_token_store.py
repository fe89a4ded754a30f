import re

import numpy as np
import pytest
import torch
import zarr

from tests.conftest import write_synthetic_demos
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import TokenStoreError, open_token_store, precompute_tokens, shift_frames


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


def test_shifted_views_are_the_views_moved_by_at_most_max_px_with_their_edges_repeated():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(5, 3, 12, 12, 3), dtype=np.uint8)
    shifted = shift_frames(frames, 2, np.random.default_rng(1))
    assert shifted.shape == frames.shape and shifted.dtype == np.uint8
    padded = np.pad(frames, ((0, 0), (0, 0), (2, 2), (2, 2), (0, 0)), mode="edge")
    offsets = set()
    for i in range(5):
        for v in range(3):
            found = [(y, x) for y in range(5) for x in range(5)
                     if np.array_equal(padded[i, v, y:y + 12, x:x + 12], shifted[i, v])]
            assert found, f"view {i},{v} is not a shift of at most 2 px"
            offsets.add(found[0])
    assert len(offsets) > 1  # each view draws its own shift


def test_shifted_copies_sit_beside_the_unshifted_tokens_which_they_leave_unchanged(tmp_path, stores):
    demos, plain = stores
    tokens = tmp_path / "shifted" / "reach-v3.zarr"
    precompute_tokens(PixelEncoder(), demos, ["corner2"], tokens, batch_size=8, chunk_steps=16, shifted_copies=2,
                      shift_px=2, progress=False)
    store = open_token_store(tokens, demos=demos, shifted_copies=2)
    assert store["tokens_shifted"].shape == (34, 2, 1, 3, 8)
    assert np.array_equal(store["tokens"][:], open_token_store(plain)["tokens"][:])
    assert not np.array_equal(store["tokens_shifted"][:, 0], store["tokens"][:])
    assert store.attrs["shifted_copies"] == 2 and store.attrs["shift_px"] == 2


def test_a_training_batch_draws_each_frame_from_one_of_its_copies_and_other_batches_see_the_unshifted(tmp_path):
    demos = open_demo_store(write_synthetic_demos(tmp_path / "demos" / "reach-v3.zarr"))
    tokens = tmp_path / "tokens" / "reach-v3.zarr"
    precompute_tokens(PixelEncoder(), demos, ["corner2"], tokens, batch_size=8, chunk_steps=16, shifted_copies=2,
                      shift_px=2, progress=False)
    data = WindowDataset(demos, ("tokens",), horizon=4, n_obs_steps=2, n_action_steps=2, tokens_path=tokens,
                         shifted_copies=2)
    indices = torch.arange(len(data))
    plain = data.batch(indices)["obs"]["tokens"]
    frames = data.windows[indices][:, :2]
    assert torch.equal(plain, data.arrays["tokens"][frames])
    torch.manual_seed(0)
    augmented = data.batch(indices, augment=True)["obs"]["tokens"]
    copies = torch.cat([data.arrays["tokens"][:, None], data.shifted_tokens], dim=1)[frames]  # [B, To, 3, ...]
    drawn = (augmented[:, :, None] == copies).flatten(3).all(-1)  # which copy each frame equals
    assert drawn.any(-1).all(), "every frame's tokens are one of its copies"
    assert drawn[..., 1:].any() and drawn[..., 0].any(), "some frames shifted, some not"
    assert torch.equal(data.arrays["tokens"][frames], plain), "augmenting never writes the stored tokens"


def test_a_store_with_other_shifted_copies_than_the_params_is_refused_naming_the_key(stores):
    demos, tokens = stores  # written without copies
    with pytest.raises(TokenStoreError, match=r"holds 0 shifted copies of the tokens, but augment.shifted_copies "
                                              r"is 3; rerun `dvc repro tokens@reach-v3`"):
        WindowDataset(demos, ("tokens",), horizon=4, n_obs_steps=2, n_action_steps=2, tokens_path=tokens,
                      shifted_copies=3)
