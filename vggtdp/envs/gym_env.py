"""MetaWorldEnv as a gymnasium.Env, so gymnasium's vector envs can step it in parallel processes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.envs.metaworld_env import MetaWorldEnv


# MetaWorld's per-step info the closed loop keeps: near_object and grasp_success are 0/1 flags on the
# grasping tasks (reach reports distances there), obj_to_target the object's (reach: the hand's) distance
# to the goal in metres
PHASE_INFO = ("near_object", "grasp_success", "obj_to_target")


class MetaWorldGymEnv(gym.Env):
    """Observation: {"rgb": [V, H, W, 3] uint8 of `cameras`, "proprio", "gripper", "state",
    ("point_cloud")}. An episode terminates at its first success and is truncated at `max_steps`.
    `reset(seed=s)` reproduces episode s; camera orientation noise (`noise_degrees`, per step, or `noise_held`: a
    fixed turn for the episode) is seeded by it too.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: str, env_cfg: EnvConfig, cameras: list[str], max_steps: int,
                 point_cloud: PointCloudConfig | None = None, noise_degrees: float = 0.0,
                 noise_cameras: list[str] | None = None, noise_held: bool = False, nominal_extrinsics: bool = False):
        self.env = MetaWorldEnv(task, env_cfg, point_cloud, depth=False)
        self.cameras, self.max_steps = list(cameras), max_steps
        self.noise_degrees, self.noise_cameras = noise_degrees, noise_cameras or list(cameras)
        self.noise_held, self.nominal_extrinsics = noise_held, nominal_extrinsics
        size = env_cfg.image_size
        spaces = {
            "rgb": gym.spaces.Box(0, 255, (len(cameras), size, size, 3), np.uint8),
            "proprio": gym.spaces.Box(-np.inf, np.inf, (10,), np.float32),
            "gripper": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
            "state": gym.spaces.Box(-np.inf, np.inf, (39,), np.float32),
        }
        if point_cloud is not None:
            dim = 6 if point_cloud.use_rgb else 3
            spaces["point_cloud"] = gym.spaces.Box(-np.inf, np.inf, (point_cloud.num_points, dim), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        # The closed loop reads images only for the frames a policy query uses; it sets this before
        # each step so the others are not rendered (their image fields repeat the last rendered frame).
        self.render_next = True
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._t = 0

    def _obs(self, o) -> dict:
        out = {"proprio": o.proprio, "gripper": o.gripper, "state": o.state}
        if o.rgb:
            out["rgb"] = np.stack([o.rgb[c] for c in self.cameras])
            if "point_cloud" in self.observation_space.spaces:
                out["point_cloud"] = o.point_cloud
        else:  # not rendered this step
            out["rgb"] = self._last["rgb"]
            if "point_cloud" in self.observation_space.spaces:
                out["point_cloud"] = self._last["point_cloud"]
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            raise ValueError("MetaWorldGymEnv.reset needs the episode seed")
        self.env.set_camera_noise(self.noise_degrees, self.noise_cameras, seed=seed, held=self.noise_held,
                                  nominal_extrinsics=self.nominal_extrinsics)
        self._t = 0
        self._last = self._obs(self.env.reset(seed))
        return self._last, {"seed": seed}

    def step(self, action):
        if self._t >= self.max_steps:  # an idle env of a vector env: stay put (MetaWorld caps episodes at 500)
            return self._last, 0.0, False, True, {"success": False, **dict.fromkeys(PHASE_INFO, 0.0)}
        obs, reward, success, info = self.env.step(np.asarray(action, dtype=np.float32), render=self.render_next)
        self._t += 1
        self._last = self._obs(obs)
        if success:  # the episode ends at its first success; later steps of an idle env stay put
            self._t = self.max_steps
        # how far the episode got, in the simulator's own terms (vggtdp.evaluation.rollout's phases)
        phases = {k: float(info.get(k, np.nan)) for k in PHASE_INFO}
        return self._last, reward, success, self._t >= self.max_steps, {"success": success, **phases}

    def close(self):
        self.env.close()
