import numpy as np
import pytest

import vggtdp.envs  # noqa: F401
from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.envs.cameras import UPSIDE_DOWN_CAMERAS
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.envs.pointcloud import backproject, farthest_point_sample, project
from vggtdp.evaluation.first_frames import marker_pixels

ALL_CAMERAS = ["topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV"]
SIZE = 64


@pytest.fixture(scope="module")
def env():
    env = MetaWorldEnv("stick-pull-v3", EnvConfig(cameras=ALL_CAMERAS, image_size=SIZE),
                       PointCloudConfig(cameras=["corner2", "corner3"], num_points=256, presample=2048))
    yield env
    env.close()


def test_observation_has_every_camera_and_the_paper_proprioception(env):
    obs = env.reset(seed=3)
    assert obs.state.shape == (39,)
    assert set(obs.rgb) == set(ALL_CAMERAS)
    for cam in ALL_CAMERAS:
        assert obs.rgb[cam].shape == (SIZE, SIZE, 3) and obs.rgb[cam].dtype == np.uint8
        assert obs.depth[cam].shape == (SIZE, SIZE) and obs.depth[cam].dtype == np.float32
        assert obs.extrinsics[cam].shape == (4, 4)
    # p_t = [q_t (7 arm joints), x_t (end effector)]; x_t is MetaWorld's hand position, gripper beside it
    assert obs.proprio.shape == (10,)
    np.testing.assert_allclose(obs.proprio[7:], obs.state[0:3])
    np.testing.assert_allclose(obs.gripper, obs.state[3:4])


def test_joint_angles_follow_the_arm(env):
    first = env.reset(seed=3)
    for _ in range(10):
        obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0]), render=False)
    assert np.abs(obs.proprio[:7] - first.proprio[:7]).max() > 1e-3


def test_images_are_upright(env):
    # Upright: the image's downward axis (OpenCV y) points down in the world, for side-looking cameras.
    obs = env.reset(seed=3)
    for cam in ["corner", "corner2", "corner3", "corner4", "behindGripper"]:
        assert obs.extrinsics[cam][:3, 1] @ [0, 0, 1] < -0.3, cam
    # ... and that took the 180-degree rotation for MetaWorld's corner cameras.
    for cam in UPSIDE_DOWN_CAMERAS:
        raw = env.data.cam_xmat[env.rig.ids[cam]].reshape(3, 3) @ np.diag([1, -1, -1])
        assert raw[:, 1] @ [0, 0, 1] > 0.3, cam


def test_depth_intrinsics_and_extrinsics_agree_with_the_scene(env):
    obs = env.reset(seed=3)
    intrinsics = env.intrinsics
    for cam in ALL_CAMERAS:
        points, _ = backproject(obs.depth[cam], intrinsics[cam], obs.extrinsics[cam])
        # most of what every camera sees is the table top, which is the plane z = 0
        assert abs(np.median(points[:, 2])) < 0.03, cam
    # a point seen by corner2 lands where corner3 sees a surface at the same depth (unless occluded)
    points, _ = backproject(obs.depth["corner2"], intrinsics["corner2"], obs.extrinsics["corner2"])
    uv, z = project(points, intrinsics["corner3"], obs.extrinsics["corner3"])
    u, v = np.round(uv).astype(int).T
    inside = (u >= 0) & (u < SIZE) & (v >= 0) & (v < SIZE)
    seen = obs.depth["corner3"][v[inside], u[inside]]
    agree = np.abs(seen - z[inside]) < 0.02
    assert agree.mean() > 0.4


def test_same_seed_same_episode_other_seed_other_scene(env):
    a = env.reset(seed=11)
    a_next, *_ = env.step(env.expert_action())
    b = env.reset(seed=11)
    b_next, *_ = env.step(env.expert_action())
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a_next.rgb["corner2"], b_next.rgb["corner2"])
    np.testing.assert_array_equal(a_next.point_cloud, b_next.point_cloud)
    c = env.reset(seed=12)
    assert not np.allclose(a.state[4:7], c.state[4:7])


def _turn_degrees(a: np.ndarray, b: np.ndarray) -> float:
    relative = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1))))


