"""The geometry model's checkpoint, the scene store and a tiny pretraining run on real renders."""

import json
import shutil

import numpy as np
import pytest
import torch

from tests.conftest import TINY_AGGREGATOR
from vggtdp.config import PretrainConfig, ProbeConfig
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.encoders.vggt import CheckpointMismatchError, build_aggregator, load_official_checkpoint
from vggtdp.pretraining.model import (
    GeometryModel,
    load_geometry_model,
    read_checkpoint_metadata,
    save_geometry_checkpoint,
)
from vggtdp.pretraining.probe import r2_score, ridge_probe
from vggtdp.pretraining.scenes import (
    SceneStoreError,
    data_fingerprint,
    ensure_scenes,
    load_scene_sets,
    open_scene_store,
    resize_batch,
)
from vggtdp.pretraining.trainer import evaluate_geometry, mean_baseline, pretrain, targets

TINY_ARCH = {**TINY_AGGREGATOR, "img_size": 56}


def tiny_model(seed=0):
    torch.manual_seed(seed)
    return GeometryModel(TINY_ARCH, depth_layers=[0, 1], head_features=8, camera_hidden=16, camera_per_view=True,
                         camera_rays=True)


def test_forward_shapes():
    out = tiny_model()(torch.rand(2, 3, 3, 56, 56))
    assert out["pose_encoding"].shape == out["camera_encoding"].shape == (2, 3, 9)
    assert out["rays"].shape == (2, 3, 16, 3)  # a unit direction per 14 px patch
    torch.testing.assert_close(out["rays"].norm(dim=-1), torch.ones(2, 3, 16))
    assert out["depth"].shape == out["depth_conf"].shape == (2, 3, 56, 56)
    assert torch.all(out["depth"] > 0) and torch.all(out["depth_conf"] > 0)


def test_depth_head_reads_the_image_as_well_as_the_tokens():
    """Same aggregator tokens, a different image: the depth changes (the image stem places depth edges)."""
    model = tiny_model().eval()
    images = torch.rand(1, 2, 3, 56, 56)
    with torch.no_grad():
        layers, start = model.aggregator(images)
        depth = model.forward_heads(layers, start, images)["depth"]
        other = model.forward_heads(layers, start, images.flip(-1))["depth"]
    assert not torch.allclose(depth, other)


def test_bf16_autocast_gives_float32_outputs_close_to_float32_ones():
    """The pretraining bf16 mode: matmuls and the depth head's convolutions in bf16; the attention, the camera
    head and every output in float32."""
    model = tiny_model().eval()
    images = torch.rand(1, 2, 3, 56, 56)
    with torch.no_grad():
        exact = model(images)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            fast = model(images)
    for key in ("pose_encoding", "depth", "depth_conf"):
        assert fast[key].dtype == torch.float32, key
    torch.testing.assert_close(fast["depth"], exact["depth"], rtol=0.05, atol=0.05)
    torch.testing.assert_close(fast["pose_encoding"], exact["pose_encoding"], rtol=0.05, atol=0.05)


def test_checkpoint_has_the_official_layout_and_loads_like_vggt_1b(tmp_path):
    model = tiny_model()
    path = save_geometry_checkpoint(model, tmp_path / "geo.safetensors", dtype=torch.float32)
    from safetensors.torch import load_file

    prefixes = {key.split(".")[0] for key in load_file(str(path))}
    assert prefixes == {"aggregator", "camera_head", "depth_head", "ray_head"}
    aggregator = build_aggregator(TINY_ARCH)
    info = load_official_checkpoint(aggregator, path)
    assert info["skipped"] == sum(len(head.state_dict()) for head in (model.camera_head, model.depth_head,
                                                                        model.ray_head))
    images = torch.rand(1, 2, 3, 56, 56)
    torch.testing.assert_close(aggregator(images)[0][-1], model.aggregator(images)[0][-1])
    # the frozen encoder of the tokens stage takes the file as its checkpoint
    encoder = build_frozen_encoder(TINY_ARCH, str(path), image_size=56, dtype="fp32")
    assert encoder.weights.startswith("sha256:")
    # and the whole model comes back from it
    again = load_geometry_model(path)
    for key in ("depth", "rays", "pose_encoding"):
        torch.testing.assert_close(again(images)[key], model.eval()(images)[key])


