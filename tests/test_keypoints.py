"""VGGT-DP's goal keypoints (methods.vggt_dp.keypoints): a convolutional stem's spatial soft-argmax, its goal-pixel
label from the camera matrices (training only), and the policy trained with both."""

import numpy as np
import pytest
import torch

import vggtdp.envs  # noqa: F401
from tests.conftest import TINY_AGGREGATOR
from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.config import DemosConfig, EnvConfig, PointCloudConfig
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.demos import generate_demos
from vggtdp.checks import ConfigError
from vggtdp.data.labels import OCCLUSION_M, camera_calibration, goal_pixel_labels, normalized_pixels
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import precompute_tokens
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.envs.pointcloud import project
from vggtdp.evaluation.policy_checks import keypoint_errors
from vggtdp.methods.vggt_dp.modeling import KeypointStem, VGGTDPEncoder, keypoint_loss, soft_argmax
from vggtdp.policies.factory import build_policy
from vggtdp.policies.diffusion import load_policy
from vggtdp.training.trainer import FINAL_POLICY, train_policy

CAMERAS = ["corner2", "corner3"]
SIZE = 56


def test_a_peaked_map_soft_argmaxes_to_the_pixel_the_labels_name():
    maps = torch.full((1, 1, SIZE // 2, SIZE // 2), -1e4)
    maps[0, 0, 9, 20] = 0.0  # the stem's map is at half the image's resolution: cell (row 9, col 20)
    # that cell covers image pixels 40-41 across and 18-19 down: its centre is pixel (40.5, 18.5)
    np.testing.assert_allclose(soft_argmax(maps)[0, 0].numpy(), normalized_pixels([40.5, 18.5], SIZE), atol=1e-6)


def test_the_keypoint_loss_is_zero_on_the_goal_pixel_and_ignores_views_where_the_goal_is_hidden():
    goal = torch.tensor([[[0.25, -0.5, 1.0], [0.9, 0.9, 0.0]]])  # [B=1, V=2, 3]: seen in view 0, hidden in view 1
    on_goal = torch.zeros(1, 2, 3, 2)
    on_goal[0, 0, 0] = torch.tensor([0.25, -0.5])  # keypoint 0 of view 0 on the goal; the others anywhere
    on_goal[0, 0, 1:] = 0.7
    assert keypoint_loss(on_goal, goal) == 0
    off = on_goal.clone()
    off[0, 0, 0] += torch.tensor([0.1, 0.0])
    torch.testing.assert_close(keypoint_loss(off, goal), torch.tensor(0.01))
    hidden = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    assert keypoint_loss(off, hidden) == 0  # no label, no pull


def test_the_goal_label_is_hidden_behind_a_surface_outside_the_image_and_behind_the_camera():
    intrinsics = np.array([[50.0, 0, 27.5], [0, 50.0, 27.5], [0, 0, 1]])
    pose = np.eye(4)  # camera at the origin looking down +z
    goal = np.array([[0.1, -0.05, 1.0], [0.1, -0.05, 1.0], [3.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    depth = np.zeros((4, SIZE, SIZE), dtype=np.float32)
    u, v = project(goal[:1], intrinsics, pose)[0][0]
    depth[1, int(round(v)), int(round(u))] = 1.0 - 2 * OCCLUSION_M  # something in front of the goal
    labels = goal_pixel_labels(goal, intrinsics, np.tile(pose, (4, 1, 1)), depth)
    np.testing.assert_allclose(labels[0, :2], normalized_pixels([u, v], SIZE), atol=1e-6)
    assert labels[:, 2].tolist() == [1.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    root = tmp_path_factory.mktemp("keypoints")
    demos = DemosConfig(n_episodes=2, max_attempts=6, max_steps=200, stop_after_success=6, min_success_steps=3,
                        workers=1)
    generate_demos("reach-v3", root / "demos.zarr", demos=demos, env_cfg=EnvConfig(cameras=CAMERAS, image_size=SIZE),
                   point_cloud=PointCloudConfig(cameras=["corner2"], num_points=32, presample=512), progress=False)
    store = open_demo_store(root / "demos.zarr")
    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    precompute_tokens(encoder, store, CAMERAS, root / "tokens.zarr", batch_size=16, progress=False)
    return store, root / "tokens.zarr"


def test_the_demos_goal_labels_sit_on_the_goal_in_most_views(reach):
    store, _ = reach
    spec = methods.get("vggt_dp")
    config = spec.config(keypoints=2)
    assert spec.keys(config) == ("tokens", "proprio", "gripper", "rgb")  # what the closed loop gives
    data = WindowDataset(store, spec.keys(config, training=True), horizon=4, n_obs_steps=2, n_action_steps=2,
                         tokens_path=reach[1], cameras=CAMERAS)
    labels = data.arrays["goal_pixels"]  # [N, V, 3]
    assert labels.shape == (store.n_steps, 2, 3) and labels[..., 2].float().mean() > 0.8
    assert labels[..., :2].abs().max() <= 1


def test_the_keypoint_loss_alone_pulls_a_stems_first_keypoint_onto_the_goal(reach):
    store, tokens = reach
    data = WindowDataset(store, ("rgb", "goal_pixels"), horizon=4, n_obs_steps=2, n_action_steps=2, cameras=CAMERAS)
    rgb, goal = data.arrays["rgb"].flatten(0, 1), data.arrays["goal_pixels"].flatten(0, 1)  # every frame and view
    torch.manual_seed(0)
    stem = KeypointStem(2, 8)
    optimizer = torch.optim.Adam(stem.parameters(), lr=3e-3)

    def error():
        with torch.no_grad():
            return keypoint_loss(stem(rgb)[:, None], goal[:, None]).sqrt() * SIZE / 2  # pixels

    before = error()
    for _ in range(150):
        optimizer.zero_grad()
        keypoint_loss(stem(rgb)[:, None], goal[:, None]).backward()
        optimizer.step()
    assert error() < before / 2, (float(before), float(error()))


@pytest.mark.parametrize("frame", ["image", "hand"])
def test_vggt_dp_with_keypoints_trains_on_its_labels_and_acts_without_them(reach, tmp_path, frame):
    store, tokens = reach
    params = _params({**SMALL, "env": {"cameras": CAMERAS, "image_size": SIZE},
                      "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "keypoints": 3, "keypoint_channels": 8,
                                              "keypoint_frame": frame}},
                      "pipeline": {"token_methods": ["vggt_dp"], "demo_methods": []},
                      "train": {**SMALL["train"], "epochs": 2}})
    spec = methods.get("vggt_dp")
    p = params.policy
    data = WindowDataset(store, spec.keys(params.method("vggt_dp"), training=True), horizon=p.horizon,
                         n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps, tokens_path=tokens, cameras=CAMERAS)
    policy = build_policy("vggt_dp", params, data)
    encoder = policy.obs_encoder
    assert isinstance(encoder, VGGTDPEncoder) and encoder.hparams["image_size"] == SIZE
    before = {k: v.clone() for k, v in encoder.keypoint_stem.state_dict().items()}
    result = train_policy(policy, data, params.train, tmp_path, data_identity={}, progress=False)
    assert "keypoint" in result.final_losses and np.isfinite(result.final_losses["keypoint"])
    assert any(not torch.equal(before[k], v) for k, v in encoder.keypoint_stem.state_dict().items())
    batch = data.batch(torch.arange(4))["obs"]
    closed_loop = {k: v for k, v in batch.items() if k in spec.keys(params.method("vggt_dp"))}
    assert "goal_pixels" not in closed_loop and "camera_calibration" not in closed_loop
    policy.eval()
    actions = policy.predict_action(closed_loop)["action"]
    assert actions.shape[0] == 4 and torch.isfinite(actions).all()
    loaded = load_policy(tmp_path / FINAL_POLICY).obs_encoder  # what evaluation acts with (the EMA weights)
    for name, fitted in encoder.named_buffers():  # what fit set (the calibration, the proprio's range) comes back
        assert torch.equal(dict(loaded.named_buffers())[name], fitted), name
    # what the eval stage reports before any rollout: the first keypoint's distance to the goal on new first frames
    error = keypoint_errors(policy, "reach-v3", params.env, CAMERAS, [300000, 300001])
    assert error["frames"] == 2 and 2 <= error["views"] <= 4 and 0 <= error["median_px"] <= SIZE * np.sqrt(2)


def test_hand_relative_keypoints_subtract_the_hands_pixel_projected_from_proprioception(reach):
    store, tokens = reach
    params = _params({**SMALL, "env": {"cameras": CAMERAS, "image_size": SIZE},
                      "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "keypoints": 2, "keypoint_channels": 8,
                                              "keypoint_frame": "hand"}},
                      "pipeline": {"token_methods": ["vggt_dp"], "demo_methods": []}})
    spec, p = methods.get("vggt_dp"), params.policy
    config = params.method("vggt_dp")
    assert "camera_calibration" in spec.keys(config, training=True) and "camera_calibration" not in spec.keys(config)
    data = WindowDataset(store, spec.keys(config, training=True), horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                         n_action_steps=p.n_action_steps, tokens_path=tokens, cameras=CAMERAS)
    assert "data/extrinsics/corner2" in data.demo_arrays  # the calibration is part of the data's identity
    policy = build_policy("vggt_dp", params, data)
    policy.fit_normalizer(data.normalizer_arrays())  # what training does first
    policy.eval()
    encoder = policy.obs_encoder
    obs = policy._prepare_obs(data.batch(torch.arange(3))["obs"])  # normalised, as the encoder gets it
    frames = data.windows[torch.arange(3), :p.n_obs_steps]  # [B, To] demo steps
    hand = store["data/proprio"][:][frames.numpy()][..., 7:10]  # the end effector's world position
    expected = np.stack([normalized_pixels(project(hand.reshape(-1, 3).astype(np.float64),
                                                   np.asarray(store.attrs["cameras"][cam]["intrinsics"]),
                                                   store[f"data/extrinsics/{cam}"][0])[0], SIZE).reshape(*hand.shape[:-1], 2)
                         for cam in CAMERAS], axis=-2)  # [B, To, V, 2]
    np.testing.assert_allclose(encoder.hand_pixels(obs).numpy(), expected, atol=1e-4)
    with torch.no_grad():
        condition, _ = encoder.encode(obs, with_aux=False)
        points = encoder.image_keypoints(obs["rgb"])
    per_frame = condition.view(3, p.n_obs_steps, -1)
    start = config.condition_dim  # each frame's condition: [C_t, the keypoints' features, the state's feature]
    relative = per_frame[..., start:start + len(CAMERAS) * 2 * 2].view(3, p.n_obs_steps, len(CAMERAS), 2, 2)
    torch.testing.assert_close(relative, points - torch.from_numpy(expected).float()[..., None, :], atol=1e-4, rtol=0)
    # saved and loaded with the policy: the calibration and the proprioception's range are buffers
    state = encoder.state_dict()
    assert {"camera_intrinsics", "camera_extrinsics", "hand_normalizer.scale"} <= set(state)


def test_hand_relative_keypoints_refuse_a_camera_that_moves_and_need_keypoints(tmp_path):
    with pytest.raises(ConfigError, match="keypoint_frame"):
        methods.get("vggt_dp").config(keypoint_frame="hand")
    with pytest.raises(ConfigError, match="keypoint_frame"):
        methods.get("vggt_dp").config(keypoints=2, keypoint_frame="gripper")

    class MovingCamera:  # a store whose only camera rides on the hand
        path = tmp_path / "demos.zarr"
        attrs = {"cameras": {"gripperPOV": {"intrinsics": np.eye(3).tolist()}}}

        def __getitem__(self, name):
            pose = np.tile(np.eye(4), (3, 1, 1))
            pose[1:, 0, 3] = [0.1, 0.2]
            return pose

    with pytest.raises(ValueError, match="camera gripperPOV moves"):
        camera_calibration(MovingCamera(), ["gripperPOV"])


def test_without_keypoints_vggt_dp_is_the_papers_encoder():
    shapes = dict(token_dim=16, n_views=2, n_obs_steps=2, n_patch_tokens=4)
    torch.manual_seed(0)
    paper = VGGTDPEncoder.of(**shapes, width=32, heads=2)
    torch.manual_seed(0)
    off = VGGTDPEncoder.of(**shapes, width=32, heads=2, keypoints=0, keypoint_loss_weight=5.0)
    assert "image_size" not in off.hparams and off.keypoint_stem is None
    assert off.state_dict().keys() == paper.state_dict().keys()
    for key, value in paper.state_dict().items():
        assert torch.equal(off.state_dict()[key], value), key
    assert methods.get("vggt_dp").keys(off.config_class()) == ("tokens", "proprio", "gripper")


def test_the_eval_stage_reports_the_goal_keypoints_pixel_error_before_any_rollout(reach, tmp_path, monkeypatch):
    from tests.evaluation.test_protocol_seeds import RecordingEvaluator
    from vggtdp.evaluation import evaluate

    store, tokens = reach
    params = _params({**SMALL, "env": {"cameras": CAMERAS, "image_size": SIZE},
                      "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "keypoints": 2, "keypoint_channels": 8}},
                      "pipeline": {"token_methods": ["vggt_dp"], "demo_methods": []},
                      "train": {**SMALL["train"], "epochs": 1},
                      "eval": {"n_episodes": 2, "snapshots": 1, "top_k": 1, "demo_episodes": 0, "check_episodes": 2,
                               "video_episodes": 0, "diagnostics": False},
                      "diagnose": {"n_episodes": 8}})
    spec, p = methods.get("vggt_dp"), params.policy
    data = WindowDataset(store, spec.keys(params.method("vggt_dp"), training=True), horizon=p.horizon,
                         n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps, tokens_path=tokens, cameras=CAMERAS)
    train_policy(build_policy("vggt_dp", params, data), data, params.train, tmp_path / "seed_0",
                 data_identity={"task": "reach-v3"}, snapshot_epochs=[1], progress=False)
    monkeypatch.setattr(evaluate, "Evaluator", RecordingEvaluator)
    result = evaluate.run_protocol(params, "vggt_dp", "reach-v3", models=tmp_path, demos=store, tokens_path=tokens,
                                   probe_frames=None, videos=None, log=lambda *_: None)
    error = result["keypoint_error"]
    assert error["frames"] == 8 and error["views"] >= 8 and error["median_px"] >= 0
    assert result["per_seed"]["0"]["keypoint_error"] == error
