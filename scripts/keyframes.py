"""Key frames of rollout GIFs (the eval stage's videos), one row a video, to set beside a phase table:
evenly spaced env steps over the longest video, each column the same step in every row; a video that ended
sooner (a success) shows its last frame there, marked "ended". A GIF holds the policy's views side by side
(each as wide as high; the state method records the first camera alone); `--view K` keeps the K-th of each.
A video given with its cell's JSON (`LABEL=GIF@CELL.json`, a campaign cell that keeps its `episode_table`) is
labelled with its episode's phases as the simulator measured them: grasped, how far the object moved, how far
from the goal it ended.

    .venv/bin/python scripts/keyframes.py OUT.png "state=A.gif@state.json" "vggt_dp=B.gif@vggt_dp.json" --view 0
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import TASKS_WITHOUT_PHASE_FLAGS  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402

# write_videos keeps every k-th env step and shows it for 100 * k ms (a GIF writer may merge identical frames
# and add their durations): a frame's start time says its env step
MS_PER_STEP = 100


def read_video(path: Path, view: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """(frames, the env step each frame starts at, the env steps the video spans) of one of the eval stage's
    GIFs; with `view`, that view alone."""
    from PIL import Image, ImageSequence

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video (the eval stage writes them under its videos folder)")
    with Image.open(path) as gif:  # one decoding gives the frames and their durations
        pairs = [(np.asarray(frame.convert("RGB")), frame.info.get("duration", MS_PER_STEP))
                 for frame in ImageSequence.Iterator(gif)]
    frames, durations = np.stack([f for f, _ in pairs]), [d for _, d in pairs]
    if view is not None:
        size, views = frames.shape[1], frames.shape[2] // frames.shape[1]
        if view >= views:
            raise ValueError(f"{path}: --view {view}, but the video holds {views} view(s) side by side")
        frames = frames[:, :, view * size:(view + 1) * size]
    starts = np.concatenate([[0], np.cumsum(durations[:-1])]) / MS_PER_STEP
    return frames, starts, round(sum(durations) / MS_PER_STEP)


def episode_phases(video: Path, cell: Path) -> str:
    """A line of the video's episode phases from its cell's episode table, found by the GIF's name
    (`trainseed<t>_epoch<e>_seed<s>_<outcome>.gif`, as write_videos names it); the cell's file is named by
its task (results/precision/<lever>/<method>/<task>.json)."""
    match = re.fullmatch(r"trainseed(\d+)_epoch(\d+)_seed(\d+)_\w+\.gif", video.name)
    if not match:
        raise ValueError(f"{video.name}: not an eval-stage video name (trainseed<t>_epoch<e>_seed<s>_<outcome>.gif)")
    table = json.loads(cell.read_text()).get("episode_table")
    if table is None:
        raise ValueError(f"{cell}: no episode_table (cells keep it from scripts/campaign.py of 2026-12-22 on)")
    train_seed, epoch, seed = map(int, match.groups())
    for row in table["data"]:
        e = dict(zip(table["columns"], row))
        if (e["train_seed"], e["epoch"], e["seed"]) == (train_seed, epoch, seed):
            outcome = f"{'success' if e['success'] else 'failure'} at step {e['length']}"
            ended = f"ended {100 * e['final_obj_to_target_m']:.0f} cm from the goal"
            if cell.stem in TASKS_WITHOUT_PHASE_FLAGS:  # reach: no object, the hand's distance is the measure
                return f"{outcome}: the hand {ended}"
            grasped = "grasped" if e.get("grasp_success") else "no grasp"
            return f"{outcome}: {grasped}, object moved {100 * e['object_moved_m']:.0f} cm, {ended}"
    raise ValueError(f"{cell}: no episode of training seed {train_seed}, epoch {epoch}, seed {seed}")


def key_steps(lengths: list[int], columns: int) -> list[int]:
    """`columns` env steps from the first to the last of the longest video, evenly spaced."""
    return [round(i * (max(lengths) - 1) / (columns - 1)) for i in range(columns)]


def write_keyframes(videos: dict[str, Path], path: Path, columns: int = 7, view: int | None = None,
                    cells: dict[str, Path] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = {label: read_video(p, view) for label, p in videos.items()}
    steps = key_steps([length for _, _, length in clips.values()], columns)
    widest = max(frames.shape[2] / frames.shape[1] for frames, _, _ in clips.values())
    fig, axes = plt.subplots(len(clips), columns, figsize=(1.5 * widest * columns, 1.9 * len(clips)), squeeze=False)
    for row, (label, (frames, starts, length)) in zip(axes, clips.items()):
        for ax, step in zip(row, steps):
            ax.imshow(frames[np.searchsorted(starts, step, side="right") - 1])
            ax.set_xticks([])
            ax.set_yticks([])
            ended = step >= length
            ax.set_xlabel(f"step {step}" + (" (ended)" if ended else ""), fontsize=7)
        cell = (cells or {}).get(label)
        heading = label + (f" · {episode_phases(videos[label], cell)}" if cell else "")
        text = row[0].text(0, 1.04, heading, transform=row[0].transAxes, fontsize=8, fontweight="bold", ha="left")
        text.set_in_layout(False)  # a row's heading runs across its frames, not in the first one's margin
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="the PNG to write")
    parser.add_argument("videos", nargs="+", help="LABEL=PATH.gif[@CELL.json], one a row, top to bottom")
    parser.add_argument("--columns", type=int, default=7, help="key frames a row")
    parser.add_argument("--view", type=int, help="keep this view of each video (0: the first camera)")
    args = parser.parse_args()
    videos, cells = {}, {}
    for item in args.videos:
        label, sep, path = item.rpartition("=")
        if not sep:
            parser.error(f"{item!r}: give each video as LABEL=PATH.gif[@CELL.json]")
        video, _, cell = path.partition("@")
        videos[label] = Path(video)
        if cell:
            cells[label] = Path(cell)
    write_keyframes(videos, args.out, args.columns, args.view, cells)
    print(f"{len(videos)} videos -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