def test_fp16_checkpoint_stays_close(tmp_path):
    model = tiny_model().eval()
    path = save_geometry_checkpoint(model, tmp_path / "geo.safetensors")
    images = torch.rand(1, 2, 3, 56, 56)
    torch.testing.assert_close(load_geometry_model(path)(images)["depth"], model(images)["depth"], atol=2e-2, rtol=2e-2)


def test_checkpoint_of_another_architecture_is_refused_by_name(tmp_path):
    path = save_geometry_checkpoint(tiny_model(), tmp_path / "geo.safetensors")
    with pytest.raises(CheckpointMismatchError, match="shape mismatch: aggregator.camera_token"):
        load_official_checkpoint(build_aggregator({**TINY_ARCH, "embed_dim": 64, "num_heads": 4}), path)


def test_checkpoint_of_an_older_head_design_is_refused_by_name(tmp_path):
    from safetensors.torch import load_file, save_file

    path = save_geometry_checkpoint(tiny_model(), tmp_path / "geo.safetensors")
    meta = {k: (v if k == "format" else json.dumps(v)) for k, v in read_checkpoint_metadata(path).items()}
    save_file(load_file(str(path)), str(path), metadata={**meta, "format": "vggtdp-geometry-2"})
    with pytest.raises(ValueError, match="format 'vggtdp-geometry-2', expected 'vggtdp-geometry-3'"):
        load_geometry_model(path)


def test_missing_checkpoint_names_the_stage(tmp_path):
    with pytest.raises(FileNotFoundError, match="dvc repro pretrain"):
        load_geometry_model(tmp_path / "nope.safetensors")


TINY_DATA = dict(tasks=["reach-v3", "button-press-topdown-v3"], cameras=["corner", "corner2", "corner3"],
                 views_per_scene=3, image_size=56, episodes_per_task=2, heldout_episodes=1, frames_per_episode=3,
                 max_episode_steps=20, workers=1, batch_size=4, steps=60, warmup_steps=2, lr=2e-3,
                 depth_layers=[0, 1], head_features=8, camera_hidden=16, threads=1, checkpoint_every=10,
                 log_every=5, baseline_steps=0, probe=ProbeConfig(cameras=["corner2"], max_steps=8))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    cfg = PretrainConfig(**TINY_DATA)
    path = tmp_path_factory.mktemp("scenes") / "scenes.zarr"
    root, reused = ensure_scenes(cfg, path, progress=False)
    assert not reused
    return cfg, path, root


def test_scene_store_contents(scenes):
    cfg, path, root = scenes
    train, heldout = load_scene_sets(root)
    assert (len(train), len(heldout)) == (2 * 1 * 3, 2 * 1 * 3)  # the last episode of each task is held out
    assert train.images.shape == (6, 3, 56, 56, 3) and train.images.dtype == torch.uint8
    assert float((train.depth > 0).float().mean()) > 0.3  # the table and arm are within max_depth
    # every view is a different standard camera, moved: no two views share a pose
    poses = train.cam_to_world[0]
    assert len({tuple(np.round(p[:3, 3].numpy(), 4)) for p in poses}) == 3
    assert set(train.camera_index.flatten().tolist()) <= {0, 1, 2}


def test_low_resolution_batch_keeps_the_camera_geometry(scenes):
    _, _, root = scenes
    train, _ = load_scene_sets(root)
    full = train.batch(torch.arange(2))
    small = resize_batch(full, 42)
    assert small["images"].shape == (2, 3, 3, 42, 42) and small["depth"].shape == (2, 3, 42, 42)
    # the same cameras: poses and fields of view are unchanged
    torch.testing.assert_close(targets(small, (42, 42))["pose_encoding"], targets(full, (56, 56))["pose_encoding"])
    # a small pixel's ray is the ray through the same point of the full image: u = (u' + 1/2) * 56/42 - 1/2
    u_small = torch.tensor([0.0, 20.0, 41.0])
    u_full = (u_small + 0.5) * 56 / 42 - 0.5
    K, K_small = full["intrinsics"][0, 0], small["intrinsics"][0, 0]
    torch.testing.assert_close((u_small - K_small[0, 2]) / K_small[0, 0], (u_full - K[0, 2]) / K[0, 0])
    torch.testing.assert_close((u_small - K_small[1, 2]) / K_small[1, 1], (u_full - K[1, 2]) / K[1, 1])
    # depth is sampled, not blended: every value is one the full image has (no mixed foreground/background)
    assert torch.isin(small["depth"][0, 0], full["depth"][0, 0]).all()
    assert resize_batch(full, 56) is full


