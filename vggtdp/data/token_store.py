"""Precomputed frozen-VGGT tokens of a demo store, aligned with its frames.

Layout of `data/tokens/<task>.zarr`:
    tokens               float16 [N, V, N_tok, 2C]  N_tok = camera token + N_p patch tokens (+ registers)
    meta/episode_ends    int64   [E]                copied from the demo store, to check alignment
Root attributes: format, complete, task, cameras (the V views, in order), fingerprint (everything
that changes the tokens: architecture, weights identity, resolution, layer, token selection, view
mode, dtype), fingerprint_hash, weights ("sha256:..." or "random-seed-N"), demo_store summary, and the
sha256 of every chunk file (chunk_sha256, checked by open_token_store).

Only encoder settings are in the fingerprint and in the stage's params, so changing the pruning
ratio or a horizon never recomputes tokens, and changing the encoder always does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import zarr
from tqdm import tqdm

from vggtdp.data.demo_store import DemoStore
from vggtdp.data.zarr_io import (AtomicZarrGroup, count_chunk_files, expected_chunks, hash_problem,
                                  open_readable_group)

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


def precompute_tokens(encoder, demos: DemoStore, cameras: list[str], out: str | Path, *, batch_size: int,
                      chunk_steps: int = 16, progress: bool = True) -> TokenSummary:
    """Run the frozen encoder once per demo frame over its V views and write the tokens."""
    missing = [c for c in cameras if c not in demos.cameras]
    if missing:
        raise TokenStoreError(f"{demos.path} has no camera {missing} (it has {demos.cameras}); "
                              "regenerate the demos with these cameras in env.cameras")
    n = demos.n_steps
    token_shape = (len(cameras), encoder.num_tokens, encoder.token_dim)
    attrs = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": demos.attrs["task"], "cameras": cameras,
             "fingerprint": encoder.fingerprint(), "fingerprint_hash": encoder.fingerprint_hash(),
             "weights": encoder.weights, "demo_summary": demos.attrs.get("summary", {})}
    start = time.perf_counter()
    encode_time = 0.0
    with AtomicZarrGroup(out, attrs) as store:
        tokens = store.create_timeseries("tokens", token_shape, "float16", chunk_steps)
        rgb = [demos[f"data/rgb/{cam}"] for cam in cameras]
        with tqdm(total=n, desc=f"tokens {attrs['task']}", unit="frame", disable=not progress) as bar:
            for begin in range(0, n, batch_size):
                end = min(begin + batch_size, n)
                frames = torch.from_numpy(np.stack([array[begin:end] for array in rgb], axis=1))  # [b, V, H, W, 3]
                t0 = time.perf_counter()
                batch = encoder.encode_for_storage(frames, torch.float16).cpu().numpy()
                encode_time += time.perf_counter() - t0
                tokens.append(batch, axis=0)
                bar.update(end - begin)
                bar.set_postfix(fps=f"{end / max(encode_time, 1e-9):.1f}")
        store.create_small("meta/episode_ends", demos.episode_ends)
        path = store.commit()
    return TokenSummary(frames=n, frames_per_s=n / max(encode_time, 1e-9), wall_s=time.perf_counter() - start,
                        store_bytes=_directory_bytes(path), weights=encoder.weights,
                        fingerprint_hash=attrs["fingerprint_hash"])


def open_token_store(path: str | Path, *, demos: DemoStore | None = None,
                     fingerprint_hash: str | None = None) -> zarr.Group:
    """Open and validate a token store, optionally against its demo store and the expected encoder."""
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
    tokens = root["tokens"]
    if count_chunk_files(path, "tokens") != expected_chunks(tokens):
        raise TokenStoreError(f"{path}: tokens has missing chunk files; {rerun}")
    problem = hash_problem(path, attrs)
    if problem:
        raise TokenStoreError(f"token store {path}: {problem}; delete it and {rerun}")
    if demos is not None:
        ends = root["meta/episode_ends"][:]
        if tokens.shape[0] != demos.n_steps or not np.array_equal(ends, demos.episode_ends):
            raise TokenStoreError(f"{path} ({tokens.shape[0]} frames) is not aligned with {demos.path} "
                                  f"({demos.n_steps} frames); {rerun}")
    return root
