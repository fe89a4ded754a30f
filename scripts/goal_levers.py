"""Does a lever reach goals its demos never showed? VGGT-DP's precision-lever cells scored in the far band.

    .venv/bin/python scripts/goal_levers.py

For every VGGT-DP cell of the precision campaign (results/precision/<lever>/vggt_dp/<task>.json) that keeps its
episode table, on reach, pick-out-of-hole and stick-pull: its successes on the new seeds it was rolled out on,
and those of the far band, the new goals at or beyond the task's success radius from every demo goal (the
demos its profile records: scripts/goal_bands.py probes them, and resets MetaWorld at each seed for its goal).
Cells of one design on other seeds are pooled as results/precision/levers.yaml's `replications` say (the paper's
design: `paper`); a cell without an episode table (the old scheduler's) is listed, not scored.
Writes results/goal/summary.json (`tasks.<task>.<lever>`: steps, successes, episodes, far_successes,
far_episodes, commit, with 95 % intervals, and a lever's own check before any rollout: per training seed, the goal
keypoint's median pixel error or the goal estimate's median error in cm) and summary.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import load_params  # noqa: E402
from vggtdp.evaluation.protocol import wilson_interval  # noqa: E402

PRECISION = ROOT / "results" / "precision"
OUT = ROOT / "results" / "goal"
TASKS = ("reach-v3", "pick-out-of-hole-v3", "stick-pull-v3")


def new_seed_rows(record: dict) -> list[dict]:
    """The episode table's rows on the seeds no choice was made on: the protocol seeds of a cell that scores its
    final snapshot only (the precision campaign), else its check seeds."""
    table = record["episode_table"]
    rows = [dict(zip(table["columns"], r)) for r in table["data"]]
    kind = "check_seeds" if any(r["seeds"] == "check_seeds" for r in rows) else "protocol"
    return [r for r in rows if r["seeds"] == kind]


def score(rows: list[dict], nearest_cm: dict[str, float], radius_cm: float) -> dict:
    far = [r for r in rows if nearest_cm[str(r["seed"])] >= radius_cm]
    wins, far_wins = sum(bool(r["success"]) for r in rows), sum(bool(r["success"]) for r in far)
    return {"successes": wins, "episodes": len(rows), "far_successes": far_wins, "far_episodes": len(far)}


def goal_checks(record: dict) -> dict:
    """Per training seed, the lever's check on the probe stage's new first frames before any rollout: the goal
    keypoint's median pixel error (methods.vggt_dp.keypoints), the goal estimate's median error in cm
    (methods.vggt_dp.goal_estimator); none for a design that has neither."""
    checks = {}
    for seed, facts in sorted(record.get("per_seed", {}).items()):
        for key, name, unit in (("keypoint_error", "keypoint_median_px", "median_px"),
                                ("goal_estimate_error", "goal_estimate_median_cm", "median_cm")):
            if (facts.get(key) or {}).get(unit) is not None:
                checks.setdefault(name, {})[seed] = round(facts[key][unit], 2)
    return checks


def _with_intervals(counts: dict) -> dict:
    out = dict(counts)
    out["ci95"] = [round(v, 4) for v in wilson_interval(counts["successes"], counts["episodes"])]
    if counts["far_episodes"]:
        out["far_ci95"] = [round(v, 4) for v in wilson_interval(counts["far_successes"], counts["far_episodes"])]
    return out


def summarise(precision: Path = PRECISION, bands=None) -> dict:
    if bands is None:
        sys.path.insert(0, str(ROOT / "scripts"))
        import goal_bands as bands  # MetaWorld: only when the bands are not given
    spec = yaml.safe_load((precision / "levers.yaml").read_text())
    design_of = {member: design for design, members in (spec.get("replications") or {}).items() for member in members}
    tasks: dict[str, dict] = {}
    unscored, distances = [], {}
    for task in TASKS:
        for path in sorted(precision.glob(f"*/vggt_dp/{task}.json")):
            lever = path.parent.parent.name
            record = json.loads(path.read_text())
            if not record.get("episode_table"):
                unscored.append(path.relative_to(ROOT).as_posix())
                continue
            rows = new_seed_rows(record)
            params = load_params(ROOT / record["profile"])
            key = (record["profile"], task)
            if key not in distances:
                seeds = sorted({r["seed"] for r in rows})
                distances[key] = bands.task_bands(task, params.demos_for(task), seeds)
            facts = distances[key]
            counts = score(rows, facts["nearest_demo_cm"], facts["radius_cm"])
            design = design_of.get(lever, lever)
            pooled = tasks.setdefault(task, {}).setdefault(design, {"steps": record["train"]["seeds"][
                next(iter(record["train"]["seeds"]))]["steps"], "successes": 0, "episodes": 0, "far_successes": 0,
                "far_episodes": 0, "commit": [], "cells": [], "radius_cm": facts["radius_cm"]})
            for name in ("successes", "episodes", "far_successes", "far_episodes"):
                pooled[name] += counts[name]
            for name, by_seed in goal_checks(record).items():
                pooled.setdefault(name, {}).update(by_seed)
            pooled["commit"].append(record["commit"])
            pooled["cells"].append(path.relative_to(ROOT).as_posix())
    for cells in tasks.values():
        for design, pooled in cells.items():
            cells[design] = _with_intervals(pooled)
    return {"tasks": tasks, "without_episode_table": unscored,
            "far_band": "new goals at or beyond the task's success radius from every demo goal"}


def markdown(summary: dict) -> str:
    lines = ["# VGGT-DP's levers in the far band", "",
             "Per task and design (replications pooled): successes on new seeds nothing was chosen on, and in the far "
             "band (new goals at or beyond the success radius from every demo goal), successes/episodes [95 % Wilson "
             "interval]. Written by scripts/goal_levers.py from the precision campaign's cells that keep their episode "
             "tables. Check: the lever's own figure on new first frames before any rollout, per training seed (the goal "
             "keypoint's median pixel error, or the goal estimate's median error in cm).", "",
             "| task | design | steps | new seeds | far band | check | cells |", "|---|---|---|---|---|---|---|"]

    def rate(n, d, ci):
        return f"{n}/{d} [{100 * ci[0]:.0f}-{100 * ci[1]:.0f}]" if d else "0/0"

    def check(c):
        parts = [f"{', '.join(f'{v:g}' for v in c[name].values())} {unit}"
                 for name, unit in (("keypoint_median_px", "px"), ("goal_estimate_median_cm", "cm")) if name in c]
        return "; ".join(parts) or "-"

    for task, cells in summary["tasks"].items():
        for design, c in sorted(cells.items()):
            lines.append(f"| {task} | {design} | {c['steps']} | {rate(c['successes'], c['episodes'], c['ci95'])} | "
                         f"{rate(c['far_successes'], c['far_episodes'], c.get('far_ci95', [0, 0]))} | {check(c)} | "
                         f"{len(c['cells'])} |")
    if summary["without_episode_table"]:
        lines += ["", "Not scored (made before cells kept their episode table): "
                  + ", ".join(summary["without_episode_table"]) + "."]
    return "\n".join(lines) + "\n"


def main() -> int:
    summary = summarise()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (OUT / "summary.md").write_text(markdown(summary))
    print(f"{sum(len(c) for c in summary['tasks'].values())} designs -> {OUT / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
