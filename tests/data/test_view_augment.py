"""Viewpoint augmentation (demos.view_augment): demo frames also rendered from moved cameras, their tokens, and
training windows drawn from them."""

import dataclasses

import numpy as np
import pytest
import torch

import vggtdp.envs  # noqa: F401
from tests.conftest import TINY_AGGREGATOR
from vggtdp.config import (PROJECT_PARAMS, ConfigError, DemosConfig, EnvConfig, PointCloudConfig, ViewAugmentConfig,
                           parse_params)
from vggtdp.data.demo_store import VIEW_COPIES, open_demo_store
from vggtdp.data.demos import generate_demos
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import TokenStoreError, open_token_store, precompute_tokens
from vggtdp.encoders.tokens import build_frozen_encoder

ENV = EnvConfig(cameras=["corner2", "corner3"], image_size=28)
CLOUD = PointCloudConfig(cameras=["corner2"], num_points=32, presample=512)
PLAIN = DemosConfig(n_episodes=2, max_attempts=6, max_steps=200, stop_after_success=6, min_success_steps=3, workers=1)
COPIES = dataclasses.replace(PLAIN, view_augment=ViewAugmentConfig(copies=2, degrees=10.0, position=0.05))
NOMINAL = [f"data/{kind}/{cam}" for kind in ("rgb", "depth", "extrinsics") for cam in ENV.cameras] + [
    "data/point_cloud", "data/state", "data/proprio", "data/action", "meta/episode_ends", "meta/episode_seeds"]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("views")
    for name, demos in (("plain", PLAIN), ("copies", COPIES)):
        generate_demos("reach-v3", root / name / "reach-v3.zarr", demos=demos, env_cfg=ENV, point_cloud=CLOUD,
                       progress=False)
    return open_demo_store(root / "plain" / "reach-v3.zarr"), open_demo_store(root / "copies" / "reach-v3.zarr")


