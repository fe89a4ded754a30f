"""Does a policy place the object at new goals, or only near the goals of its ten demos? (issue 26)

For the committed lever cells of one task (results/precision/<lever>/<method>/<task>.json), reads each
cell's episode table (the eval stage's `episodes.json`, an MLflow table of its run: kept in the cell since
scripts/campaign.py copies it there, else read from this machine's MLflow store), resets the task's
environment at every episode's seed to read its goal (the state's last three entries), and measures how
far each evaluation goal lies from the nearest goal of the cell's demos (the rows scored on the demo seeds;
the cell must have replayed every demo). It then tabulates success by that distance, in bands set by the
task's success radius (pick-out-of-hole: the peg within 7 cm of the goal):

    .venv/bin/python scripts/goal_coverage.py --task pick-out-of-hole-v3

Writes results/precision/goal_coverage/<task>.{json,md,png}. The JSON keeps every cell's episode rows, so cells
whose MLflow runs live on another machine stay in the table: a run on a new machine adds its own cells.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.evaluation.protocol import wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402
from vggtdp.tracking import TableNotFound, load_rows  # noqa: E402

FOLDER = Path("results/precision")
# MetaWorld's success radius, cm between object and goal (reach: hand and goal), of the tasks whose success
# is that radius alone (stick-pull's also needs the stick inserted)
sys.path.insert(0, str(ROOT / "scripts"))
from goal_bands import SUCCESS_RADIUS_CM  # noqa: E402  (each task's radius, from its env's evaluate_state)


def goals(task: str, seeds: list[int]) -> dict[int, list[float]]:
    """seed -> the goal position (metres) of the task's episode reset at that seed."""
    from vggtdp.config import EnvConfig
    from vggtdp.envs.metaworld_env import MetaWorldEnv

    env = MetaWorldEnv(task, EnvConfig(image_size=28), render=False)
    try:
        return {s: [float(v) for v in env.reset(s, render=False).state[-3:]] for s in sorted(set(seeds))}
    finally:
        env.close()


def cell_episodes(cell: dict, uri: str) -> list[dict]:
    """The cell's episode table, a dict per episode: kept in the cell (scripts/campaign.py copies it there), or
    else read from its eval run in the MLflow store at `uri` (TableNotFound when the store lacks it)."""
    table = cell.get("episode_table") or load_rows(cell["mlflow_run"]["run_id"], "episodes.json", uri)
    rows = [dict(zip(table["columns"], row)) for row in table["data"]]
    scored = {r["train_seed"]: r["epoch"] for r in rows if r["seeds"] == "demo_seeds"}  # each seed's scored snapshot
    return [r for r in rows if r["epoch"] == scored.get(r["train_seed"], r["epoch"])]


def with_nearest_demo(rows: list[dict], goal_of: dict[int, list[float]], n_demos: int) -> list[dict]:
    """Every row, each with `nearest_demo_cm`: its goal's distance to the nearest goal of the demo-seed rows'
    seeds (0 for those rows themselves), which must be all `n_demos` demos the policy learnt from."""
    seeds = sorted({r["seed"] for r in rows if r["seeds"] == "demo_seeds"})
    if len(seeds) != n_demos:
        raise ValueError(f"the episode table replays {len(seeds)} demo seeds of the {n_demos} demos: the nearest demo "
                         "goal needs them all (set eval.demo_episodes >= demos.n_episodes)")
    demo = np.array([goal_of[s] for s in seeds])
    return [{k: r[k] for k in ("seeds", "train_seed", "seed", "success", "final_obj_to_target_m") if k in r}
            | {"nearest_demo_cm": round(100 * float(np.min(np.linalg.norm(demo - np.array(goal_of[r["seed"]]), axis=1))), 2)}
            for r in rows]


def _rate(rows: list[dict]) -> dict:
    wins = sum(bool(r["success"]) for r in rows)
    return {"successes": wins, "episodes": len(rows), "ci95": wilson_interval(wins, len(rows)) if rows else None}


def bands(radius_cm: float) -> list[tuple[float, float]]:
    """Nearest demo goal within half the success radius, within it, beyond it: a policy that put the object
    at the nearest demo's goal would succeed in the first two bands and fail in the third."""
    return [(0.0, radius_cm / 2), (radius_cm / 2, radius_cm), (radius_cm, float("inf"))]


