"""Atomic zarr stores: written under `<path>.partial`, renamed into place only when complete.

A killed writer leaves only the `.partial` directory, whose root attributes say `complete: false`,
so it can never be mistaken for a valid store; the next writer removes it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import zarr

COMPRESSOR = zarr.codecs.BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")


def partial_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


class AtomicZarrGroup:
    """`with AtomicZarrGroup(path, attrs) as store: ...; store.commit()`; an exception removes the partial."""

    def __init__(self, path: str | Path, attrs: dict):
        self.path = Path(path)
        self.tmp = partial_path(self.path)
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.parent.mkdir(parents=True, exist_ok=True)
        self.root = zarr.open_group(self.tmp, mode="w", zarr_format=3)
        self.root.attrs.update({**attrs, "complete": False})

    def create_timeseries(self, name: str, step_shape: tuple, dtype: str, chunk_steps: int) -> zarr.Array:
        """An array that grows along its first (time) axis."""
        return self.root.create_array(
            name, shape=(0, *step_shape), chunks=(chunk_steps, *step_shape), dtype=dtype, compressors=COMPRESSOR,
            # every chunk gets a file, so a deleted chunk is detectable (not silently read as zeros)
            config={"write_empty_chunks": True})

    def commit(self, attrs: dict | None = None) -> Path:
        self.root.attrs.update({**(attrs or {}), "complete": True})
        if self.path.exists():  # os.replace cannot replace a non-empty directory
            old = self.path.with_name(self.path.name + f".old-{os.getpid()}")
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            shutil.rmtree(old)
        else:
            os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.abort()
        return False


def count_chunk_files(path: Path, name: str) -> int:
    return sum(len(files) for _, _, files in os.walk(path / name / "c"))


def expected_chunks(array: zarr.Array) -> int:
    return -(-array.shape[0] // array.chunks[0])