def test_scene_store_is_reused_with_same_settings_and_refused_with_others(scenes):
    cfg, path, _ = scenes
    assert ensure_scenes(cfg, path, progress=False)[1] is True
    other = PretrainConfig(**{**TINY_DATA, "rotation_jitter": 5.0})
    assert data_fingerprint(other) != data_fingerprint(cfg)
    with pytest.raises(SceneStoreError, match="other settings"):
        open_scene_store(path, other)


def test_damaged_scene_store_is_detected(scenes, tmp_path):
    cfg, path, _ = scenes
    copy = tmp_path / "scenes.zarr"
    shutil.copytree(path, copy)
    chunk = next((copy / "images" / "c").rglob("*"))
    while chunk.is_dir():
        chunk = next(chunk.rglob("*"))
    chunk.unlink()
    with pytest.raises(SceneStoreError, match="chunk files of 'images' are missing"):
        open_scene_store(copy, cfg)
    with pytest.raises(SceneStoreError, match="does not exist"):
        open_scene_store(tmp_path / "none.zarr", cfg)


def test_tiny_pretraining_reduces_the_loss_and_resumes_exactly(scenes, tmp_path):
    cfg, path, root = scenes
    train, heldout = load_scene_sets(root)
    fingerprint = data_fingerprint(cfg)
    logged = []
    model = tiny_model()
    before, _ = evaluate_geometry(model, heldout, cfg)
    pretrain(model, train, cfg, tmp_path / "a.pt", data_fingerprint=fingerprint, progress=False,
             log_metrics=lambda metrics, step: logged.append(metrics["pretrain/total"]))
    assert logged[-1] < 0.8 * logged[0]
    after, _ = evaluate_geometry(model, heldout, cfg)
    assert after["depth_abs_rel"] < before["depth_abs_rel"]

    # killed after step 10 (the first checkpoint), then rerun: the same weights as without the kill
    def kill_at_15(metrics, step):
        if step == 15:
            raise KeyboardInterrupt

    interrupted = tiny_model()
    with pytest.raises(KeyboardInterrupt):
        pretrain(interrupted, train, cfg, tmp_path / "b.pt", data_fingerprint=fingerprint, progress=False,
                 log_metrics=kill_at_15)
    resumed = tiny_model()
    result = pretrain(resumed, train, cfg, tmp_path / "b.pt", data_fingerprint=fingerprint, progress=False)
    assert result.resumed_from_step == 10
    for a, b in zip(resumed.state_dict().values(), model.state_dict().values()):
        torch.testing.assert_close(a, b)


def test_heads_only_training_leaves_the_aggregator_untouched(scenes, tmp_path):
    cfg, _, root = scenes
    train, _ = load_scene_sets(root)
    model = tiny_model()
    frozen = {k: v.clone() for k, v in model.aggregator.state_dict().items()}
    pretrain(model, train, cfg, tmp_path / "h.pt", data_fingerprint="x", steps=3, heads_only=True, progress=False)
    for key, value in model.aggregator.state_dict().items():
        assert torch.equal(value, frozen[key]), key


def test_mean_baseline_is_exact_when_every_scene_is_the_same(scenes):
    _, _, root = scenes
    train, _ = load_scene_sets(root)
    same = train.subset([0, 0, 0])
    metrics = mean_baseline(same, same)
    assert metrics["depth_abs_rel"] < 1e-6 and metrics["rotation_error_deg_median"] < 1e-3


def test_ridge_probe_finds_a_linear_signal_and_not_noise():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, 50))
    episodes = np.repeat(np.arange(4), 30)
    signal = {"y": X[:, :3] @ rng.normal(size=(3, 3))}
    noise = {"y": rng.normal(size=(120, 3))}
    assert ridge_probe({"x": X}, signal, episodes, train_episodes=2)["y"]["r2"] > 0.95
    assert ridge_probe({"x": X}, noise, episodes, train_episodes=2)["y"]["r2"] < 0.1
    # of two feature sets, cross-validation on the training episodes picks the informative one
    both = ridge_probe({"noise": rng.normal(size=(120, 50)), "x": X}, signal, episodes, train_episodes=2)
    assert both["y"]["setting"] == "x"
    assert r2_score(signal["y"], signal["y"]) == 1.0
