"""Scripted-expert demonstrations of one task, written to a demo store.

Each attempt is first rolled out without rendering (the simulator alone runs at hundreds of steps
per second) to learn whether the expert succeeds from that seed; only kept seeds are replayed with
cameras and point clouds. The replay is the same trajectory because the simulator and the expert
are deterministic for a seed; the replay checks success again and refuses to keep a mismatch.
"""

from __future__ import annotations

import importlib.metadata
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vggtdp.config import DemosConfig, EnvConfig, PointCloudConfig
from vggtdp.data.demo_store import DemoStoreWriter
from vggtdp.envs.metaworld_env import MetaWorldEnv


class DemoGenerationError(RuntimeError):
    pass


@dataclass
class EpisodeOutcome:
    length: int  # actions taken
    first_success: int | None  # step index of the first success
    success_steps: int


@dataclass
class DemoSummary:
    task: str
    episodes_kept: int
    attempts: int
    expert_success_rate: float  # kept / attempts under the keep rule
    mean_length: float
    steps: int
    recorded_steps_per_s: float  # with rendering, depth and point clouds
    probe_steps_per_s: float  # simulator and expert only
    wall_s: float


def run_episode(env: MetaWorldEnv, seed: int, cfg: DemosConfig, *, render: bool,
                record: dict[str, list] | None = None) -> EpisodeOutcome:
    """Roll out the expert from `seed` under the episode-length rule; append frames to `record`."""
    obs = env.reset(seed, render=render)
    first_success, success_steps, t = None, 0, 0
    while t < cfg.max_steps:
        action = env.expert_action()
        next_obs, _, success, _ = env.step(action, render=render)
        if record is not None:
            _append(record, obs, action, success)
        obs, t = next_obs, t + 1
        if success:
            success_steps += 1
            first_success = t - 1 if first_success is None else first_success
        if first_success is not None and cfg.stop_after_success is not None \
                and t - 1 >= first_success + cfg.stop_after_success:
            break
    return EpisodeOutcome(t, first_success, success_steps)


def _append(record: dict[str, list], obs, action, success) -> None:
    record["data/state"].append(obs.state)
    record["data/proprio"].append(obs.proprio)
    record["data/gripper"].append(obs.gripper)
    record["data/action"].append(action)
    record["data/success"].append(success)
    record["data/point_cloud"].append(obs.point_cloud)
    for cam in obs.rgb:
        record[f"data/rgb/{cam}"].append(obs.rgb[cam])
        record[f"data/depth/{cam}"].append(obs.depth[cam])
        record[f"data/extrinsics/{cam}"].append(obs.extrinsics[cam])


def _versions() -> dict[str, str]:
    names = ("metaworld", "mujoco", "gymnasium", "numpy", "zarr", "vggtdp")
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def generate_demos(task: str, out: str | Path, *, demos: DemosConfig, env_cfg: EnvConfig,
                   point_cloud: PointCloudConfig, progress: bool = True) -> DemoSummary:
    start = time.perf_counter()
    env = MetaWorldEnv(task, env_cfg, point_cloud)
    cloud_shape = (point_cloud.num_points, 6 if point_cloud.use_rgb else 3)
    attrs = {
        "task": task,
        "image_size": env_cfg.image_size,
        "cameras": {c: {"intrinsics": env.intrinsics[c].tolist()} for c in env.cameras},
        "point_cloud": {**asdict(point_cloud), "shape": list(cloud_shape)},
        "params": {"demos": asdict(demos), "env": asdict(env_cfg)},
        "proprio_layout": "q_t: arm joints right_j0..right_j6 (rad), x_t: end-effector xyz (m)",
        "versions": _versions(),
    }
    kept, attempts, lengths = 0, 0, []
    probe_steps, probe_time, record_time = 0, 0.0, 0.0
    bar = tqdm(total=demos.n_episodes, desc=f"demos {task}", unit="ep", disable=not progress)
    try:
        with DemoStoreWriter(out, cameras=env.cameras, image_size=env_cfg.image_size, cloud_shape=cloud_shape,
                             chunk_steps=demos.chunk_steps, attrs=attrs) as writer:
            while kept < demos.n_episodes:
                if attempts == demos.max_attempts:
                    raise DemoGenerationError(
                        f"{task}: only {kept} of {demos.n_episodes} expert episodes met the keep rule "
                        f"(success for >= {demos.min_success_steps} steps within {demos.max_steps} steps) "
                        f"in {attempts} attempts (seeds {demos.seed}..{demos.seed + attempts - 1}). Raise "
                        f"`demos.max_attempts` (or `tasks.{task}.max_attempts`), or relax `min_success_steps`/"
                        f"`max_steps`.")
                seed = demos.seed + attempts
                attempts += 1
                t0 = time.perf_counter()
                probe = run_episode(env, seed, demos, render=False)
                probe_time += time.perf_counter() - t0
                probe_steps += probe.length
                if probe.success_steps < demos.min_success_steps:
                    bar.set_postfix(attempts=attempts)
                    continue
                record = {name: [] for name in writer.arrays}
                t0 = time.perf_counter()
                replay = run_episode(env, seed, demos, render=True, record=record)
                record_time += time.perf_counter() - t0
                if replay != probe:
                    raise DemoGenerationError(f"{task}: seed {seed} replayed differently ({replay} vs {probe}): "
                                              "the simulator is not deterministic here")
                writer.add_episode(record, seed)
                kept += 1
                lengths.append(replay.length)
                bar.update(1)
                bar.set_postfix(attempts=attempts)
            summary = DemoSummary(
                task=task, episodes_kept=kept, attempts=attempts, expert_success_rate=kept / attempts,
                mean_length=float(np.mean(lengths)), steps=int(sum(lengths)),
                recorded_steps_per_s=sum(lengths) / max(record_time, 1e-9),
                probe_steps_per_s=probe_steps / max(probe_time, 1e-9),
                wall_s=time.perf_counter() - start)
            writer.commit(asdict(summary))
    finally:
        bar.close()
        env.close()
    return summary
