"""Far-band episodes to look at: a campaign cell's shipped policy rolled out again, with video, on the new seeds
whose goals lie at or beyond the task's success radius from every demo goal; GIFs and one key-frame figure.

    .venv/bin/python scripts/far_videos.py results/precision/keypoints/vggt_dp/reach-v3.json \
        --run campaigns/precision/run/keypoints --out results/goal/far/keypoints-reach-v3.png

The cell's record (one that keeps its episode table) names its profile, task, training seeds and the snapshot
each shipped; the policy is read from RUN/models/<method>/<task>/seed_<t>/snapshots/ and a token method's closed
loop encoder from RUN/data/tokens/<task>.zarr, RUN being the campaign's work folder of the cell's profile. The
far seeds are those of the first training seed, the table's successes first. A rollout's diffusion noise depends
on the episodes that share its batch, so a video's outcome is its own rollout's and can differ from the table's:
each row gives both. GIFs go beside the models (RUN/far_videos/, not committed), the figure to --out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import load_params  # noqa: E402

sys.path.insert(0, str(ROOT / "scripts"))
from goal_levers import new_seed_rows  # noqa: E402
from keyframes import write_keyframes  # noqa: E402


def far_rows(record: dict, nearest_cm: dict[str, float], radius_cm: float, n: int) -> list[dict]:
    """Up to `n` of the first training seed's episodes on new seeds in the far band, its successes first, each in
    seed order."""
    rows = new_seed_rows(record)
    first = min(r["train_seed"] for r in rows)
    far = [r for r in rows if r["train_seed"] == first and nearest_cm[str(r["seed"])] >= radius_cm]
    return sorted(far, key=lambda r: (not r["success"], r["seed"]))[:n]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", type=Path, help="the cell's record (results/precision/<lever>/<method>/<task>.json)")
    parser.add_argument("--run", type=Path, required=True, help="the campaign's work folder of the cell's profile")
    parser.add_argument("--out", type=Path, required=True, help="the key-frame figure (PNG) to write")
    parser.add_argument("--episodes", type=int, default=4, help="far-band episodes to render")
    parser.add_argument("--view", type=int, default=0, help="the camera the figure shows (0: the first)")
    args = parser.parse_args()

    from goal_bands import task_bands  # MetaWorld: only when rolling out
    from vggtdp.evaluation.evaluate import Evaluator, write_videos

    record = json.loads(args.cell.read_text())
    if not record.get("episode_table"):
        parser.error(f"{args.cell}: no episode_table (a campaign cell keeps it); nothing to choose far seeds from")
    method, task = args.cell.parent.name, args.cell.stem
    params = load_params(ROOT / record["profile"])
    seeds = sorted({r["seed"] for r in new_seed_rows(record)})
    bands = task_bands(task, params.demos_for(task), seeds)
    rows = far_rows(record, bands["nearest_demo_cm"], bands["radius_cm"], args.episodes)
    if not rows:
        print(f"{args.cell}: no new seed in the far band (>= {bands['radius_cm']} cm from every demo goal)")
        return 0
    train_seed, epoch = rows[0]["train_seed"], rows[0]["epoch"]
    checkpoint = args.run / "models" / method / task / f"seed_{train_seed}" / "snapshots" / f"epoch_{epoch:05d}.pt"
    if not checkpoint.is_file():
        parser.error(f"{checkpoint}: no such snapshot; --run must be the work folder the cell was trained in")
    tokens = args.run / "data" / "tokens" / f"{task}.zarr"
    evaluator = Evaluator(params, method, task, tokens_path=tokens if tokens.exists() else None)
    try:
        far = [r["seed"] for r in rows]
        summary = evaluator.evaluate(checkpoint, far, record=set(far))
    finally:
        evaluator.close()
    gifs = write_videos(summary, args.run / "far_videos" / task, f"trainseed{train_seed}_epoch{epoch:05d}")
    again = {e.seed: e for e in summary.episodes}
    videos = {}
    for row, gif in zip(sorted(rows, key=lambda r: r["seed"]), gifs):
        episode = again[row["seed"]]
        ended = episode.phases.get("final_obj_to_target_m")
        label = (f"seed {row['seed']}: nearest demo goal {bands['nearest_demo_cm'][str(row['seed'])]:.1f} cm away"
                 f" · this rollout: {'success' if episode.success else 'failure'}"
                 + (f", ended {100 * ended:.0f} cm from the goal" if ended is not None else "")
                 + f" (table: {'success' if row['success'] else 'failure'})")
        videos[label] = gif
    write_keyframes(videos, args.out, view=args.view)
    print(f"{len(videos)} far-band episodes of {args.cell} -> {args.out} (GIFs in {gifs[0].parent})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