def test_a_fixed_offset_turns_each_camera_by_exactly_its_angle_for_the_whole_episode(env):
    env.reset(seed=3)
    clean = env.rig.render(env.data)["corner2"]
    env.set_camera_noise(10.0, ["corner2"], seed=7, held=True)
    try:
        first, second = (env.rig.render(env.data)["corner2"] for _ in range(2))
        env.set_camera_noise(10.0, ["corner2"], seed=7, held=True)
        again = env.rig.render(env.data)["corner2"]
        env.set_camera_noise(10.0, ["corner2"], seed=8, held=True)
        other = env.rig.render(env.data)["corner2"]
    finally:
        env.set_camera_noise(0.0)
    assert _turn_degrees(clean.extrinsics, first.extrinsics) == pytest.approx(10.0, abs=1e-6)
    np.testing.assert_array_equal(first.rgb, second.rgb)  # held: the same pose at every render
    np.testing.assert_array_equal(first.rgb, again.rgb)  # its seed draws its axis again
    assert _turn_degrees(first.extrinsics, other.extrinsics) > 0.1  # another episode, another axis
    assert not np.array_equal(first.rgb, clean.rgb)
    np.testing.assert_array_equal(env.rig.render(env.data)["corner2"].rgb, clean.rgb)


def test_a_camera_out_of_calibration_reports_its_nominal_pose(env):
    env.reset(seed=3)
    clean = env.rig.render(env.data)["corner2"]
    clean_cloud = env.reset(seed=3).point_cloud
    clouds = {}
    try:
        for nominal in (False, True):
            env.set_camera_noise(10.0, ["corner2"], seed=7, held=True, nominal_extrinsics=nominal)
            moved = env.rig.render(env.data)["corner2"]
            clouds[nominal] = env.reset(seed=3).point_cloud
    finally:
        env.set_camera_noise(0.0)
    np.testing.assert_array_equal(moved.extrinsics, clean.extrinsics)  # what the rig believes
    assert not np.array_equal(moved.rgb, clean.rgb)  # what the camera sees
    # with the moved pose the fused cloud stays on the scene (its centroid within 1 cm); with the stale one it moves
    shift = {n: float(np.linalg.norm(c.mean(0) - clean_cloud.mean(0))) for n, c in clouds.items()}
    assert shift[False] < 0.01 < 0.02 < shift[True]


def test_camera_orientation_noise_is_per_step_and_restored(env):
    env.reset(seed=3)
    clean = env.rig.render(env.data)["corner2"]
    pose_before = env.data.cam_xmat.copy()
    env.set_camera_noise(10.0, ["corner2"], seed=0)
    try:
        first = env.rig.render(env.data)["corner2"]
        second = env.rig.render(env.data)["corner2"]
    finally:
        env.set_camera_noise(0.0)
    np.testing.assert_array_equal(env.data.cam_xmat, pose_before)
    assert not np.array_equal(first.rgb, clean.rgb) and not np.array_equal(first.rgb, second.rgb)
    # the recorded pose is the noisy one, rotated by at most sqrt(3) * 10 degrees
    relative = clean.extrinsics[:3, :3].T @ first.extrinsics[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1)))
    assert 0.1 < angle <= np.sqrt(3) * 10 + 1e-6
    np.testing.assert_array_equal(env.rig.render(env.data)["corner2"].rgb, clean.rgb)


def test_point_cloud_is_cropped_and_sampled(env):
    obs = env.reset(seed=3)
    cloud = obs.point_cloud
    cfg = env.point_cloud_cfg
    assert cloud.shape == (256, 3) and cloud.dtype == np.float32
    assert np.all(cloud >= np.array(cfg.workspace_min) - 1e-6) and np.all(cloud <= np.array(cfg.workspace_max) + 1e-6)
    assert len(np.unique(cloud, axis=0)) == 256


def test_farthest_point_sampling_spreads_points():
    rng = np.random.default_rng(0)
    cluster = rng.normal(0, 0.01, size=(500, 3))
    outliers = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    chosen = farthest_point_sample(np.concatenate([cluster, outliers]), 4)
    assert {500, 501, 502} <= set(chosen.tolist())
    assert len(farthest_point_sample(cluster[:3], 5)) == 5  # fewer points than asked: repeated


def test_any_metaworld_v3_task_by_name():
    env = MetaWorldEnv("button-press-v3", EnvConfig(cameras=["corner2"], image_size=28), render=False)
    try:
        obs = env.reset(seed=0)
        obs, reward, success, info = env.step(env.expert_action(), render=False)
        assert obs.state.shape == (39,) and isinstance(success, bool)
    finally:
        env.close()


def test_first_frame_draws_the_goal_of_its_own_episode():
    # MetaWorld places the goal site after its last forward pass: without a fresh one the first
    # frame shows the goal where the previous episode had it.
    reach = MetaWorldEnv("reach-v3", EnvConfig(cameras=["corner"], image_size=112), depth=False)
    try:
        for seed in (400000, 400001):
            obs = reach.reset(seed)
            np.testing.assert_allclose(reach.data.site("goal").xpos, obs.state[36:39], atol=1e-6)
            assert marker_pixels(reach, "goal")["corner"] > 0
    finally:
        reach.close()
