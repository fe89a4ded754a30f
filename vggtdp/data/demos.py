"""Scripted-expert demonstrations of one task, written to a demo store.

Each attempt is first rolled out without rendering (the simulator alone runs at hundreds of steps
per second) to learn whether the expert succeeds from that seed; only kept seeds are replayed with
cameras and point clouds. The replay is the same trajectory because the simulator and the expert
are deterministic for a seed; the replay checks success again and refuses to keep a mismatch.
"""

from __future__ import annotations

import importlib.metadata
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vggtdp.config import DemosConfig, EnvConfig, PointCloudConfig
from vggtdp.data.demo_store import VIEW_COPIES, DemoStoreWriter
from vggtdp.envs.cameras import draw_view_poses
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.runtime import die_with_parent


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
    recorded_steps_per_s: float  # with rendering, depth and point clouds, all workers together
    probe_steps_per_s: float  # simulator and expert only
    wall_s: float


TIMINGS = ("recorded_steps_per_s", "probe_steps_per_s", "wall_s")  # DemoSummary's fields no rerun repeats


def run_episode(env: MetaWorldEnv, seed: int, cfg: DemosConfig, *, render: bool,
                record: dict[str, list] | None = None) -> EpisodeOutcome:
    """Roll out the expert from `seed` under the episode-length rule; append frames to `record` (with their
    moved-camera copies when cfg.view_augment asks for them: poses drawn from `seed`)."""
    views = cfg.view_augment
    if render and views.copies:
        env.set_view_poses(draw_view_poses(seed, env.cameras, views.copies, views.degrees, views.position))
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
    copies = obs.view_copies
    if copies is not None:
        record[f"{VIEW_COPIES}/point_cloud"].append(copies.point_cloud)
        for cam in copies.rgb:
            record[f"{VIEW_COPIES}/rgb/{cam}"].append(copies.rgb[cam])
            record[f"{VIEW_COPIES}/depth/{cam}"].append(copies.depth[cam])
            record[f"{VIEW_COPIES}/extrinsics/{cam}"].append(copies.extrinsics[cam])


def _demos_params(demos: DemosConfig) -> dict:
    """The demos section as the store records it; without copies, as it was before they existed."""
    out = asdict(demos)
    if not demos.view_augment.copies:
        del out["view_augment"]
    return out


def _versions() -> dict[str, str]:
    names = ("metaworld", "mujoco", "gymnasium", "numpy", "zarr", "vggtdp")
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


_worker_env: MetaWorldEnv | None = None


def _start_worker(task: str, env_cfg: EnvConfig, point_cloud: PointCloudConfig) -> None:
    global _worker_env
    die_with_parent()

    _worker_env = MetaWorldEnv(task, env_cfg, point_cloud)


def _record_in_worker(seed: int, demos: DemosConfig, names: list[str]):
    record = {name: [] for name in names}
    outcome = run_episode(_worker_env, seed, demos, render=True, record=record)
    return record, outcome


def _recordings(task, seeds, demos, env_cfg, point_cloud, names, env):
    """(seed, record, outcome) for each seed, in seed order; rendered in `demos.workers` processes."""
    if demos.workers == 1 or len(seeds) == 1:
        for seed in seeds:
            record = {name: [] for name in names}
            yield seed, record, run_episode(env, seed, demos, render=True, record=record)
        return
    # One GL context per process: each worker owns an env and renders whole episodes in parallel.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(min(demos.workers, len(seeds)), mp_context=context, initializer=_start_worker,
                               initargs=(task, env_cfg, point_cloud))
    finished = False
    try:
        futures = [pool.submit(_record_in_worker, seed, demos, names) for seed in seeds]
        for seed, future in zip(seeds, futures):
            yield (seed, *future.result())
        finished = True
    finally:
        # A stopped stage (SIGTERM, an error, the consumer closing us) does not wait for the queued episodes.
        pool.shutdown(wait=finished, cancel_futures=not finished)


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
        "params": {"demos": _demos_params(demos), "env": asdict(env_cfg)},
        "proprio_layout": "q_t: arm joints right_j0..right_j6 (rad), x_t: end-effector xyz (m)",
        "versions": _versions(),
    }
    try:
        # 1. Probe seeds without rendering until enough episodes meet the keep rule.
        probes: dict[int, EpisodeOutcome] = {}
        attempts, probe_steps, t0 = 0, 0, time.perf_counter()
        with tqdm(total=demos.n_episodes, desc=f"probe {task}", unit="ep", disable=not progress) as bar:
            while len(probes) < demos.n_episodes:
                if attempts == demos.max_attempts:
                    raise DemoGenerationError(
                        f"{task}: only {len(probes)} of {demos.n_episodes} expert episodes met the keep rule "
                        f"(success for >= {demos.min_success_steps} steps within {demos.max_steps} steps) "
                        f"in {attempts} attempts (seeds {demos.seed}..{demos.seed + attempts - 1}). Raise "
                        f"`demos.max_attempts` (or `tasks.{task}.max_attempts`), or relax `min_success_steps`/"
                        f"`max_steps`.")
                seed = demos.seed + attempts
                attempts += 1
                outcome = run_episode(env, seed, demos, render=False)
                probe_steps += outcome.length
                if outcome.success_steps >= demos.min_success_steps:
                    probes[seed] = outcome
                    bar.update(1)
                bar.set_postfix(attempts=attempts)
        probe_time = time.perf_counter() - t0

        # 2. Replay the kept seeds with cameras and write them, in seed order.
        t0 = time.perf_counter()
        with DemoStoreWriter(out, cameras=env.cameras, image_size=env_cfg.image_size, cloud_shape=cloud_shape,
                             chunk_steps=demos.chunk_steps, attrs=attrs,
                             view_copies=demos.view_augment.copies) as writer, \
                tqdm(total=len(probes), desc=f"record {task}", unit="ep", disable=not progress) as bar:
            for seed, record, replay in _recordings(task, list(probes), demos, env_cfg, point_cloud,
                                                    list(writer.arrays), env):
                if replay != probes[seed]:
                    raise DemoGenerationError(f"{task}: seed {seed} replayed differently ({replay} vs "
                                              f"{probes[seed]}): the simulator is not deterministic here")
                writer.add_episode(record, seed)
                bar.update(1)
            lengths = [p.length for p in probes.values()]
            record_time = time.perf_counter() - t0
            summary = DemoSummary(
                task=task, episodes_kept=len(probes), attempts=attempts,
                expert_success_rate=len(probes) / attempts, mean_length=float(np.mean(lengths)),
                steps=int(sum(lengths)), recorded_steps_per_s=sum(lengths) / max(record_time, 1e-9),
                probe_steps_per_s=probe_steps / max(probe_time, 1e-9), wall_s=time.perf_counter() - start)
            # the store is a DVC output: made again it must be the same bytes, so the stages that read it stay
            # done; the timings go to the stage's record
            writer.commit({k: v for k, v in asdict(summary).items() if k not in TIMINGS})
    finally:
        env.close()
    return summary
