"""Closed-loop rollouts: the policy drives MetaWorld from its own observations.

n_obs_steps frames in, an action chunk out, its first n_action_steps executed, then replanning.
Success counts if `info['success']` is reached at any step (every step is checked, the episode
ends there); episodes run up to `max_steps`. Episodes run in gymnasium vector envs, one process and
GL context per env, in lockstep; an env that finishes takes the next seed, so envs start and end
episodes at different steps.

The frozen VGGT encoder runs through the FTR cache (`FrameTokenCache`): each frame is encoded once,
and only the frames a query will use are encoded: the n_obs_steps frames before each replanning.
With the default 2 and 8 that is 2 encodes per 8 env steps instead of 8 (encoding every frame as it
arrives) or 2 per query without reuse but with recomputation of overlapping frames.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.encoders.tokens import FrameTokenCache, FrozenVGGTEncoder
from vggtdp.envs.gym_env import MetaWorldGymEnv
from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp.runtime import die_with_parent


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    success_step: int | None
    length: int
    # how far it got, from the simulator's info and state: ever near the object / grasping it (0/1 on the
    # grasping tasks), the object's largest displacement from its start, its distance to the goal (metres)
    phases: dict = dataclasses.field(default_factory=dict)


class _Phases:
    """Per env: the running phase outcome of its episode (from what the env reports; an env without
    MetaWorld's info or state leaves those entries out)."""

    def __init__(self, state: np.ndarray | None):
        self.start = None if state is None else state[4:7].copy()  # the (first) object's position in the state
        self.out: dict = {}

    def update(self, state: np.ndarray | None, info: dict, env: int) -> None:
        out = self.out
        for key in ("near_object", "grasp_success"):
            if key in info:
                out[key] = max(out.get(key, 0.0), float(info[key][env]))
        if "obj_to_target" in info:
            distance = float(info["obj_to_target"][env])
            out["min_obj_to_target_m"] = min(out.get("min_obj_to_target_m", distance), distance)
            out["final_obj_to_target_m"] = distance
        if state is not None and self.start is not None:
            moved = float(np.linalg.norm(state[4:7] - self.start))
            out["object_moved_m"] = max(out.get("object_moved_m", 0.0), moved)


@dataclass
class RolloutSummary:
    episodes: list[EpisodeResult]
    success_rate: float
    env_steps: int
    wall_s: float
    env_steps_per_s: float
    policy_calls: int
    frames_encoded: int
    # seed -> [T, H, V * W, 3] uint8: every frame of the recorded episodes, the policy's views side by side
    videos: dict = dataclasses.field(default_factory=dict)


def _make_env(*args, in_worker: bool):
    def make():
        if in_worker:  # a process of its own: it goes when the evaluation is killed
            die_with_parent()
        return MetaWorldGymEnv(*args)
    return make


def make_vector_env(task: str, env_cfg: EnvConfig, cameras: list[str], *, n_envs: int, max_steps: int,
                    point_cloud: PointCloudConfig | None = None, noise_degrees: float = 0.0,
                    noise_cameras: list[str] | None = None, noise_held: bool = False,
                    nominal_extrinsics: bool = False) -> gym.vector.VectorEnv:
    """n_envs MetaWorld envs, each in its own process; `noise_degrees` perturbs `noise_cameras` (default all),
    per step or (`noise_held`) by one fixed turn an episode (vggtdp.envs.cameras.CameraRig.set_orientation_noise)."""
    env_cfg = dataclasses.replace(env_cfg, cameras=list(cameras))  # render only what the policy sees
    args = (task, env_cfg, cameras, max_steps, point_cloud, noise_degrees, noise_cameras, noise_held, nominal_extrinsics)
    fns = [_make_env(*args, in_worker=n_envs > 1) for _ in range(n_envs)]
    if n_envs == 1:
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    return gym.vector.AsyncVectorEnv(fns, context="spawn", autoreset_mode=gym.vector.AutoresetMode.DISABLED)


class ObservationWindows:
    """Per env: the latest n_obs_steps observations of every key the policy reads; tokens via FTR."""

    def __init__(self, obs_keys: tuple[str, ...], n_envs: int, n_obs_steps: int,
                 encoder: FrozenVGGTEncoder | None):
        self.keys = [k for k in obs_keys if k != "tokens"]
        self.n_obs_steps = n_obs_steps
        self.history = [deque(maxlen=n_obs_steps) for _ in range(n_envs)]
        self.cache = FrameTokenCache(encoder, n_obs_steps, n_envs) if "tokens" in obs_keys else None
        self.frames_encoded = 0

    def reset(self, env: int) -> None:
        self.history[env].clear()
        if self.cache is not None:
            self.cache.reset([env])

    def append(self, env: int, obs: dict) -> None:
        self.history[env].append({k: obs[k] for k in self.keys})

    def encode(self, envs: list[int], rgb: np.ndarray) -> None:
        """Push the newest frames [len(envs), V, H, W, 3] of these envs through the FTR cache."""
        if self.cache is not None and envs:
            self.cache.push(torch.from_numpy(rgb), envs)
            self.frames_encoded += len(envs)

    def batch(self, envs: list[int], device: torch.device) -> dict[str, torch.Tensor]:
        obs = {}
        for key in self.keys:
            windows = []
            for env in envs:
                frames = list(self.history[env])
                frames = [frames[0]] * (self.n_obs_steps - len(frames)) + frames  # pad at episode start
                windows.append(np.stack([f[key] for f in frames]))
            obs[key] = torch.from_numpy(np.stack(windows)).to(device)
        if self.cache is not None:
            obs["tokens"] = self.cache.window(envs).to(device)
        return obs


def _select(obs: dict, env: int) -> dict:
    return {k: v[env] for k, v in obs.items()}


@dataclass
class _Slot:
    """One env's episode in progress: its seed (None: idle), step, first success, the actions left of its
    chunk, its phases and, when recorded, its frames."""
    seed: int | None = None
    t: int = 0
    first_success: int | None = None
    actions: deque = dataclasses.field(default_factory=deque)
    phases: _Phases | None = None
    frames: list | None = None

    def result(self) -> EpisodeResult:
        return EpisodeResult(self.seed, self.first_success is not None, self.first_success, self.t,
                             phases=self.phases.out)

    def video(self) -> np.ndarray:
        clip = np.stack(self.frames)  # [T, V, H, W, 3] -> [T, H, V * W, 3]
        return clip.transpose(0, 2, 1, 3, 4).reshape(clip.shape[0], clip.shape[2], -1, 3)


class _Rollout:
    """The lockstep loop of `run_episodes`, one named step at a time: start episodes on free envs, plan
    the envs whose chunk ran out, step every env, finish the episodes that ended."""

    def __init__(self, policy, obs_keys, vec_env, seeds, encoder, sample_seed, render_every_step, on_step, record):
        self.policy, self.vec_env, self.seeds, self.record = policy, vec_env, seeds, record
        self.render_every_step, self.on_step = render_every_step, on_step
        self.n_envs = vec_env.num_envs
        self.windows = ObservationWindows(obs_keys, self.n_envs, policy.n_obs_steps, encoder)
        self.generator = torch.Generator(device=policy.device).manual_seed(sample_seed)
        self.pending = deque(seeds)
        self.slots = [_Slot() for _ in range(self.n_envs)]
        self.results, self.videos, self.steps, self.calls = [], {}, 0, 0
        self.rendering = [True] * self.n_envs
        vec_env.set_attr("render_next", self.rendering)

    def start_episodes(self, envs: list[int], idle: list[int] = ()) -> dict:
        """Reset `envs` to the next pending seeds; `idle` envs (no seed left) are reset too, because a
        vector env without autoreset refuses to step a finished env, but their frames are ignored."""
        mask = np.zeros(self.n_envs, dtype=bool)
        reset_seeds = [0] * self.n_envs
        for env in envs:
            self.slots[env] = _Slot(seed=self.pending.popleft())
            mask[env], reset_seeds[env] = True, self.slots[env].seed
            self.windows.reset(env)
        for env in idle:
            mask[env], reset_seeds[env] = True, self.seeds[0]
        obs, _ = self.vec_env.reset(seed=reset_seeds, options={"reset_mask": mask})
        return obs

    def begin(self, envs: list[int], obs: dict) -> None:
        for env in envs:
            slot = self.slots[env]
            slot.phases = _Phases(obs["state"][env] if "state" in obs else None)
            slot.frames = [obs["rgb"][env]] if slot.seed in self.record else None

    def active(self) -> list[int]:
        return [e for e in range(self.n_envs) if self.slots[e].seed is not None]

    def plan(self, active: list[int], obs: dict) -> None:
        """Observe, encode only the frames the next queries read, and query the envs whose chunk ran out."""
        T, n_act = self.policy.n_obs_steps, self.policy.n_action_steps
        for env in active:
            self.windows.append(env, _select(obs, env))
            if self.on_step:
                self.on_step(env, _select(obs, env))
        needs_frame = [e for e in active if len(self.slots[e].actions) < T]
        self.windows.encode(needs_frame, obs["rgb"][needs_frame] if needs_frame else None)
        query = [e for e in active if not self.slots[e].actions]
        if query:
            chunk = self.policy.predict_action(self.windows.batch(query, self.policy.device),
                                               generator=self.generator)["action"]
            self.calls += 1
            for env, plan in zip(query, chunk.cpu().numpy()):
                self.slots[env].actions.extend(plan[:n_act])

    def step(self, active: list[int]):
        """Each active env's next action; the envs render the next frame only where a query or video reads it."""
        step_actions = np.zeros((self.n_envs, 4), dtype=np.float32)
        render_next = [False] * self.n_envs
        for env in active:
            slot = self.slots[env]
            step_actions[env] = slot.actions.popleft()
            render_next[env] = (self.render_every_step or slot.frames is not None
                                or len(slot.actions) < self.policy.n_obs_steps)
        if render_next != self.rendering:
            self.vec_env.set_attr("render_next", render_next)
            self.rendering[:] = render_next
        return self.vec_env.step(step_actions)

    def finish(self, active: list[int], obs: dict, terminated, truncated, info) -> list[int]:
        """Count the step on every active env; the envs whose episode ended are returned."""
        finished = []
        for env in active:
            slot = self.slots[env]
            slot.t += 1
            self.steps += 1
            slot.phases.update(obs["state"][env] if "state" in obs else None, info, env)
            if slot.frames is not None:
                slot.frames.append(obs["rgb"][env])
            if terminated[env] and slot.first_success is None:
                slot.first_success = slot.t
            if terminated[env] or truncated[env]:
                self.results.append(slot.result())
                if slot.frames is not None:
                    self.videos[slot.seed] = slot.video()
                slot.seed = None
                finished.append(env)
        return finished

    def run(self) -> RolloutSummary:
        start = time.perf_counter()
        first = list(range(min(self.n_envs, len(self.pending))))
        obs = self.start_episodes(first, idle=[e for e in range(self.n_envs) if e not in first])
        self.begin(first, obs)
        while active := self.active():
            self.plan(active, obs)
            obs, _, terminated, truncated, info = self.step(active)
            finished = self.finish(active, obs, terminated, truncated, info)
            restart, idle = finished[:len(self.pending)], finished[len(self.pending):]
            idle += [e for e in range(self.n_envs) if e not in active and (terminated[e] or truncated[e])]
            if restart or (idle and self.active()):
                fresh = self.start_episodes(restart, idle)
                for key in obs:
                    obs[key][restart] = fresh[key][restart]
                self.begin(restart, obs)
        wall = time.perf_counter() - start
        results = sorted(self.results, key=lambda r: self.seeds.index(r.seed))
        return RolloutSummary(episodes=results, success_rate=float(np.mean([r.success for r in results])),
                              env_steps=self.steps, wall_s=wall, env_steps_per_s=self.steps / max(wall, 1e-9),
                              policy_calls=self.calls, frames_encoded=self.windows.frames_encoded, videos=self.videos)


@torch.no_grad()
def run_episodes(policy: DiffusionPolicy, obs_keys: tuple[str, ...], vec_env: gym.vector.VectorEnv,
                 seeds: list[int], *, encoder: FrozenVGGTEncoder | None = None, sample_seed: int = 0,
                 render_every_step: bool = False, on_step=None, record: set[int] = frozenset()) -> RolloutSummary:
    """Run one episode per seed on `vec_env` and report success and each episode's phases.

    Only the frames the next query reads (the n_obs_steps before each replanning) are rendered and
    encoded; the other steps run the simulator alone (rendering never changes the physics).
    `render_every_step` renders all frames, e.g. for `on_step(env, obs)`; the episodes of the seeds in
    `record` render every frame and come back as videos."""
    policy.eval()
    return _Rollout(policy, obs_keys, vec_env, seeds, encoder, sample_seed, render_every_step, on_step, record).run()
