"""Atomic zarr stores: one writer at a time, written under a scratch name, renamed into place when complete.

A writer holds the store's lock (vggtdp.outputs.output_lock) from start to commit or abort, so a second
writer fails at once instead of deleting the first one's work. It writes to `<path>.partial-<pid>-<hex>`,
whose root attributes say `complete: false`, so a killed writer's leftover is never mistaken for a valid
store; the next writer, holding the lock, knows no live writer owns it and removes it.

Every chunk is checksummed by zarr's crc32c codec (a flipped byte fails on read), and the commit records
the sha256 of every chunk file in the root attributes (`chunk_sha256`), so readers can also refuse
chunk files that are each valid but not where they were written (swapped or copied over).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
from pathlib import Path

import zarr

from vggtdp.outputs import naming_write_errors, output_lock, temporary_path

# crc32c last: it checksums the compressed bytes as they lie on disk
CODECS = (zarr.codecs.BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle"), zarr.codecs.Crc32cCodec())
HASHES = "chunk_sha256"  # root attribute: array name -> chunk file ("c/3/0") -> sha256 of its bytes


def partial_paths(path: Path) -> list[Path]:
    """Scratch copies of `path` left beside it (`<name>.partial...`): a writer's, live or killed."""
    if not path.parent.is_dir():
        return []
    return sorted(p for p in path.parent.iterdir() if p.name.startswith(path.name + ".partial"))


class AtomicZarrGroup:
    """`with AtomicZarrGroup(path, attrs) as store: ...; store.commit()`; leaving without commit removes the partial."""

    def __init__(self, path: str | Path, attrs: dict):
        self.path = Path(path)
        self.tmp = temporary_path(self.path, "partial")
        self._lock = contextlib.ExitStack()
        self._lock.enter_context(output_lock(self.path, "store"))  # a second writer fails here, at once
        try:
            for stale in partial_paths(self.path):  # the lock is ours: these belong to dead writers
                shutil.rmtree(stale)
            self.root = zarr.open_group(self.tmp, mode="w", zarr_format=3)
            self.root.attrs.update({**attrs, "complete": False})
        except BaseException:
            self.abort()
            raise

    def create_timeseries(self, name: str, step_shape: tuple, dtype: str, chunk_steps: int) -> zarr.Array:
        """An array that grows along its first (time) axis."""
        return self.root.create_array(
            name, shape=(0, *step_shape), chunks=(chunk_steps, *step_shape), dtype=dtype, compressors=CODECS,
            # every chunk gets a file, so a deleted chunk is detectable (not silently read as zeros)
            config={"write_empty_chunks": True})

    def create_small(self, name: str, data) -> zarr.Array:
        """A small array written at once (metadata such as episode ends), with the same checksums."""
        return self.root.create_array(name, data=data, compressors=CODECS)

    def commit(self, attrs: dict | None = None) -> Path:
        # Reads the store back once (in the page cache just after writing): ~0.1 s per 100 MB.
        self.root.attrs.update({**(attrs or {}), HASHES: chunk_hashes(self.tmp), "complete": True})
        if self.path.exists():  # os.replace cannot replace a non-empty directory
            old = temporary_path(self.path, "partial-old")  # if killed here, the next writer removes it
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            shutil.rmtree(old)
        else:
            os.replace(self.tmp, self.path)
        self._lock.close()
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)
        self._lock.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.abort()  # after a commit this only makes sure the lock is released; before, it removes the partial
        if isinstance(exc, OSError) and not exc.filename:  # a full disk: name the store, not just the errno
            with naming_write_errors(self.path, "store"):
                raise exc
        return False


def open_readable_group(path: Path, error: type[Exception], what: str, *, missing: str, unreadable: str) -> zarr.Group:
    """The zarr group at `path` (read only), or `error` naming `what`, the path and the fix (`missing`: when
    nothing is there; `unreadable`: when its metadata cannot be read)."""
    if not path.exists():
        raise error(f"{what} {path} does not exist{missing}")
    try:
        return zarr.open_group(path, mode="r")
    except Exception as err:  # zarr raises several types for unreadable metadata
        raise error(f"{what} {path} is not a readable zarr group ({err}); {unreadable}") from None


def chunk_hashes(path: Path) -> dict[str, dict[str, str]]:
    """array name -> chunk file relative to the array (zarr v3 keys: "c/<i>/<j>...") -> sha256 of its bytes."""
    hashes: dict[str, dict[str, str]] = {}
    for file in sorted(path.rglob("*")):
        rel = file.relative_to(path).as_posix()
        if file.is_file() and "/c/" in rel:
            array, chunk = rel.split("/c/", 1)
            hashes.setdefault(array, {})[f"c/{chunk}"] = hashlib.sha256(file.read_bytes()).hexdigest()
    return hashes


def chunk_mismatches(path: Path, recorded: dict[str, dict[str, str]]) -> list[str]:
    """Every chunk file of the store at `path` that is not, byte for byte, the one its commit recorded.
    Reads every chunk file once: ~0.1 s per 100 MB from the page cache, disk speed otherwise."""
    found = chunk_hashes(path)
    problems = []
    for array in sorted(set(recorded) | set(found)):
        want, have = recorded.get(array, {}), found.get(array, {})
        for chunk in sorted(set(want) | set(have)):
            if chunk not in have:
                problems.append(f"array {array}, chunk {chunk}: the file is missing")
            elif chunk not in want:
                problems.append(f"array {array}, chunk {chunk}: a file the writer did not write")
            elif have[chunk] != want[chunk]:
                problems.append(f"array {array}, chunk {chunk}: its bytes differ from those written "
                                f"(sha256 mismatch: corrupted, truncated or swapped)")
    return problems


def describe_mismatches(problems: list[str]) -> str:
    more = f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
    return "; ".join(problems[:3]) + more


def hash_problem(path: Path, attrs: dict) -> str | None:
    """What is wrong with the store's chunk files against the hashes its commit recorded, or None.
    The chunk codecs' crc32c catches a damaged chunk only when it is read, and never a chunk file moved
    to another's place; the hashes catch both before anything is used. Reads every chunk file once:
    ~0.1 s per 100 MB from the page cache, disk speed otherwise (a demo store is 100-300 MB)."""
    if HASHES not in attrs:
        return "records no chunk hashes (written by older code), so its bytes cannot be checked"
    problems = chunk_mismatches(path, attrs[HASHES])
    return describe_mismatches(problems) if problems else None


def count_chunk_files(path: Path, name: str) -> int:
    return sum(len(files) for _, _, files in os.walk(path / name / "c"))


def expected_chunks(array: zarr.Array) -> int:
    return -(-array.shape[0] // array.chunks[0])
