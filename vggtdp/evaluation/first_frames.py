"""First frames of new episodes, and what a marker (the goal) covers in them: the scenes the probes read.

The `probe` stage renders the first frame of `diagnose.n_episodes` new episodes (seeds nothing else
uses) once per task; vggtdp.evaluation.probes fits regressions on them and the eval stage probes each
policy's condition on the same frames (vggtdp.evaluation.policy_checks).
"""

from __future__ import annotations

import contextlib

import numpy as np
from tqdm import tqdm

from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.envs.pointcloud import project


def first_frames(task: str, env_cfg: EnvConfig, seeds: list[int], point_cloud: PointCloudConfig | None = None,
                 progress: bool = True) -> dict[str, np.ndarray]:
    """Reset to each seed and observe once: {"rgb": [N, V, H, W, 3] (env_cfg.cameras), "state",
    "proprio", "gripper", ("point_cloud")}, one row per episode."""
    env = MetaWorldEnv(task, env_cfg, point_cloud, depth=False)
    rows: dict[str, list] = {"rgb": [], "state": [], "proprio": [], "gripper": []}
    if point_cloud is not None:
        rows["point_cloud"] = []
    try:
        for seed in tqdm(seeds, desc=f"first frames {task}", unit="episode", disable=not progress):
            obs = env.reset(seed)
            rows["rgb"].append(np.stack([obs.rgb[c] for c in env_cfg.cameras]))
            for key in ("state", "proprio", "gripper"):
                rows[key].append(getattr(obs, key))
            if point_cloud is not None:
                rows["point_cloud"].append(obs.point_cloud)
    finally:
        env.close()
    return {k: np.stack(v) for k, v in rows.items()}


def moving_frames(task: str, env_cfg: EnvConfig, seeds: list[int], cameras: list[str], frames_per_episode: int,
                  random_steps: int, progress: bool = True) -> dict[str, np.ndarray]:
    """Frames of new episodes with the arm moved at random (the goal frames of `goal_frames@<task>`): each seed's
    episode is reset, then `frames_per_episode` frames are kept, `random_steps` uniform random actions apart (drawn
    from the seed, so a rerun repeats them) -> {"rgb": [N, V, H, W, 3] (`cameras`), "state" [N, 39],
    "episode" [N] (the index into `seeds`)}."""
    env = MetaWorldEnv(task, env_cfg, depth=False)
    rows: dict[str, list] = {"rgb": [], "state": [], "episode": []}
    try:
        for index, seed in enumerate(tqdm(seeds, desc=f"goal frames {task}", unit="episode", disable=not progress)):
            rng = np.random.default_rng(seed)
            obs = env.reset(seed)
            for frame in range(frames_per_episode):
                if frame:
                    for step in range(random_steps):
                        obs, *_ = env.step(rng.uniform(-1.0, 1.0, 4).astype(np.float32),
                                           render=step == random_steps - 1)
                rows["rgb"].append(np.stack([obs.rgb[c] for c in cameras]))
                rows["state"].append(obs.state)
                rows["episode"].append(index)
    finally:
        env.close()
    return {k: np.stack(v) for k, v in rows.items()}


def marker_pixels(env, site: str = "goal", threshold: int = 8) -> dict[str, int]:
    """Pixels per camera that the `site` marker (MetaWorld draws the goal as a small sphere) covers in the
    env's current frame: the pixels whose colour changes by more than `threshold` (of 255) when the
    marker is hidden. A goal no pixel shows cannot be known by a visual method; one of a few pixels can,
    but a probe on pooled features will not find it."""
    names = [env.model.site(i).name for i in range(env.model.nsite)]
    if site not in names:
        raise KeyError(f"{env.task} has no site {site!r}; its sites: {names}")
    shown = env.rig.render(env.data, depth=False)
    with hidden(env.model.site(site).rgba):
        without = env.rig.render(env.data, depth=False)
    return {c: changed_pixels(shown[c].rgb, without[c].rgb, threshold) for c in shown}


def goal_pixels(env, extrinsics: dict[str, np.ndarray], goal: np.ndarray) -> dict[str, np.ndarray]:
    """The world point `goal` (e.g. the state's last three entries) in each of the env's views: (u, v), the
    pixel at row v and column u centred on integers (vggtdp.envs.pointcloud's convention), through each
    camera's intrinsics and `extrinsics` (the observation's, camera-to-world): a goal label from calibration."""
    return {c: project(np.asarray(goal, dtype=float)[None], env.intrinsics[c], extrinsics[c])[0][0] for c in extrinsics}


def marker_centroids(env, site: str = "goal", threshold: int = 8) -> dict[str, np.ndarray | None]:
    """The mean (u, v) of the pixels the `site` marker covers in each view of the current frame (those whose
    colour changes when it is hidden, as marker_pixels counts them); None in a view where it covers none."""
    shown = env.rig.render(env.data, depth=False)
    with hidden(env.model.site(site).rgba):
        without = env.rig.render(env.data, depth=False)
    out = {}
    for camera in shown:
        rows, cols = np.nonzero(np.abs(shown[camera].rgb.astype(np.int16) - without[camera].rgb).max(-1) > threshold)
        out[camera] = np.array([cols.mean(), rows.mean()]) if len(rows) else None
    return out


@contextlib.contextmanager
def hidden(rgba: np.ndarray):
    """A site or geom drawn invisible inside the block (alpha 0), given its model rgba array, e.g.
    `env.model.site("goal").rgba`; the alpha comes back however the block ends."""
    alpha, rgba[3] = float(rgba[3]), 0.0
    try:
        yield
    finally:
        rgba[3] = alpha


def changed_pixels(rgb: np.ndarray, other: np.ndarray, threshold: int = 8) -> int:
    """Pixels of two uint8 [H, W, 3] images whose colour differs by more than `threshold` (of 255) in a channel."""
    return int((np.abs(rgb.astype(np.int16) - other).max(-1) > threshold).sum())
