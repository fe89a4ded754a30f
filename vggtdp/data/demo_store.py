"""The zarr (v3) demo store: atomic writing, and a reader that validates before anything is used.

Layout of `<task>.zarr` (N steps in all, E episodes, V cameras, H = W = image size, P points):
    data/state               float32 [N, 39]   MetaWorld observation
    data/proprio             float32 [N, 10]   p_t = [q_t (7 arm joints, rad), x_t (end effector, m)]
    data/gripper             float32 [N, 1]    gripper opening in [0, 1]
    data/action              float32 [N, 4]    expert action (dx, dy, dz, grip), clipped to [-1, 1]
    data/success             bool    [N]       info['success'] after the step's action
    data/rgb/<camera>        uint8   [N, H, W, 3]  upright
    data/depth/<camera>      float16 [N, H, W] metres along the optical axis, 0 = nothing seen
    data/extrinsics/<camera> float32 [N, 4, 4] camera-to-world, OpenCV axes (moving cameras move)
    data/point_cloud         float32 [N, P, 3 or 6]  world xyz (+ rgb in [0, 1])
    data/view_copies/...     only with demos.view_augment copies K > 0: each frame from K moved cameras,
        rgb/<camera> uint8 [N, K, H, W, 3], depth/<camera> float16 [N, K, H, W], extrinsics/<camera>
        float32 [N, K, 4, 4] (the moved camera's), point_cloud float32 [N, K, P, 3 or 6] (fused from them)
    meta/episode_ends        int64   [E]       exclusive end index of each episode
    meta/episode_seeds       int64   [E]       the seed that reproduces each episode
Root attributes: format, format_version, complete, task, cameras (intrinsics per camera), image_size, view_copies,
point_cloud settings, the params used, package versions, a summary of the generation and the sha256 of
every chunk file (chunk_sha256, checked by open_demo_store).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from vggtdp.data.zarr_io import (HASHES, AtomicZarrGroup, count_chunk_files, expected_chunks, hash_problem,
                                  open_readable_group, partial_paths)

FORMAT = "vggtdp-demos"
FORMAT_VERSION = 1


class DemoStoreError(ValueError):
    """A demo store that is missing, half-written or inconsistent; the message says what and how to fix."""


VIEW_COPIES = "data/view_copies"


def _per_step_arrays(cameras: list[str], image_size: int, cloud_shape: tuple[int, int], view_copies: int = 0) -> dict:
    """name -> (per-step shape, dtype) of every time-indexed array."""
    h = w = image_size
    arrays = {
        "data/state": ((39,), "float32"),
        "data/proprio": ((10,), "float32"),
        "data/gripper": ((1,), "float32"),
        "data/action": ((4,), "float32"),
        "data/success": ((), "bool"),
        "data/point_cloud": (tuple(cloud_shape), "float32"),
    }
    for cam in cameras:
        arrays[f"data/rgb/{cam}"] = ((h, w, 3), "uint8")
        arrays[f"data/depth/{cam}"] = ((h, w), "float16")
        arrays[f"data/extrinsics/{cam}"] = ((4, 4), "float32")
    if view_copies:
        k = view_copies
        arrays[f"{VIEW_COPIES}/point_cloud"] = ((k, *cloud_shape), "float32")
        for cam in cameras:
            arrays[f"{VIEW_COPIES}/rgb/{cam}"] = ((k, h, w, 3), "uint8")
            arrays[f"{VIEW_COPIES}/depth/{cam}"] = ((k, h, w), "float16")
            arrays[f"{VIEW_COPIES}/extrinsics/{cam}"] = ((k, 4, 4), "float32")
    return arrays


def _layout(attrs: dict) -> dict:
    return _per_step_arrays(attrs["cameras_order"], attrs["image_size"], tuple(attrs["point_cloud"]["shape"]),
                            attrs.get("view_copies", 0))


class DemoStoreWriter:
    """Appends episodes to an atomic store (see vggtdp.data.zarr_io): `commit()` makes it valid."""

    def __init__(self, path: str | Path, *, cameras: list[str], image_size: int,
                 cloud_shape: tuple[int, int], chunk_steps: int, attrs: dict, view_copies: int = 0):
        # a store without copies keeps the attributes it had before they existed
        self.store = AtomicZarrGroup(path, {**attrs, "format": FORMAT, "format_version": FORMAT_VERSION,
                                            "cameras_order": list(cameras),
                                            **({"view_copies": view_copies} if view_copies else {})})
        self.path, self.root = self.store.path, self.store.root
        layout = _per_step_arrays(cameras, image_size, cloud_shape, view_copies)
        try:
            self.arrays = {name: self.store.create_timeseries(name, shape, dtype, chunk_steps)
                           for name, (shape, dtype) in layout.items()}
        except BaseException:
            self.store.abort()  # releases the store's lock
            raise
        self.episode_ends: list[int] = []
        self.episode_seeds: list[int] = []
        self.n_steps = 0

    def add_episode(self, steps: dict[str, np.ndarray], seed: int) -> None:
        """steps: array name -> [L, ...] for every per-step array of the layout."""
        missing = set(self.arrays) - set(steps)
        if missing:
            raise KeyError(f"episode is missing arrays {sorted(missing)}")
        lengths = {name: len(value) for name, value in steps.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"episode arrays differ in length: {lengths}")
        for name, array in self.arrays.items():
            array.append(np.asarray(steps[name], dtype=array.dtype), axis=0)
        self.n_steps += next(iter(lengths.values()))
        self.episode_ends.append(self.n_steps)
        self.episode_seeds.append(int(seed))

    def commit(self, summary: dict) -> Path:
        self.store.create_small("meta/episode_ends", np.array(self.episode_ends, dtype=np.int64))
        self.store.create_small("meta/episode_seeds", np.array(self.episode_seeds, dtype=np.int64))
        return self.store.commit({"summary": summary})

    def abort(self) -> None:
        self.store.abort()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        return self.store.__exit__(exc_type, exc, tb)


@dataclass
class DemoStore:
    """A validated, read-only demo store."""

    path: Path
    root: zarr.Group

    @property
    def attrs(self) -> dict:
        return dict(self.root.attrs)

    @property
    def cameras(self) -> list[str]:
        return list(self.root.attrs["cameras_order"])

    @property
    def view_copies(self) -> int:
        """K: how many moved-camera copies of every frame the store holds (demos.view_augment.copies)."""
        return int(self.root.attrs.get("view_copies", 0))

    @property
    def episode_ends(self) -> np.ndarray:
        return self.root["meta/episode_ends"][:]

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1])

    def __getitem__(self, name: str) -> zarr.Array:
        return self.root[name]

    def episode_slice(self, index: int) -> slice:
        ends = self.episode_ends
        return slice(int(ends[index - 1]) if index > 0 else 0, int(ends[index]))


def open_demo_store(path: str | Path) -> DemoStore:
    """Open and validate a store; every problem is named with a hint on how to fix it."""
    path = Path(path)
    regenerate = f"delete it and rerun its stage (`dvc repro demos@{path.stem}`)"
    leftovers = [] if path.exists() else partial_paths(path)
    hint = f" ({leftovers[0].name} exists: its writer was interrupted, or is still running)" if leftovers else ""
    root = open_readable_group(path, DemoStoreError, "demo store", unreadable=regenerate,
                               missing=f"{hint}; run `dvc repro demos@{path.stem}`")
    attrs = dict(root.attrs)
    if attrs.get("format") != FORMAT:
        raise DemoStoreError(f"{path} is not a vggtdp demo store (format={attrs.get('format')!r}); {regenerate}")
    if attrs.get("format_version") != FORMAT_VERSION:
        raise DemoStoreError(f"{path} has format_version {attrs.get('format_version')}, this code reads "
                             f"{FORMAT_VERSION}; {regenerate}")
    if not attrs.get("complete"):
        raise DemoStoreError(f"demo store {path} is incomplete (its writer did not finish); {regenerate}")
    expected = _layout(attrs)
    try:
        ends = root["meta/episode_ends"][:]
    except Exception as err:
        raise DemoStoreError(f"{path}: meta/episode_ends is unreadable ({err}); {regenerate}") from None
    if len(ends) == 0 or np.any(np.diff(ends) <= 0) or ends[0] <= 0:
        raise DemoStoreError(f"{path}: meta/episode_ends {ends.tolist()} must be positive and increasing")
    n_steps = int(ends[-1])
    for name, (shape, dtype) in expected.items():
        if name not in root:
            raise DemoStoreError(f"{path}: array {name} is missing; {regenerate}")
        array = root[name]
        if array.shape != (n_steps, *shape) or str(array.dtype) != dtype:
            raise DemoStoreError(f"{path}: array {name} has shape {array.shape} {array.dtype}, expected "
                                 f"{(n_steps, *shape)} {dtype} (episode_ends says {n_steps} steps); {regenerate}")
        n_chunks, found = expected_chunks(array), count_chunk_files(path, name)
        if found != n_chunks:
            raise DemoStoreError(f"{path}: array {name} has {found} chunk files, expected {n_chunks}; {regenerate}")
    problem = hash_problem(path, attrs)
    if problem:
        raise DemoStoreError(f"demo store {path}: {problem}; {regenerate}")
    return DemoStore(path, root)


def demo_identity(store: DemoStore, arrays: list[str] | None = None) -> dict:
    """What makes two demo stores the same training data: the task, the episodes and the bytes of each array
    (`arrays`, default all; a digest of the chunk hashes the commit recorded, so nothing is read). The summary's
    timings are left out: demos made again byte for byte have the same identity."""
    import hashlib
    import json

    hashes = store.attrs[HASHES]
    names = sorted(hashes) if arrays is None else sorted(arrays)
    missing = [name for name in names if name not in hashes]
    if missing:
        raise DemoStoreError(f"demo store {store.path} records no chunk hashes for {missing}; "
                             f"delete it and rerun `dvc repro demos@{store.path.stem}`")
    digest = {name: hashlib.sha256(json.dumps(hashes[name], sort_keys=True).encode()).hexdigest()[:16]
              for name in names}
    return {"task": store.attrs.get("task"), "episode_seeds": store["meta/episode_seeds"][:].tolist(),
            "episode_ends": store.episode_ends.tolist(), "arrays": digest}


def verify_chunks(store: DemoStore) -> None:
    """Decode every chunk once (slow for big stores; open_demo_store's hashes already catch changed bytes)."""
    for name in _layout(store.attrs):
        array = store[name]
        for start in range(0, array.shape[0], array.chunks[0]):
            try:
                array[start:start + array.chunks[0]]
            except Exception as err:
                raise DemoStoreError(
                    f"demo store {store.path}: array {name} has a corrupt chunk (chunk {start // array.chunks[0]}, "
                    f"steps {start}..; {type(err).__name__}: {err}); delete the store and rerun "
                    f"`dvc repro demos@{store.path.stem}`") from None
