"""Goal frames (the `goal_frames@<task>` stage, goal_frames params): frozen-encoder tokens of frames from new
episodes, each labelled with the goal's and the object's position, for VGGT-DP's goal estimator
(methods.vggt_dp.goal_estimator: frames). One .npz per task: tokens [N, V, T, 2C] fp16, goal and object [N, 3] metres,
episode [N] (index into seeds), seeds [E], task and the encoder's fingerprint hash."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vggtdp.data.labels import GOAL, OBJECT
from vggtdp.outputs import temporary_path


class GoalFramesError(ValueError):
    """A goal frames file that does not fit the training asking for it (task, encoder, empty)."""


def write_goal_frames(path: str | Path, *, tokens: np.ndarray, states: np.ndarray, episode: np.ndarray,
                      seeds: list[int], task: str, fingerprint_hash: str) -> Path:
    """Write the set (atomically: a stopped stage leaves no half file); `states` [N, 39] give the labels."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = temporary_path(path, "npz")
    with open(scratch, "wb") as f:
        np.savez(f, tokens=tokens.astype(np.float16), goal=states[:, GOAL].astype(np.float32),
                 object=states[:, OBJECT].astype(np.float32),
                 episode=episode.astype(np.int64), seeds=np.asarray(seeds, np.int64),
                 task=np.asarray(task), fingerprint_hash=np.asarray(fingerprint_hash))
    scratch.replace(path)
    return path


def load_goal_frames(path: str | Path, *, task: str, fingerprint_hash: str) -> dict[str, np.ndarray]:
    """{"tokens", "goal", "object", "episode", "seeds"} of a goal frames file made for `task` by the encoder
    `fingerprint_hash` (the token store's); a GoalFramesError naming the file and the fix otherwise."""
    path = Path(path)
    if not path.is_file():
        raise GoalFramesError(f"goal frames {path} are not there: run `dvc repro goal_frames@{task}`")
    with np.load(path) as data:
        if "object" not in data.files:
            raise GoalFramesError(f"{path} was made before goal frames held the object's position: rerun "
                                  f"`dvc repro goal_frames@{task}`")
        out = {k: data[k] for k in ("tokens", "goal", "object", "episode", "seeds")}
        made_for, made_by = str(data["task"]), str(data["fingerprint_hash"])
    if made_for != task:
        raise GoalFramesError(f"{path} holds goal frames of {made_for}, but training is for {task}: pass "
                              f"data/goal_frames/{task}.npz")
    if made_by != fingerprint_hash:
        raise GoalFramesError(f"{path} was encoded by encoder {made_by}, the token store by {fingerprint_hash}: rerun "
                              f"`dvc repro goal_frames@{task}`")
    if not len(out["tokens"]):
        raise GoalFramesError(f"{path} is empty (goal_frames.episodes: 0): methods.vggt_dp.goal_estimator: frames "
                              f"needs goal_frames.episodes > 0")
    return out
