"""Multi-view scenes for geometry pretraining: MetaWorld renders with exact depth and cameras, in zarr.

A scene is one moment of one episode (objects placed by the task's random reset, the arm moved by
the noisy expert or by smoothed random actions) seen by `views_per_scene` cameras, each moved and
turned at random around a standard MetaWorld camera. Episodes are rendered in `workers` spawn
processes (one GL context and one torch thread each) and written in order to an atomic zarr store;
a store whose settings fingerprint matches is reused, so a rerun of the stage does not render again.

Store layout (first axis: scene):
  images [N, V, H, W, 3] uint8 upright RGB     depth [N, V, H, W] float16 metres, 0 = background
  cam_to_world [N, V, 4, 4] float32 (OpenCV)   intrinsics [N, V, 3, 3] float32
  camera_index [N, V] int8 (into attrs.cameras) task_index [N] int16, episode [N] int32, heldout [N] bool
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import zarr
from tqdm import tqdm

from vggtdp.config import EnvConfig, PretrainConfig
from vggtdp.data.zarr_io import AtomicZarrGroup, count_chunk_files, expected_chunks, open_readable_group
from vggtdp.envs.metaworld_env import MetaWorldEnv

FORMAT_VERSION = 1
DATA_KEYS = ("tasks", "cameras", "views_per_scene", "image_size", "max_depth", "position_jitter", "rotation_jitter",
             "episodes_per_task", "heldout_episodes", "frames_per_episode", "max_episode_steps", "action_noise",
             "random_action_episodes", "seed")
ARRAYS = ("images", "depth", "cam_to_world", "intrinsics", "camera_index", "task_index", "episode", "heldout")
CHUNK_SCENES = 32


class SceneStoreError(RuntimeError):
    """A scene store is missing, incomplete, corrupt or made with other settings."""


def data_settings(cfg: PretrainConfig) -> dict:
    return {k: getattr(cfg, k) for k in DATA_KEYS}


def data_fingerprint(cfg: PretrainConfig) -> str:
    blob = json.dumps({"version": FORMAT_VERSION, **data_settings(cfg)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class EpisodeJob:
    task: str
    task_index: int
    episode: int  # index within the task
    seed: int
    heldout: bool


def episode_jobs(cfg: PretrainConfig) -> list[EpisodeJob]:
    jobs = []
    for t, task in enumerate(cfg.tasks):
        for e in range(cfg.episodes_per_task):
            jobs.append(EpisodeJob(task, t, e, cfg.seed + t * cfg.episodes_per_task + e,
                                   e >= cfg.episodes_per_task - cfg.heldout_episodes))
    return jobs


# ----------------------------------------------------------------------------- rendering (worker side)

_ENVS: dict = {}  # per worker process: task -> MetaWorldEnv (one GL context each, reused across episodes)


def _worker_init() -> None:
    torch.set_num_threads(1)


def _env(task: str, cfg: PretrainConfig):
    if task not in _ENVS:
        env_cfg = EnvConfig(cameras=list(cfg.cameras), image_size=cfg.image_size, fast_render=True,
                            max_depth=cfg.max_depth)
        _ENVS[task] = MetaWorldEnv(task, env_cfg, render=True, depth=True)
    return _ENVS[task]


def render_episode(job: EpisodeJob, cfg: PretrainConfig) -> dict[str, np.ndarray]:
    """Roll one episode out and render its `frames_per_episode` scenes; arrays with a leading scene axis."""
    env = _env(job.task, cfg)
    rng = np.random.default_rng([cfg.seed, job.task_index, job.episode])
    env.reset(job.seed, render=False)
    random_actions = rng.random() < cfg.random_action_episodes
    moments = set(rng.choice(cfg.max_episode_steps, size=cfg.frames_per_episode, replace=False).tolist())
    rig, V = env.rig, cfg.views_per_scene
    out = {"images": [], "depth": [], "cam_to_world": [], "intrinsics": [], "camera_index": []}
    action = np.zeros(4, dtype=np.float32)
    for step in range(max(moments) + 1):
        if step in moments:
            chosen = rng.choice(len(cfg.cameras), size=V, replace=False)
            frames = [rig.render_moved(env.data, cfg.cameras[c],
                                       offset=rng.uniform(-cfg.position_jitter, cfg.position_jitter, 3),
                                       rpy=rng.uniform(-cfg.rotation_jitter, cfg.rotation_jitter, 3))
                      for c in chosen]
            out["images"].append(np.stack([f.rgb for f in frames]))
            out["depth"].append(np.stack([f.depth for f in frames]).astype(np.float16))
            out["cam_to_world"].append(np.stack([f.extrinsics for f in frames]).astype(np.float32))
            out["intrinsics"].append(np.stack([rig.intrinsics(cfg.cameras[c]) for c in chosen]).astype(np.float32))
            out["camera_index"].append(chosen.astype(np.int8))
        if random_actions:  # a smoothed random walk reaches poses the expert never visits
            action = np.clip(0.8 * action + rng.normal(0, 0.5, 4), -1, 1).astype(np.float32)
        else:
            action = np.clip(env.expert_action() + rng.normal(0, cfg.action_noise, 4), -1, 1).astype(np.float32)
        env.step(action, render=False)
    arrays = {k: np.stack(v) for k, v in out.items()}
    n = cfg.frames_per_episode
    arrays["task_index"] = np.full(n, job.task_index, dtype=np.int16)
    arrays["episode"] = np.full(n, job.episode, dtype=np.int32)
    arrays["heldout"] = np.full(n, job.heldout, dtype=bool)
    return arrays


def _render_job(args) -> dict[str, np.ndarray]:
    job, cfg = args
    return render_episode(job, cfg)


# ----------------------------------------------------------------------------- the store


def generate_scenes(cfg: PretrainConfig, path: str | Path, *, progress: bool = True) -> Path:
    """Render every episode of `cfg` into the zarr store at `path` (atomically)."""
    path = Path(path)
    jobs = episode_jobs(cfg)
    V, S = cfg.views_per_scene, cfg.image_size
    shapes = {"images": ((V, S, S, 3), "uint8"), "depth": ((V, S, S), "float16"),
              "cam_to_world": ((V, 4, 4), "float32"), "intrinsics": ((V, 3, 3), "float32"),
              "camera_index": ((V,), "int8"), "task_index": ((), "int16"), "episode": ((), "int32"),
              "heldout": ((), "bool")}
    attrs = {"format_version": FORMAT_VERSION, "fingerprint": data_fingerprint(cfg), "settings": data_settings(cfg)}
    with AtomicZarrGroup(path, attrs) as store:
        arrays = {k: store.create_timeseries(k, shape, dtype, CHUNK_SCENES) for k, (shape, dtype) in shapes.items()}
        buffers: dict[str, list] = {k: [] for k in ARRAYS}
        written = 0

        def flush(final: bool = False):
            nonlocal written
            pending = sum(len(b) for b in buffers["episode"])
            if pending and (final or pending >= CHUNK_SCENES):
                for k in ARRAYS:
                    block = np.concatenate(buffers[k])
                    arrays[k].append(block)
                    buffers[k] = []
                written += pending

        ctx = mp.get_context("spawn")  # a fresh process per worker: GL contexts do not survive fork
        with ctx.Pool(cfg.workers, initializer=_worker_init) as pool, \
                tqdm(total=len(jobs), desc="pretrain scenes", unit="episode", disable=not progress) as bar:
            for result in pool.imap(_render_job, [(job, cfg) for job in jobs], chunksize=1):
                for k in ARRAYS:
                    buffers[k].append(result[k])
                flush()
                bar.update(1)
        flush(final=True)
        store.commit({"n_scenes": written, "n_heldout": int(np.asarray(arrays["heldout"][:]).sum())})
    return path


def open_scene_store(path: str | Path, cfg: PretrainConfig | None = None) -> zarr.Group:
    """Open and validate a scene store; with `cfg`, also check it was made with these settings."""
    path = Path(path)
    root = open_readable_group(path, SceneStoreError, "scene store", missing=" (the pretrain stage renders it)",
                               unreadable="delete it and rerun")
    attrs = dict(root.attrs)
    if not attrs.get("complete"):
        raise SceneStoreError(f"scene store {path} is incomplete (a killed writer); delete it and rerun")
    if attrs.get("format_version") != FORMAT_VERSION:
        raise SceneStoreError(f"scene store {path} has format {attrs.get('format_version')}, expected {FORMAT_VERSION}")
    if cfg is not None and attrs.get("fingerprint") != data_fingerprint(cfg):
        raise SceneStoreError(f"scene store {path} was rendered with other settings ({attrs.get('fingerprint')}, "
                              f"now {data_fingerprint(cfg)})")
    n = attrs.get("n_scenes")
    for name in ARRAYS:
        if name not in root:
            raise SceneStoreError(f"scene store {path} lacks array {name!r}; delete it and rerun")
        array = root[name]
        if array.shape[0] != n:
            raise SceneStoreError(f"scene store {path}: {name} has {array.shape[0]} scenes, attrs say {n}")
        if count_chunk_files(path, name) != expected_chunks(array) * _chunks_per_row(array):
            raise SceneStoreError(f"scene store {path}: chunk files of {name!r} are missing; delete it and rerun")
    return root


def _chunks_per_row(array: zarr.Array) -> int:
    return int(np.prod([-(-s // c) for s, c in zip(array.shape[1:], array.chunks[1:])], dtype=np.int64))


def ensure_scenes(cfg: PretrainConfig, path: str | Path, *, progress: bool = True) -> tuple[zarr.Group, bool]:
    """The scene store for `cfg`: reused when valid and made with the same settings, else rendered.
    Returns (store, reused)."""
    try:
        return open_scene_store(path, cfg), True
    except SceneStoreError as err:
        if Path(path).exists():
            print(f"rendering the scenes again: {err}")
    generate_scenes(cfg, path, progress=progress)
    return open_scene_store(path, cfg), False


@dataclass
class SceneSet:
    """Scenes in memory as torch tensors (uint8 images, fp16 depth)."""

    images: torch.Tensor  # [N, V, H, W, 3] uint8
    depth: torch.Tensor  # [N, V, H, W] float16
    cam_to_world: torch.Tensor  # [N, V, 4, 4] float32
    intrinsics: torch.Tensor  # [N, V, 3, 3] float32
    camera_index: torch.Tensor  # [N, V] long
    task_index: torch.Tensor  # [N] long

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, indices) -> "SceneSet":
        indices = torch.as_tensor(indices, dtype=torch.long)
        return SceneSet(**{k: v[indices] for k, v in asdict(self).items()})

    def batch(self, scene_indices, view_indices=None) -> dict[str, torch.Tensor]:
        """float images [B, S, 3, H, W] in [0, 1], depth [B, S, H, W] (0 = no surface), poses, intrinsics.
        view_indices [B, S] picks (and orders) views of each scene; default all, in stored order."""
        idx = torch.as_tensor(scene_indices, dtype=torch.long)
        if view_indices is None:
            view_indices = torch.arange(self.images.shape[1]).expand(len(idx), -1)
        rows = idx[:, None].expand_as(view_indices)
        return {"images": self.images[rows, view_indices].permute(0, 1, 4, 2, 3).float() / 255.0,
                "depth": self.depth[rows, view_indices].float(),
                "cam_to_world": self.cam_to_world[rows, view_indices],
                "intrinsics": self.intrinsics[rows, view_indices],
                "camera_index": self.camera_index[rows, view_indices]}


def resize_batch(batch: dict[str, torch.Tensor], size: int) -> dict[str, torch.Tensor]:
    """A batch of `SceneSet.batch` at size x size pixels: images by antialiased bilinear resampling, depth
    by nearest sample (a mean would blend surfaces at edges), intrinsics scaled with pixel centres at
    integer coordinates (u' = (u + 1/2) s - 1/2). Poses and fields of view are unchanged."""
    B, S, _, H, W = batch["images"].shape
    if (H, W) == (size, size):
        return batch
    images = torch.nn.functional.interpolate(batch["images"].flatten(0, 1), size=(size, size), mode="bilinear",
                                             antialias=True, align_corners=False)
    depth = torch.nn.functional.interpolate(batch["depth"].flatten(0, 1)[:, None], size=(size, size),
                                            mode="nearest-exact")[:, 0]
    scale = torch.tensor([size / W, size / H], dtype=batch["intrinsics"].dtype)
    intrinsics = batch["intrinsics"].clone()
    intrinsics[..., [0, 1], [0, 1]] *= scale
    intrinsics[..., [0, 1], [2, 2]] = (intrinsics[..., [0, 1], [2, 2]] + 0.5) * scale - 0.5
    return {**batch, "images": images.reshape(B, S, 3, size, size), "depth": depth.reshape(B, S, size, size),
            "intrinsics": intrinsics}

def load_scene_sets(root: zarr.Group) -> tuple[SceneSet, SceneSet]:
    """(training scenes, held-out scenes) in memory."""
    arrays = {k: np.asarray(root[k][:]) for k in ARRAYS}
    heldout = arrays.pop("heldout")
    arrays.pop("episode")
    for k in ("camera_index", "task_index"):
        arrays[k] = arrays[k].astype(np.int64)

    def load(mask):
        return SceneSet(**{k: torch.from_numpy(np.ascontiguousarray(v[mask])) for k, v in arrays.items()})

    return load(~heldout), load(heldout)


def scene_store_bytes(path: str | Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())
