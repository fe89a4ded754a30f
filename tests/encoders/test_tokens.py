"""The frozen encoder gives the policy fixed, well-described tokens, and the FTR cache gives the same
windows as re-encoding every frame, for envs that start and end episodes at different steps."""

import logging

import pytest
import torch

from tests.conftest import TINY_AGGREGATOR
from vggtdp.encoders.tokens import FrameTokenCache, FrozenVGGTEncoder, build_frozen_encoder, encode_windows


TINY = TINY_AGGREGATOR
V = 3  # camera views
PATCHES = (28 // 14) ** 2


def tiny_encoder(seed=0, **options) -> FrozenVGGTEncoder:
    return build_frozen_encoder(TINY, checkpoint=None, seed=seed, **options)


def random_frames(n, views=V, size=28, generator=None):
    return torch.randint(0, 256, (n, views, size, size, 3), dtype=torch.uint8, generator=generator)


class TestFrozen:
    def test_no_parameter_requires_grad_and_no_graph_is_built(self):
        encoder = tiny_encoder()
        assert not any(p.requires_grad for p in encoder.parameters())
        tokens = encoder(random_frames(1))
        assert not tokens.requires_grad and tokens.grad_fn is None

    def test_stays_in_eval_mode_after_train(self):
        encoder = tiny_encoder()
        parent = torch.nn.Sequential(encoder)
        parent.train()
        assert not encoder.training
        assert not any(m.training for m in encoder.modules())

    def test_random_weights_are_announced_loudly(self, caplog):
        with caplog.at_level(logging.WARNING):
            encoder = tiny_encoder(seed=3)
        assert encoder.weights == "random-seed-3"
        assert "RANDOM WEIGHTS" in caplog.text

    def test_same_seed_same_weights_and_callers_rng_untouched(self):
        torch.manual_seed(123)
        expected_next = torch.rand(1)
        torch.manual_seed(123)
        a, b = tiny_encoder(seed=5), tiny_encoder(seed=5)
        assert torch.equal(torch.rand(1), expected_next)
        for pa, pb in zip(a.parameters(), b.parameters()):
            assert torch.equal(pa, pb)

    def test_checkpoint_weights_are_identified_by_file_hash(self, tmp_path):
        source = tiny_encoder(seed=1)
        path = tmp_path / "model.pt"
        torch.save({"aggregator." + k: v for k, v in source.aggregator.state_dict().items()}, path)
        loaded = build_frozen_encoder(TINY, checkpoint=str(path))
        assert loaded.weights.startswith("sha256:") and len(loaded.weights) == 7 + 64
        frames = random_frames(1)
        assert torch.equal(loaded(frames), source(frames))


class TestTokenSelection:
    def test_camera_token_and_patches_by_default(self):
        encoder = tiny_encoder()
        tokens = encoder(random_frames(2))
        assert tokens.shape == (2, V, 1 + PATCHES, 64) == (2, V, encoder.num_tokens, encoder.token_dim)
        assert tokens.dtype == torch.float32

    def test_with_register_tokens(self):
        encoder = tiny_encoder(keep_register_tokens=True)
        assert encoder(random_frames(2)).shape == (2, V, 1 + 4 + PATCHES, 64)

    def test_selection_is_camera_then_patches_of_the_chosen_layer(self):
        plain, full = tiny_encoder(layer=0), tiny_encoder(layer=0, keep_register_tokens=True)
        frames = random_frames(1)
        a, b = plain(frames), full(frames)
        torch.testing.assert_close(a[..., :1, :], b[..., :1, :])
        torch.testing.assert_close(a[..., 1:, :], b[..., 5:, :])
        assert not torch.allclose(a, tiny_encoder(layer=1)(frames))

    def test_uint8_channels_last_equals_float_channels_first(self):
        encoder = tiny_encoder()
        frames = random_frames(1)
        as_float = frames.permute(0, 1, 4, 2, 3).float() / 255
        torch.testing.assert_close(encoder(frames), encoder(as_float))

    def test_numpy_frames_as_read_from_zarr(self):
        encoder = tiny_encoder()
        frames = random_frames(1)
        torch.testing.assert_close(encoder(frames.numpy()), encoder(frames))

    def test_other_sizes_are_resized(self):
        encoder = tiny_encoder(image_size=42)
        assert encoder(random_frames(1, size=64)).shape == (1, V, 1 + 9, 64)
        with pytest.raises(ValueError, match="image_size"):
            tiny_encoder(image_size=40)

    def test_storage_dtype(self):
        assert tiny_encoder().encode_for_storage(random_frames(1)).dtype == torch.float16

    def test_bf16_stays_close_to_fp32(self):
        frames = random_frames(1)
        fp32, bf16 = tiny_encoder(dtype="fp32")(frames), tiny_encoder(dtype="bf16")(frames)
        assert bf16.dtype == torch.float32
        torch.testing.assert_close(bf16, fp32, atol=0.1, rtol=0.05)


def test_joint_and_separate_views_have_the_same_shape_but_differ():
    frames = random_frames(2)
    joint = tiny_encoder(view_mode="joint")(frames)
    separate = tiny_encoder(view_mode="separate")(frames)
    assert joint.shape == separate.shape
    # Only in joint mode does global attention mix the views (and views 1.. get camera slot 1).
    assert not torch.allclose(joint, separate, atol=1e-6)
    single = tiny_encoder(view_mode="separate")(frames[:, 1:2])
    torch.testing.assert_close(separate[:, 1:2], single)  # separate: a view's tokens ignore the others


class TestFingerprint:
    BASE = dict(layer=-1, image_size=28, view_mode="joint", dtype="fp32")

    def fingerprint(self, seed=0, **changes):
        return tiny_encoder(seed=seed, **{**self.BASE, **changes}).fingerprint_hash()

    def test_same_settings_same_hash(self):
        assert self.fingerprint() == self.fingerprint()
        assert self.fingerprint(layer=-1) == self.fingerprint(layer=1)  # same layer, two spellings

    @pytest.mark.parametrize("change", [dict(layer=0), dict(image_size=42), dict(view_mode="separate"),
                                        dict(dtype="bf16"), dict(keep_register_tokens=True), dict(seed=1)])
    def test_anything_that_changes_tokens_changes_the_hash(self, change):
        assert self.fingerprint(**change) != self.fingerprint()

    def test_fingerprint_describes_the_encoder(self):
        fp = tiny_encoder(seed=2, **self.BASE).fingerprint()
        assert fp["arch"]["embed_dim"] == 32 and fp["weights"] == "random-seed-2"
        assert fp["layer"] == 1 and fp["tokens"] == "camera+patches" and fp["dtype"] == "fp32"


class TestFrameTokenCache:
    T = 3

    def test_staggered_episodes_match_full_recomputation(self):
        """3 envs; env 1 resets at step 2, env 2 starts late and resets again, env 0 runs on."""
        encoder = tiny_encoder()
        cache = FrameTokenCache(encoder, n_obs_steps=self.T, batch_size=3)
        generator = torch.Generator().manual_seed(0)
        history = {0: [], 1: [], 2: []}  # frames since each env's last reset
        schedule = [  # (envs stepped, envs reset before this step)
            ([0, 1], []), ([0, 1], []), ([0, 1, 2], [1]), ([2, 0, 1], []),
            ([0, 1, 2], []), ([1, 2], [2]), ([0, 1, 2], [0]), ([0, 1, 2], []),
        ]
        for envs, resets in schedule:
            cache.reset(resets)
            for e in resets:
                history[e] = []
            frames = random_frames(len(envs), generator=generator)
            windows = cache.push(frames, env_indices=envs)

            for e, frame in zip(envs, frames):
                history[e].append(frame)
            expected = []
            for e in envs:  # Diffusion Policy padding: repeat the first frame at episode start
                frames_e = history[e][-self.T:]
                expected.append(torch.stack([frames_e[0]] * (self.T - len(frames_e)) + frames_e))
            reference = encode_windows(encoder, torch.stack(expected))
            assert windows.shape == (len(envs), self.T, V, 1 + PATCHES, 64)
            torch.testing.assert_close(windows, reference, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(cache.window(envs), windows)

    def test_first_frame_after_reset_fills_the_window(self):
        encoder = tiny_encoder()
        cache = FrameTokenCache(encoder, n_obs_steps=self.T, batch_size=2)
        cache.push(random_frames(2))
        cache.push(random_frames(2))
        cache.reset([1])
        with pytest.raises(RuntimeError, match="no frame"):
            cache.window()
        frames = random_frames(2)
        windows = cache.push(frames)
        first = encoder(frames[1:])[0]
        for t in range(self.T):
            torch.testing.assert_close(windows[1, t], first)
        assert not torch.allclose(windows[0, 0], windows[0, -1])  # env 0 kept its history

    def test_offloaded_cache_gives_the_same_windows(self):
        encoder = tiny_encoder()
        plain = FrameTokenCache(encoder, n_obs_steps=2, batch_size=2)
        offloaded = FrameTokenCache(encoder, n_obs_steps=2, batch_size=2, offload_to_cpu=True)
        for _ in range(3):
            frames = random_frames(2)
            torch.testing.assert_close(offloaded.push(frames), plain.push(frames))

    def test_bad_env_indices(self):
        cache = FrameTokenCache(tiny_encoder(), n_obs_steps=2, batch_size=2)
        with pytest.raises(ValueError, match="out of range"):
            cache.push(random_frames(1), env_indices=[2])
        with pytest.raises(ValueError, match="duplicates"):
            cache.push(random_frames(2), env_indices=[0, 0])
        with pytest.raises(ValueError, match="2 frames for 1 envs"):
            cache.push(random_frames(2), env_indices=[0])
