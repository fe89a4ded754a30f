"""Finished rollouts kept on disk until their stage has written its outputs, so a killed eval or viewpoint
stage resumes where it stopped instead of rolling everything out again (rollouts are seeded: the resumed run
equals an uninterrupted one).

An entry's name hashes everything its rollout depends on: the policy's weights, the episode seeds and the
recorded ones, the evaluator's context (the whole params, method, task, camera perturbation, encoder), the
vggtdp package's source and the simulator's and torch's versions. So a changed input never reads an old
entry, and `.cache/rollouts` can be deleted at any time."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np

import vggtdp
from vggtdp.evaluation.rollout import EpisodeResult, RolloutSummary
from vggtdp.outputs import naming_write_errors, remove_dead_scratch, temporary_path

FOLDER = Path(".cache") / "rollouts"  # under the project root, where the stages run
LIBRARIES = ("torch", "mujoco", "metaworld", "gymnasium", "numpy")


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """The vggtdp package's source and the versions of the libraries a rollout runs on."""
    digest = hashlib.sha256()
    package = Path(vggtdp.__file__).parent
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    for name in LIBRARIES:
        digest.update(f"{name}=={metadata.version(name)}".encode())
    return digest.hexdigest()


def _plain(value):
    return value.item() if isinstance(value, np.generic) else str(value)


class RolloutCache:
    """The rollouts of one stage run, by key; `clear` drops the entries this run read or wrote."""

    def __init__(self, folder: str | Path = FOLDER):
        self.folder, self.used = Path(folder), set()
        remove_dead_scratch(self.folder)  # writes their killed writers did not finish

    def key(self, context: dict, weights: str, seeds: list[int], record: set[int]) -> str:
        blob = json.dumps([code_digest(), context, weights, list(seeds), sorted(record)], sort_keys=True,
                          default=_plain)
        return hashlib.sha256(blob.encode()).hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def get(self, key: str) -> RolloutSummary | None:
        """The summary stored under `key`, or None (none yet, or an unreadable file: it is rolled out again)."""
        self.used.add(key)
        try:
            with np.load(self.path(key)) as stored:
                fields = json.loads(stored["summary"].tobytes())
                videos = {int(name.removeprefix("video_")): stored[name] for name in stored.files
                          if name.startswith("video_")}
        except (FileNotFoundError, OSError, ValueError, KeyError, zipfile.BadZipFile):
            return None
        episodes = [EpisodeResult(**e) for e in fields.pop("episodes")]
        return RolloutSummary(episodes=episodes, videos=videos, **fields)

    def put(self, key: str, summary: RolloutSummary) -> None:
        """Stores `summary` under `key`, whole or not at all (written aside, then renamed)."""
        self.used.add(key)
        fields = {f.name: getattr(summary, f.name) for f in dataclasses.fields(summary) if f.name != "videos"}
        fields["episodes"] = [dataclasses.asdict(e) for e in summary.episodes]
        buffer = io.BytesIO()
        np.savez_compressed(buffer, summary=np.frombuffer(json.dumps(fields, default=_plain).encode(), np.uint8),
                            **{f"video_{seed}": frames for seed, frames in summary.videos.items()})
        self.folder.mkdir(parents=True, exist_ok=True)
        scratch = temporary_path(self.path(key))
        try:
            with naming_write_errors(self.path(key), "kept rollout"):
                scratch.write_bytes(buffer.getvalue())
            os.replace(scratch, self.path(key))
        finally:
            scratch.unlink(missing_ok=True)

    def clear(self) -> None:
        """Drops this run's entries: its outputs are written, so a rerun has nothing to resume."""
        for key in self.used:
            self.path(key).unlink(missing_ok=True)
        self.used.clear()

