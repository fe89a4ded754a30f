"""One MetaWorld v3 task as the methods see it: state, proprioception, cameras, point cloud, expert."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import metaworld  # noqa: F401  (registers the Meta-World/* gymnasium ids)
import mujoco
import numpy as np
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
from metaworld.policies import ENV_POLICY_MAP

from vggtdp.checks import check
from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.envs.cameras import CameraRig, ViewPose
from vggtdp.envs.pointcloud import fused_point_cloud

ARM_JOINTS = tuple(f"right_j{i}" for i in range(7))


def check_task(task: str, key: str | None = None) -> None:
    """A ConfigError naming the params key (`tasks.<task>`) when MetaWorld has no v3 env of that name."""
    check(task in ALL_V3_ENVIRONMENTS, key or f"tasks.{task}", task,
          f"not a MetaWorld v3 env; choose from {sorted(ALL_V3_ENVIRONMENTS)}")


@dataclass
class Observation:
    state: np.ndarray  # [39] MetaWorld's observation (hand, gripper, objects, previous frame, goal)
    proprio: np.ndarray  # [10] the paper's p_t = [q_t (7 arm joint angles), x_t (end-effector xyz)]
    gripper: np.ndarray  # [1] gripper opening in [0, 1]
    rgb: dict[str, np.ndarray]  # camera -> [H, W, 3] uint8
    depth: dict[str, np.ndarray]  # camera -> [H, W] float32 metres
    extrinsics: dict[str, np.ndarray]  # camera -> [4, 4] camera-to-world (OpenCV)
    point_cloud: np.ndarray | None  # [N, 3 or 6] float32
    view_copies: "ViewCopies | None" = None  # the frame from the moved cameras (set_view_poses), when set


@dataclass
class ViewCopies:
    """One frame rendered from K moved poses of every camera (viewpoint augmentation)."""

    rgb: dict[str, np.ndarray]  # camera -> [K, H, W, 3] uint8
    depth: dict[str, np.ndarray]  # camera -> [K, H, W] float32 metres
    extrinsics: dict[str, np.ndarray]  # camera -> [K, 4, 4], the moved camera's true pose
    point_cloud: np.ndarray | None  # [K, N, 3 or 6], each fused from its copy's depth and true extrinsics


class MetaWorldEnv:
    """The real simulator, stepped directly (MetaWorld's wrappers would re-draw the task on reset).

    Seeding: `reset(seed)` draws the object/goal configuration from the task's own random-reset
    space with a generator seeded by `seed`, the way MetaWorld draws its 50 MT1 configurations, so
    every seed is a reproducible episode and evaluation seeds can be kept apart from demo seeds.
    """

    def __init__(self, task: str, env_cfg: EnvConfig, point_cloud: PointCloudConfig | None = None,
                 *, render: bool = True, depth: bool = True):
        check_task(task)
        self.task = task
        made = gym.make("Meta-World/MT1", env_name=task, seed=0, disable_env_checker=True)
        made.reset()  # MetaWorld's wrapper sets the task (goal visible to the expert) on reset
        self._env = made.unwrapped
        self.model, self.data = self._env.model, self._env.data
        self.max_path_length = self._env.max_path_length
        self.point_cloud_cfg = point_cloud
        cameras = list(env_cfg.cameras)
        if point_cloud is not None:
            cameras += [c for c in point_cloud.cameras if c not in cameras]
        self.cameras = cameras
        self.rig = (CameraRig(self.model, cameras, env_cfg.image_size, fast=env_cfg.fast_render,
                              max_depth=env_cfg.max_depth) if render else None)
        self._joint_qpos = [self.model.joint(name).qposadr[0] for name in ARM_JOINTS]
        self.depth = depth or point_cloud is not None  # point clouds are made from depth
        self._expert = ENV_POLICY_MAP[task]()
        self._pc_rng = np.random.default_rng(0)
        self._copy_pc_rng = np.random.default_rng(0)
        self.view_poses: dict[str, list[ViewPose]] = {}  # camera -> the poses its copies are rendered from
        self._state: np.ndarray | None = None

    @property
    def intrinsics(self) -> dict[str, np.ndarray]:
        return {name: self.rig.intrinsics(name) for name in self.cameras} if self.rig else {}

    def set_camera_noise(self, degrees: float, cameras: list[str] | None = None, seed: int = 0, *,
                         held: bool = False, nominal_extrinsics: bool = False) -> None:
        """Per-step roll/pitch/yaw noise of +-degrees for `cameras` (default: all), or `held`: each camera turned
        by exactly `degrees` about an axis drawn from `seed`, for the whole episode; 0 turns it off.
        `nominal_extrinsics`: observations (and point clouds) use the unperturbed poses."""
        cameras = self.cameras if cameras is None else cameras
        self.rig.set_orientation_noise({c: degrees for c in cameras}, seed, held=held,
                                       nominal_extrinsics=nominal_extrinsics)

    def set_view_poses(self, poses: dict[str, list[ViewPose]]) -> None:
        """From now on every rendered observation also carries its frame from these moved cameras (each camera's
        list the same length, vggtdp.envs.cameras.draw_view_poses); {} turns it off."""
        unknown = sorted(set(poses) - set(self.cameras))
        if unknown:
            raise ValueError(f"view poses for cameras {unknown} this env does not render ({self.cameras})")
        counts = {len(p) for p in poses.values()}
        if poses and (set(poses) != set(self.cameras) or len(counts) != 1):
            raise ValueError(f"view poses must give every camera {self.cameras} the same number of copies")
        self.view_poses = dict(poses)

    def reset(self, seed: int, *, render: bool = True) -> Observation:
        env = self._env
        env.seed(seed)
        env._freeze_rand_vec = False  # draw a fresh configuration from env.np_random ...
        env.seeded_rand_vec = True  # ... seeded above, instead of the global numpy generator
        state, _ = env.reset()
        # MetaWorld moves the goal site after its last forward pass; without this the first frame
        # draws the goal where the previous episode (or the model file) had it.
        mujoco.mj_forward(self.model, self.data)
        self._pc_rng = np.random.default_rng(seed)
        self._copy_pc_rng = np.random.default_rng([seed, 1])  # the nominal cloud's draws stay as without copies
        return self._observe(state, render)

    def step(self, action: np.ndarray, *, render: bool = True) -> tuple[Observation, float, bool, dict]:
        state, reward, _, _, info = self._env.step(np.asarray(action, dtype=np.float64))
        return self._observe(state, render), float(reward), bool(info["success"]), info

    def expert_action(self) -> np.ndarray:
        """MetaWorld's scripted expert on the current state, clipped to the action space [-1, 1]."""
        return np.clip(self._expert.get_action(self._state), -1.0, 1.0).astype(np.float32)

    def _observe(self, state: np.ndarray, render: bool) -> Observation:
        self._state = state
        qpos = self.data.qpos[self._joint_qpos]
        proprio = np.concatenate([qpos, state[0:3]]).astype(np.float32)
        rgb, depth, extrinsics, cloud = {}, {}, {}, None
        if render and self.rig is not None:
            frames = self.rig.render(self.data, depth=self.depth)
            rgb = {k: f.rgb for k, f in frames.items()}
            depth = {k: f.depth for k, f in frames.items()}
            extrinsics = {k: f.extrinsics for k, f in frames.items()}
            if self.point_cloud_cfg is not None:
                cloud = self._point_cloud(frames, self._pc_rng)
        copies = self._view_copies() if render and self.rig is not None and self.view_poses else None
        return Observation(state.astype(np.float32), proprio, state[3:4].astype(np.float32),
                           rgb, depth, extrinsics, cloud, copies)

    def _view_copies(self) -> ViewCopies:
        count = len(next(iter(self.view_poses.values())))
        moved = [{cam: self.rig.render_moved(self.data, cam, offset=poses[k][0], rpy=poses[k][1])
                  for cam, poses in self.view_poses.items()} for k in range(count)]
        clouds = (np.stack([self._point_cloud(frames, self._copy_pc_rng) for frames in moved])
                  if self.point_cloud_cfg is not None else None)
        return ViewCopies(rgb={c: np.stack([f[c].rgb for f in moved]) for c in self.cameras},
                          depth={c: np.stack([f[c].depth for f in moved]) for c in self.cameras},
                          extrinsics={c: np.stack([f[c].extrinsics for f in moved]) for c in self.cameras},
                          point_cloud=clouds)

    def _point_cloud(self, frames, rng: np.random.Generator) -> np.ndarray:
        cfg = self.point_cloud_cfg
        views = [(frames[c].depth, frames[c].rgb, self.rig.intrinsics(c), frames[c].extrinsics)
                 for c in cfg.cameras]
        return fused_point_cloud(views, num_points=cfg.num_points, workspace_min=np.array(cfg.workspace_min),
                                 workspace_max=np.array(cfg.workspace_max), use_rgb=cfg.use_rgb,
                                 presample=cfg.presample, rng=rng)

    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
        self._env.close()


def default_render_env(task: str, camera: str, image_size: int) -> gym.Env:
    """MetaWorld's own rendering path (MSAA, shadows, reflections), for the render benchmark."""
    check_task(task)
    return gym.make("Meta-World/MT1", env_name=task, seed=0, render_mode="rgb_array", camera_name=camera,
                    width=image_size, height=image_size, disable_env_checker=True)