def band_table(rows: list[dict], radius_cm: float) -> list[dict]:
    """Success on the demos' own seeds, then on the new seeds band by band."""
    new = [r for r in rows if r["seeds"] == "protocol"]
    return [{"band": "demo seeds"} | _rate([r for r in rows if r["seeds"] == "demo_seeds"])] + [
        {"band": _band_name(low, high)} | _rate([r for r in new if low <= r["nearest_demo_cm"] < high])
        for low, high in bands(radius_cm)]


def _band_name(low: float, high: float) -> str:
    return f"< {high:g} cm" if low == 0 else f">= {low:g} cm" if high == float("inf") else f"{low:g}-{high:g} cm"


def collect(task: str, uri: str, known: dict, folder: Path = ROOT / FOLDER) -> dict:
    """{"<lever>/<method>": cell} for the task's committed cells under `folder`: from `known` (the cells of an
    earlier goal_coverage JSON) where it holds the cell's run, else from the MLflow store at `uri`; cells found
    in neither are named."""
    cells, missing, goal_of = {}, [], {}
    for path in sorted(folder.glob(f"*/*/{task}.json")):
        cell = json.loads(path.read_text())
        key, run_id = f"{path.parent.parent.name}/{path.parent.name}", cell["mlflow_run"]["run_id"]
        if key in known and known[key]["run_id"] == run_id:
            cells[key] = known[key]
            continue
        try:
            rows = cell_episodes(cell, uri)
        except TableNotFound:  # a run of another machine's store: say so, go on
            missing.append(f"{key} (run {run_id})")
            continue
        new = [r["seed"] for r in rows if r["seed"] not in goal_of]
        goal_of.update(goals(task, new) if new else {})
        n_demos = yaml.safe_load((ROOT / cell["profile"]).read_text())["demos"]["n_episodes"]
        cells[key] = {"run_id": run_id, "commit": cell["commit"], "machine": cell.get("machine"),
                      "successes": cell["successes"], "episodes": cell["episodes"], "demos": n_demos,
                      "episodes_by_goal": with_nearest_demo(rows, goal_of, n_demos)}
    return {"cells": cells, "not_in_this_store": missing}


def groups(result: dict) -> dict[tuple[str, int], list[dict]]:
    """(method, demos) -> the rows of its cells: cells are pooled only with cells of one method and demo count."""
    pooled = {}
    for key, cell in result["cells"].items():
        pooled.setdefault((key.split("/")[1], cell["demos"]), []).append(cell)
    return {group: [r for cell in cells for r in cell["episodes_by_goal"]]
            for group, cells in pooled.items() if len(cells) > 1}


def markdown(task: str, radius_cm: float, result: dict) -> str:
    heads = ["its demo seeds (0 cm)"] + [f"new seeds, {_band_name(*band)}" for band in bands(radius_cm)]
    lines = [f"# Success by how far the goal lies from the nearest demo goal: {task}", "",
             "Written by `scripts/goal_coverage.py` from the committed cells' episode tables (MLflow) and the goals "
             f"of their seeds; success radius {radius_cm:g} cm. Each cell: its new seeds and its demo seeds, each rolled "
             "out by every training seed; a band: the new goal's distance to the nearest of the demos' goals; "
             "95 % Wilson intervals. Cells are pooled with cells of the same method and number of demos.", "",
             "| lever / method | demos | " + " | ".join(heads) + " | all new seeds | commit |",
             "|---|---|" + "---|" * (len(heads) + 2)]

    def cells_of(table):
        return " | ".join(f"{b['successes']}/{b['episodes']}" + (f" [{100 * b['ci95'][0]:.0f}-{100 * b['ci95'][1]:.0f}]"
                          if b["ci95"] else "") for b in table)

    for key, cell in result["cells"].items():
        lines.append(f"| {key} | {cell['demos']} | {cells_of(band_table(cell['episodes_by_goal'], radius_cm))} | "
                     f"{cell['successes']}/{cell['episodes']} | {cell['commit'][:10]} |")
    for (method, demos), rows in groups(result).items():
        new = [r for r in rows if r["seeds"] == "protocol"]
        lines.append(f"| **{method}, pooled** | {demos} | {cells_of(band_table(rows, radius_cm))} | "
                     f"{sum(bool(r['success']) for r in new)}/{len(new)} | |")
    if result["not_in_this_store"]:
        lines += ["", "Cells whose episode tables are not in this machine's MLflow store (run it where they ran): "
                  + "; ".join(result["not_in_this_store"]) + "."]
    return "\n".join(lines) + "\n"


