"""Writing outputs safely: one writer per output, and no half-written file under an output's name.

`output_lock(path)` holds an exclusive lock beside the output (`<path>.writer-lock`) for as long as a
writer works on it; a second writer fails at once with an error naming the holder's pid. The lock is
the kernel's (flock): a killed writer releases it, so a stale lock file never blocks anyone.
`temporary_path(path)` names a scratch file or folder unique to this writer, and `save_atomic` writes
through one and renames it into place, so a kill mid-write leaves the previous file intact.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import uuid
from pathlib import Path
from typing import Iterator

LOCK_SUFFIX = ".writer-lock"


class OutputLockedError(RuntimeError):
    """Another process is writing the same output."""


def temporary_path(path: str | Path, kind: str = "tmp") -> Path:
    """`<path>.<kind>-<pid>-<random>`: two writers never share a scratch name."""
    path = Path(path)
    return path.with_name(f"{path.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def output_lock(path: str | Path, what: str = "output", *, wait: bool = False) -> Iterator[Path]:
    """Hold the exclusive writer lock of `path`; if another process holds it, raise OutputLockedError
    (or, with `wait`, block until it is released)."""
    path = Path(path)
    lock_path = path.with_name(path.name + LOCK_SUFFIX)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise OutputLockedError(
                f"{what} {path} is being written by another process (pid {holder}, lock {lock_path}): "
                f"wait for it to finish or stop it, then rerun") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)  # the lock file stays (removing it would race a waiting writer), empty
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextlib.contextmanager
def naming_write_errors(path: str | Path, what: str = "file") -> Iterator[None]:
    """A failed write (a full disk, a file-size limit) names the output it was writing: the OS's own error
    (`[Errno 27] File too large`) names no file."""
    try:
        yield
    except OSError as err:
        if err.filename:  # names its file already
            raise
        message = (f"could not write {what} {path}: {err.strerror or err} "
                   f"(free disk space or raise the file-size limit, then rerun)")
        raise (OSError(err.errno, message) if err.errno else OSError(message)) from err


def remove_scratch(folder: str | Path) -> list[Path]:
    """Delete the scratch files (`*.tmp-<pid>-<hex>`) that killed writers left in `folder`; call it only
    while holding the folder's writer lock, when no live writer can own one."""
    stale = sorted(Path(folder).glob("*.tmp-*")) if Path(folder).is_dir() else []
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def pid_alive(pid: int) -> bool:
    """A process of this pid runs on this host (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_dead_scratch(folder: str | Path) -> list[Path]:
    """Delete the scratch files in `folder` whose writer (the pid in their name) is gone: the lock-free
    `remove_scratch`, for a folder that live writers share."""
    def writer(path: Path) -> str:
        return path.name.rsplit(".tmp-", 1)[1].split("-")[0]

    stale = [path for path in (sorted(Path(folder).glob("*.tmp-*")) if Path(folder).is_dir() else [])
             if writer(path).isdigit() and not pid_alive(int(writer(path)))]
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write `text` under a scratch name and rename it onto `path` (made with its folders): a reader never
    sees half a file (metrics JSON, reports)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        with naming_write_errors(path):
            tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_json(path: str | Path, data, indent: int = 2) -> Path:
    return write_text_atomic(path, json.dumps(data, indent=indent, default=float) + "\n")  # numpy scalars too


def save_figure(fig, path: str | Path, dpi: int = 110, **options) -> Path:
    """Lay out a matplotlib figure, write it atomically (with its folders) and close it; `options` go to
    savefig (e.g. bbox_inches="tight")."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    tmp = temporary_path(path)
    try:
        with naming_write_errors(path, "figure"):
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png", **options)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return path


def save_atomic(obj, path: str | Path) -> None:
    """torch.save to a name unique to this writer, flushed to disk, then renamed onto `path`. Serialised in
    memory first, so an object that cannot be saved and a disk that cannot take it fail apart (torch's zip
    writer reports the second as a RuntimeError that names no file)."""
    import torch  # here, not at the top: the stores' writers (demos stage) use this module without torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        buffer = io.BytesIO()
        torch.save(obj, buffer)
        with naming_write_errors(path), open(tmp, "wb") as f:
            f.write(buffer.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def settings_hash(settings: dict) -> str:
    """What makes two training runs the same run, as 16 hex digits of the settings' sorted JSON."""
    import hashlib

    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


def resume_state(path: str | Path, fingerprint: str, *, map_location="cpu", writer: bool = True,
                 on_other_run=None) -> dict | None:
    """The state a killed run of the same settings saved at `path`, to resume from; else None, to start over.

    A damaged file (a torn write of an older version, a bad disk) and one saved by a run of other settings
    are moved aside (`<stem>.damaged-<time>`, `<stem>.stale-<fingerprint>`) with a warning, rather than
    failing on every rerun; `on_other_run()` then drops what belonged to that run. Only the `writer` (rank
    0 under data parallel) moves files."""
    import logging
    import time

    import torch

    path, log = Path(path), logging.getLogger(__name__)
    if not path.exists():
        return None
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001  whatever torch.load makes of the bytes (KeyError, EOFError, ...)
        if writer:
            damaged = path.with_name(f"{path.stem}.damaged-{int(time.time())}{path.suffix}")
            os.replace(path, damaged)
            log.warning("%s is damaged (%s): moved to %s, training starts over", path, err, damaged.name)
        return None
    if state.get("fingerprint") == fingerprint:
        return state
    if writer:
        stale = path.with_name(f"{path.stem}.stale-{state.get('fingerprint')}{path.suffix}")
        os.replace(path, stale)
        if on_other_run:
            on_other_run()
        log.warning("%s was trained with other settings (%s, now %s): moved to %s, starting over",
                    path, state.get("fingerprint"), fingerprint, stale.name)
    return None
