"""Precomputed frozen-VGGT tokens of a demo store, aligned with its frames.

Layout of `data/tokens/<task>.zarr`:
    tokens               float16 [N, V, N_tok, 2C]  N_tok = camera token + N_p patch tokens (+ registers)
    tokens_shifted       float16 [N, K, V, N_tok, 2C]  only with augment.shifted_copies K > 0: the tokens of
                                                    K copies of each frame's views, each shifted (shift_frames)
    tokens_views         float16 [N, K, V, N_tok, 2C]  only for a demo store with view copies K
                                                    (demos.view_augment): the tokens of each moved-camera copy
    meta/episode_ends    int64   [E]                copied from the demo store, to check alignment
Root attributes: format, complete, task, cameras (the V views, in order), fingerprint (everything
that changes the tokens: architecture, weights identity, resolution, layer, token selection, view
mode, dtype), fingerprint_hash, weights ("sha256:..." or "random-seed-N"), demo_identity (the task, episodes
and array bytes of the demo store it was made from, checked against the demos training reads), the
shifted copies' settings (shifted_copies, shift_px; the unshifted tokens do not depend on them), view_copies, and the
sha256 of every chunk file (chunk_sha256, checked by open_token_store).

Only encoder settings are in the fingerprint, and only they and `augment` are in the stage's params, so
changing the pruning ratio or a horizon never recomputes tokens, and changing the encoder always does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import zarr
from tqdm import tqdm

from vggtdp.data.demo_store import VIEW_COPIES, DemoStore, demo_identity
from vggtdp.data.zarr_io import (AtomicZarrGroup, count_chunk_files, expected_chunks, hash_problem,
                                  open_readable_group)
from vggtdp.outputs import settings_hash

FORMAT = "vggtdp-tokens"
FORMAT_VERSION = 1


class TokenStoreError(ValueError):
    pass


@dataclass
class TokenSummary:
    frames: int
    frames_per_s: float
    wall_s: float
    store_bytes: int
    weights: str
    fingerprint_hash: str


def _directory_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def shift_frames(frames: np.ndarray, max_px: int, rng: np.random.Generator) -> np.ndarray:
    """[..., H, W, 3] uint8 views -> the same, each moved by its own random (dy, dx) in [-max_px, max_px]:
    padded by repeating its edge pixels, then cropped back to H x W (DrQ's shift; DP's random crop
    without the zoom)."""
    height, width = frames.shape[-3:-1]
    flat = frames.reshape(-1, height, width, frames.shape[-1])
    padded = np.pad(flat, ((0, 0), (max_px, max_px), (max_px, max_px), (0, 0)), mode="edge")
    top, left = rng.integers(0, 2 * max_px + 1, size=(2, len(flat)))
    out = np.stack([view[y:y + height, x:x + width] for view, y, x in zip(padded, top, left)])
    return out.reshape(frames.shape)


def precompute_tokens(encoder, demos: DemoStore, cameras: list[str], out: str | Path, *, batch_size: int,
                      chunk_steps: int = 16, shifted_copies: int = 0, shift_px: int = 6, shift_seed: int = 0,
                      progress: bool = True) -> TokenSummary:
    """Run the frozen encoder once per demo frame over its V views and write the tokens; with shifted_copies K,
    also K more times over shifted views (seeded by shift_seed), the augmentation training draws from; and once
    per moved-camera copy the demo store holds (demos.view_augment)."""
    missing = [c for c in cameras if c not in demos.cameras]
    if missing:
        raise TokenStoreError(f"{demos.path} has no camera {missing} (it has {demos.cameras}); "
                              "regenerate the demos with these cameras in env.cameras")
    n, view_copies = demos.n_steps, demos.view_copies
    token_shape = (len(cameras), encoder.num_tokens, encoder.token_dim)
    attrs = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": demos.attrs["task"], "cameras": cameras,
             "fingerprint": encoder.fingerprint(), "fingerprint_hash": encoder.fingerprint_hash(),
             "weights": encoder.weights, "demo_identity": demo_identity(demos),
             "shifted_copies": shifted_copies, **({"view_copies": view_copies} if view_copies else {}),
             **({"shift_px": shift_px, "shift_seed": shift_seed} if shifted_copies else {})}
    rng = np.random.default_rng(shift_seed)
    start = time.perf_counter()
    encode_time = 0.0
    with AtomicZarrGroup(out, attrs) as store:
        tokens = store.create_timeseries("tokens", token_shape, "float16", chunk_steps)
        shifted = (store.create_timeseries("tokens_shifted", (shifted_copies, *token_shape), "float16", chunk_steps)
                   if shifted_copies else None)
        views = (store.create_timeseries("tokens_views", (view_copies, *token_shape), "float16", chunk_steps)
                 if view_copies else None)
        rgb = [demos[f"data/rgb/{cam}"] for cam in cameras]
        moved = [demos[f"{VIEW_COPIES}/rgb/{cam}"] for cam in cameras] if view_copies else []
        per_frame = 1 + shifted_copies + view_copies
        with tqdm(total=n * per_frame, desc=f"tokens {attrs['task']}", unit="frame", disable=not progress) as bar:
            for begin in range(0, n, batch_size):
                end = min(begin + batch_size, n)
                frames = np.stack([array[begin:end] for array in rgb], axis=1)  # [b, V, H, W, 3]
                t0 = time.perf_counter()
                tokens.append(encoder.encode_for_storage(torch.from_numpy(frames), torch.float16).cpu().numpy(),
                              axis=0)
                if shifted is not None:
                    copies = [encoder.encode_for_storage(torch.from_numpy(shift_frames(frames, shift_px, rng)),
                                                         torch.float16).cpu().numpy()
                              for _ in range(shifted_copies)]
                    shifted.append(np.stack(copies, axis=1), axis=0)
                if views is not None:
                    copies_rgb = np.stack([array[begin:end] for array in moved], axis=2)  # [b, K, V, H, W, 3]
                    views.append(np.stack([encoder.encode_for_storage(torch.from_numpy(copies_rgb[:, k]),
                                                                      torch.float16).cpu().numpy()
                                           for k in range(view_copies)], axis=1), axis=0)
                encode_time += time.perf_counter() - t0
                bar.update((end - begin) * per_frame)
                bar.set_postfix(fps=f"{end * per_frame / max(encode_time, 1e-9):.1f}")
        store.create_small("meta/episode_ends", demos.episode_ends)
        path = store.commit()
    return TokenSummary(frames=n, frames_per_s=n * per_frame / max(encode_time, 1e-9),
                        wall_s=time.perf_counter() - start, store_bytes=_directory_bytes(path), weights=encoder.weights,
                        fingerprint_hash=attrs["fingerprint_hash"])


def open_token_store(path: str | Path, *, demos: DemoStore | None = None, fingerprint_hash: str | None = None,
                     shifted_copies: int | None = None) -> zarr.Group:
    """Open and validate a token store, optionally against its demo store, the expected encoder and the expected
    number of shifted copies (augment.shifted_copies)."""
    path = Path(path)
    rerun = f"rerun `dvc repro tokens@{path.stem}`"
    root = open_readable_group(path, TokenStoreError, "token store", missing=f"; {rerun}", unreadable=rerun)
    attrs = dict(root.attrs)
    if attrs.get("format") != FORMAT or not attrs.get("complete"):
        raise TokenStoreError(f"{path} is not a complete token store (format={attrs.get('format')!r}, "
                              f"complete={attrs.get('complete')}); {rerun}")
    if fingerprint_hash is not None and attrs["fingerprint_hash"] != fingerprint_hash:
        raise TokenStoreError(f"{path} holds tokens of encoder {attrs['fingerprint_hash']}, but the encoder "
                              f"configured now is {fingerprint_hash}; {rerun}")
    if shifted_copies is not None and attrs.get("shifted_copies", 0) != shifted_copies:
        raise TokenStoreError(f"{path} holds {attrs.get('shifted_copies', 0)} shifted copies of the tokens, but "
                              f"augment.shifted_copies is {shifted_copies}; {rerun}")
    if demos is not None and attrs.get("view_copies", 0) != demos.view_copies:
        raise TokenStoreError(f"{path} holds the tokens of {attrs.get('view_copies', 0)} view copies per frame, but "
                              f"{demos.path} has {demos.view_copies} (demos.view_augment.copies); {rerun}")
    tokens = root["tokens"]
    names = ["tokens"] + ["tokens_shifted"] * bool(attrs.get("shifted_copies", 0)) \
        + ["tokens_views"] * bool(attrs.get("view_copies", 0))
    for name in names:
        if name not in root or count_chunk_files(path, name) != expected_chunks(root[name]):
            raise TokenStoreError(f"{path}: {name} has missing chunk files; {rerun}")
    problem = hash_problem(path, attrs)
    if problem:
        raise TokenStoreError(f"token store {path}: {problem}; delete it and {rerun}")
    if demos is not None:
        _check_made_from(path, attrs, demos)
        ends = root["meta/episode_ends"][:]
        views = root["tokens_views"].shape[:2] if demos.view_copies else (demos.n_steps, 0)
        if tokens.shape[0] != demos.n_steps or not np.array_equal(ends, demos.episode_ends) \
                or views != (demos.n_steps, demos.view_copies):
            raise TokenStoreError(f"{path} ({tokens.shape[0]} frames) is not aligned with {demos.path} "
                                  f"({demos.n_steps} frames); run `dvc repro tokens@{demos.attrs.get('task')}`")
    return root


def _check_made_from(path: Path, attrs: dict, demos: DemoStore) -> None:
    """The token store must be the encoding of exactly these demos: same task, same episodes and bytes."""
    task, made_from = demos.attrs.get("task"), attrs.get("demo_identity")
    fix = f"run `dvc repro tokens@{task}` and train on its store"
    if made_from is None:
        raise TokenStoreError(f"token store {path} (task {attrs.get('task')}) records no demo_identity (written by "
                              f"older code), so it cannot be checked against {demos.path}; {fix}")
    given = demo_identity(demos)
    if attrs.get("task") != task or made_from != given:
        raise TokenStoreError(
            f"token store {path} was made from the demos of {attrs.get('task')} (identity "
            f"{settings_hash(made_from)}), but training reads {demos.path}, demos of {task} (identity "
            f"{settings_hash(given)}); {fix}")