@pytest.mark.parametrize("change, key", [
    ({"copies": -1}, "demos.view_augment.copies"),
    ({"degrees": 60.0}, "demos.view_augment.degrees"),
    ({"position": -0.1}, "demos.view_augment.position"),
    ({"copies": 2, "degrees": 0.0, "position": 0.0}, "demos.view_augment.copies"),
])
def test_bad_augmentation_params_are_refused_naming_the_key(change, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_params({"demos": {"view_augment": {"copies": 1, **change}}}, defaults=PROJECT_PARAMS)


def test_view_copies_and_shifted_token_copies_together_are_refused():
    with pytest.raises(ConfigError, match=r"augment\.shifted_copies"):
        parse_params({"demos": {"view_augment": {"copies": 1}}, "augment": {"shifted_copies": 1}},
                     defaults=PROJECT_PARAMS)
    with pytest.raises(ConfigError, match=r"train\.view_draw"):
        parse_params({"train": {"view_draw": "episode"}}, defaults=PROJECT_PARAMS)


def test_without_copies_the_store_is_the_layout_before_augmentation_existed(stores):
    plain, _ = stores
    assert VIEW_COPIES.split("/")[1] not in plain.root["data"]
    assert "view_copies" not in plain.attrs and "view_augment" not in plain.attrs["params"]["demos"]
    assert plain.view_copies == 0


def test_copies_leave_the_nominal_frames_equal(stores):
    plain, copies = stores
    for name in NOMINAL:
        np.testing.assert_array_equal(plain[name][:], copies[name][:], err_msg=name)


def test_each_copy_is_another_camera_pose_with_its_own_pixels_and_extrinsics(stores):
    _, store = stores
    n, k = store.n_steps, 2
    assert store.view_copies == k
    for cam in ENV.cameras:
        rgb, extrinsics = store[f"{VIEW_COPIES}/rgb/{cam}"][:], store[f"{VIEW_COPIES}/extrinsics/{cam}"][:]
        assert rgb.shape == (n, k, 28, 28, 3) and extrinsics.shape == (n, k, 4, 4)
        assert store[f"{VIEW_COPIES}/depth/{cam}"].shape == (n, k, 28, 28)
        nominal_rgb, nominal_pose = store[f"data/rgb/{cam}"][:], store[f"data/extrinsics/{cam}"][:]
        for copy in range(k):
            assert np.abs(rgb[:, copy].astype(int) - nominal_rgb).mean() > 1, (cam, copy)
            moved = np.linalg.norm(extrinsics[:, copy, :3, 3] - nominal_pose[:, :3, 3], axis=1)
            assert 0 < moved.min() and moved.max() <= 0.05 * np.sqrt(3) + 1e-6
            turn = np.einsum("nji,njk->nik", nominal_pose[:, :3, :3], extrinsics[:, copy, :3, :3])
            angle = np.degrees(np.arccos(np.clip((np.trace(turn, axis1=1, axis2=2) - 1) / 2, -1, 1)))
            assert 0 < angle.min() and angle.max() <= 10 * np.sqrt(3) + 1e-3
        assert not np.allclose(extrinsics[:, 0], extrinsics[:, 1])
        first, second = store.episode_slice(0), store.episode_slice(1)
        # a pose is held for its episode (the camera moves with nothing but the arm's scene) and drawn anew for the next
        np.testing.assert_allclose(extrinsics[first][1:, 0], extrinsics[first][:-1, 0], atol=1e-6)
        assert not np.allclose(extrinsics[first][0], extrinsics[second][0])
    clouds = store[f"{VIEW_COPIES}/point_cloud"][:]
    assert clouds.shape == (n, k, 32, 3) and np.isfinite(clouds).all()


def test_the_same_params_render_the_same_copies(stores, tmp_path):
    _, store = stores
    again = tmp_path / "reach-v3.zarr"
    generate_demos("reach-v3", again, demos=dataclasses.replace(COPIES, workers=2), env_cfg=ENV, point_cloud=CLOUD,
                   progress=False)
    other = open_demo_store(again)
    names = [f"{VIEW_COPIES}/{kind}/{cam}" for kind in ("rgb", "depth", "extrinsics") for cam in ENV.cameras]
    for name in names + [f"{VIEW_COPIES}/point_cloud"] + NOMINAL:
        np.testing.assert_array_equal(store[name][:], other[name][:], err_msg=name)


@pytest.fixture(scope="module")
def tokens(stores, tmp_path_factory):
    _, store = stores
    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    path = tmp_path_factory.mktemp("view-tokens") / "reach-v3.zarr"
    precompute_tokens(encoder, store, ENV.cameras, path, batch_size=8, progress=False)
    return encoder, path


def test_each_copy_has_its_tokens_aligned_with_its_frame(stores, tokens):
    _, store = stores
    encoder, path = tokens
    root = open_token_store(path, demos=store)
    views = root["tokens_views"][:]
    assert views.shape[:3] == (store.n_steps, 2, 2)
    frames = [11, store.n_steps - 1]
    for copy in range(2):
        rgb = np.stack([store[f"{VIEW_COPIES}/rgb/{cam}"][frames, copy] for cam in ENV.cameras], axis=1)
        expected = encoder.encode_for_storage(torch.from_numpy(rgb)).numpy()
        np.testing.assert_allclose(views[frames, copy].astype(np.float32), expected.astype(np.float32), atol=1e-2)
    assert not np.allclose(views[:, 0], root["tokens"][:])


def test_a_token_store_without_the_demos_copies_is_refused(stores, tokens, tmp_path):
    plain, store = stores
    encoder, _ = tokens
    path = tmp_path / "reach-v3.zarr"
    precompute_tokens(encoder, plain, ENV.cameras, path, batch_size=8, progress=False)
    with pytest.raises(TokenStoreError, match="view copies"):
        open_token_store(path, demos=store)


@pytest.mark.parametrize("draw", ["window", "frame"])
def test_training_draws_each_window_or_frame_from_one_camera_pose(stores, tokens, draw):
    _, store = stores
    _, path = tokens
    data = WindowDataset(store, ("tokens", "rgb", "point_cloud", "proprio"), horizon=4, n_obs_steps=2,
                         n_action_steps=2, tokens_path=path, cameras=ENV.cameras, view_copies=True, view_draw=draw)
    indices = torch.arange(len(data))
    torch.manual_seed(0)
    batch = data.batch(indices, augment=True)
    frames = data.windows[indices][:, :2]
    sources = {"rgb": (data.arrays["rgb"], data.view_arrays["rgb"]),
               "point_cloud": (data.arrays["point_cloud"], data.view_arrays["point_cloud"])}
    pose = torch.full(frames.shape, -1)
    for candidate in range(3):
        nominal, copies = sources["rgb"]
        source = nominal[frames] if candidate == 0 else copies[frames, candidate - 1]
        pose[(batch["obs"]["rgb"] == source).flatten(2).all(-1)] = candidate
    assert (pose >= 0).all(), "every frame is the nominal one or one of its copies"
    assert set(pose.unique().tolist()) == {0, 1, 2}
    for key, (nominal, copies) in sources.items():  # every key of a frame from the same pose
        moved = pose > 0
        torch.testing.assert_close(batch["obs"][key][moved], copies[frames[moved], pose[moved] - 1])
        torch.testing.assert_close(batch["obs"][key][~moved], nominal[frames[~moved]])
    torch.testing.assert_close(batch["obs"]["proprio"], data.arrays["proprio"][frames])
    same = (pose[:, 0] == pose[:, 1]).float().mean()
    assert same == 1 if draw == "window" else same < 0.6
    np.testing.assert_array_equal(data.batch(indices)["obs"]["rgb"], data.arrays["rgb"][frames])  # no augment


def test_without_copies_training_batches_are_those_of_before(stores):
    plain, _ = stores
    keys = ("rgb", "point_cloud", "proprio")
    old = WindowDataset(plain, keys, horizon=4, n_obs_steps=2, n_action_steps=2, cameras=ENV.cameras)
    new = WindowDataset(plain, keys, horizon=4, n_obs_steps=2, n_action_steps=2, cameras=ENV.cameras,
                        view_copies=True)
    indices = torch.arange(len(old))
    torch.manual_seed(3)
    first = old.batch(indices, augment=True)
    after_old = torch.rand(1)
    torch.manual_seed(3)
    second = new.batch(indices, augment=True)
    assert torch.rand(1) == after_old, "no random draw without copies: a policy's training is unchanged"
    for key in keys:
        torch.testing.assert_close(first["obs"][key], second["obs"][key])


def test_each_copy_carries_its_own_goal_pixel_labels(stores):
    _, store = stores
    data = WindowDataset(store, ("goal_pixels",), horizon=4, n_obs_steps=2, n_action_steps=2, cameras=ENV.cameras,
                         view_copies=True)
    nominal, copies = data.arrays["goal_pixels"], data.view_arrays["goal_pixels"]
    assert copies.shape == (store.n_steps, 2, 2, 3)
    seen = (nominal[:, None, :, 2] > 0) & (copies[..., 2] > 0)
    moved = (copies[..., :2] - nominal[:, None, :, :2]).norm(dim=-1)[seen]
    assert moved.min() > 0 and moved.median() > 0.05  # a moved camera sees the goal elsewhere in its image