def _bar(ax, x: float, band: dict, **style) -> None:
    """A band's success rate with its 95 % interval."""
    if band["episodes"]:
        rate = band["successes"] / band["episodes"]
        low, high = band["ci95"]  # max(): at 0 or n of n the bound and the rate differ by rounding alone
        ax.errorbar(x, 100 * rate, yerr=[[100 * max(rate - low, 0)], [100 * max(high - rate, 0)]],
                    capsize=3, **style)


def write_figure(task: str, radius_cm: float, result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (per_seed, banded) = plt.subplots(1, 2, figsize=(10, 3.6))
    for i, (key, cell) in enumerate(result["cells"].items()):
        by_seed = {}
        for r in (r for r in cell["episodes_by_goal"] if r["seeds"] == "protocol"):
            by_seed.setdefault((r["seed"], r["nearest_demo_cm"]), []).append(bool(r["success"]))
        xs = [d for _, d in by_seed]
        per_seed.scatter(xs, [100 * np.mean(v) for v in by_seed.values()], s=18, alpha=0.7, color=f"C{i}", label=key)
        for j, b in enumerate(band_table(cell["episodes_by_goal"], radius_cm)):
            _bar(banded, j + 0.12 * (i - len(result["cells"]) / 2), b, fmt="o", color=f"C{i}")
    for g, ((method, demos), rows) in enumerate(groups(result).items()):
        for j, b in enumerate(band_table(rows, radius_cm)):
            _bar(banded, j + 0.06 * len(result["cells"]) + 0.12 * g, b, fmt="s", color="black" if g == 0 else "dimgrey",
                 label=f"{method}, {demos} demos, pooled" if j == 0 else None)
    per_seed.axvline(radius_cm, color="grey", ls="--", lw=1)
    per_seed.set_xlabel("goal's distance to the nearest demo goal, cm")
    per_seed.set_ylabel("success % (per evaluation seed)")
    per_seed.legend(fontsize=7)
    labels = ["its demo\nseeds"] + [f"new seeds\n{_band_name(*band)}" for band in bands(radius_cm)]
    banded.set_xticks(range(len(labels)), labels, fontsize=8)
    banded.set_xlabel("goal's distance to the nearest demo goal")
    if len(result["cells"]) > 1:
        banded.legend(fontsize=7)
    banded.set_ylabel("success % (95 % CI)")
    for ax in (per_seed, banded):
        ax.set_ylim(-5, 105)
    fig.suptitle(f"{task}: success by how far the new goal lies from the demos' goals", fontsize=10)
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="pick-out-of-hole-v3", choices=sorted(SUCCESS_RADIUS_CM))
    parser.add_argument("--out", type=Path, default=FOLDER / "goal_coverage", help="folder of <task>.{json,md,png}")
    args = parser.parse_args()
    from vggtdp.config import load_params
    from vggtdp.tracking import tracking_uri

    out = ROOT / args.out / args.task
    known_file = out.with_suffix(".json")
    known = json.loads(known_file.read_text())["cells"] if known_file.exists() else {}
    result = collect(args.task, tracking_uri(load_params(ROOT / "params.yaml").tracking, ROOT), known)
    if not result["cells"]:
        sys.exit(f"goal_coverage: none of the {args.task} cells' episode tables is in this machine's MLflow store "
                 f"({'; '.join(result['not_in_this_store'])})")
    radius_cm = SUCCESS_RADIUS_CM[args.task]
    known_file.parent.mkdir(parents=True, exist_ok=True)
    known_file.write_text(json.dumps({"task": args.task, "success_radius_cm": radius_cm} | result, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(args.task, radius_cm, result))
    write_figure(args.task, radius_cm, result, out.with_suffix(".png"))
    print(f"{len(result['cells'])} cells -> {args.out / args.task}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
