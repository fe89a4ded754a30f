"""The ten-task table from the campaign's committed cells (results/ten-task/cells/<method>/<task>.json, written
by scripts/campaign.py): results.json, results.md and success.png beside them.

    .venv/bin/python scripts/ten_task_table.py results/ten-task

Per task and method: the unbiased score (the snapshot the protocol ships, rolled out on check seeds no choice
was made on) with its 95 % Wilson interval and episodes, the paper's top-5 protocol figure on the protocol
seeds (`protocol_mean`), and the paper's number. Per task, which pairs of methods lie outside each other's
intervals; the average over the tasks where every method has a cell, the methods ranked by it, and per pair of
methods on how many tasks one is above the other outside the intervals (the paper's claim, VGGT-DP > DP3 > DP,
read cell by cell); how far each cell's failing check-seed
episodes got (the eval stage's phase table: near the object, grasped, the object moved, the final distance of
object, or hand, to the goal). Reads nothing but the cells (and the
paper's numbers in vggtdp/report/paper_results.json), so the table can be rebuilt from what is committed.
The lookup references (VINN on tokens and on the state, `LOOKUPS`) get a table of their own: which learned
methods lie above VINN outside the intervals.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import PAPER_TASKS, TASKS_WITHOUT_PHASE_FLAGS  # noqa: E402
from vggtdp.evaluation.protocol import intervals_overlap, wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402
from vggtdp.report.results import PAPER, method_label  # noqa: E402

METHODS = ("vggt_dp", "dp", "dp3", "state")  # params.yaml's names, in the table's column order
# the memorisation references (no training: the nearest demo frames' chunks), beside the table, not in it
LOOKUPS = ("vinn", "vinn_state")


_SHARE, _CM = (lambda v: f"{100 * v:.0f} %"), (lambda v: f"{v:g}")
PHASES = (("near_object", "near the object", _SHARE), ("grasp_success", "grasped", _SHARE),
          ("object_moved_cm", "object moved (cm)", _CM), ("final_to_goal_cm", "final distance to goal (cm)", _CM))


def cell(record: dict) -> dict:
    check = record["check_seeds"]
    return {"steps": record["train"]["seeds"]["0"]["steps"], "successes": check["successes"],
            "episodes": check["episodes"], "ci95": [round(v, 4) for v in check["ci95"]],
            "protocol_mean": round(record["success_mean"], 4), "commit": record["commit"],
            # the old scheduler timed the whole cell; a campaign's stages are timed by DVC's and MLflow's runs
            "cell_wall_min": round(record["cell_wall_s"] / 60, 1) if "cell_wall_s" in record else None,
            "machine": record.get("machine"),
            "check_failures": record.get("phases", {}).get("check_seeds", {}).get("failures", {})}


def _phase_rows(result: dict) -> list[str]:
    """Per task and method, how far the failing check-seed episodes got. A task whose simulator reports no
    goal distance (MetaWorld's disassemble gives obj_to_target 0 always) shows none, and reach no flags."""
    rows = []
    for task, cells in result["tasks"].items():
        reports_goal = any(c["check_failures"].get("final_to_goal_cm") or c["check_failures"].get("closest_to_goal_cm")
                           for c in cells.values())
        for m in METHODS:
            failures = cells.get(m, {}).get("check_failures")
            if not failures or not failures.get("episodes"):
                continue
            values = [("-" if key not in failures or (key.endswith("goal_cm") and not reports_goal)
                       or (form is _SHARE and task in TASKS_WITHOUT_PHASE_FLAGS) else form(failures[key]))
                      for key, _, form in PHASES]
            rows.append(f"| {task} | {method_label(m)} | {failures['episodes']} | " + " | ".join(values) + " |")
    return rows


BANDS = ("< r/2", "r/2-r", ">= r")  # the nearest demo goal within half the success radius r, within r, beyond


def _band(distance_cm: float, radius_cm: float) -> str:
    return BANDS[0] if distance_cm < radius_cm / 2 else BANDS[1] if distance_cm < radius_cm else BANDS[2]


def goal_coverage(folder: Path, records: dict) -> dict:
    """Per task of goal_bands.json (scripts/goal_bands.py): the share of check goals in each band, the
    nearest-demo ceiling (the share within the radius), and per method whose cell keeps its episode table the
    check-seed successes in each band. {} without goal_bands.json."""
    path = folder / "goal_bands.json"
    if not path.exists():
        return {}
    out = {}
    for task, facts in json.loads(path.read_text())["tasks"].items():
        radius, nearest = facts["radius_cm"], facts["nearest_demo_cm"]
        share = {b: round(sum(_band(d, radius) == b for d in nearest.values()) / len(nearest), 4) for b in BANDS}
        far_object = sum(d >= radius for d in facts["nearest_demo_object_cm"].values()) / len(nearest)
        by_method = {}
        for method, record in records.get(task, {}).items():
            table = record.get("episode_table")
            if not table:
                continue
            rows = [dict(zip(table["columns"], r)) for r in table["data"]]
            rows = [r for r in rows if r["seeds"] == "check_seeds" and str(r["seed"]) in nearest]
            by_method[method] = {b: {"successes": sum(bool(r["success"]) for r in rows if _band(nearest[str(r["seed"])], radius) == b),
                                     "episodes": sum(_band(nearest[str(r["seed"])], radius) == b for r in rows)} for b in BANDS}
        out[task] = {"radius_cm": radius, "radius_note": facts["radius_note"], "share": share,
                     "nearest_demo_ceiling": round(share[BANDS[0]] + share[BANDS[1]], 4),
                     "object_beyond_radius": round(far_object, 4), "methods": by_method}
    return out


def table(folder: Path) -> dict:
    tasks, records = {}, {}
    for task in PAPER_TASKS:
        records[task] = {m: json.loads(p.read_text()) for m in METHODS + LOOKUPS
                         if (p := folder / "cells" / m / f"{task}.json").exists()}
        cells = {m: cell(r) for m, r in records[task].items()}
        if cells:
            tasks[task] = cells
    complete = [t for t in tasks if set(METHODS) <= set(tasks[t])]
    average = {m: round(100 * sum(tasks[t][m]["successes"] / tasks[t][m]["episodes"] for t in complete) / len(complete), 1)
               if complete else None for m in METHODS}
    pooled = {m: _pooled([tasks[t][m] for t in complete]) for m in METHODS} if complete else {}
    lookups = {m: [t for t in tasks if m in tasks[t]] for m in LOOKUPS}
    return {"tasks": tasks, "average_over_complete_tasks": average, "pooled_over_complete_tasks": pooled,
            "complete_tasks": complete,
            "cells_done": sum(m in c for c in tasks.values() for m in METHODS), "cells_total": len(PAPER_TASKS) * len(METHODS),
            "lookup_tasks": lookups, "goal_coverage": goal_coverage(folder, records),
            "lookup_pooled": {m: _pooled([tasks[t][m] for t in ts]) for m, ts in lookups.items() if ts}}


def _pooled(cells: list[dict]) -> dict:
    """The check-seed episodes of several cells as one score (equal episodes per cell: its rate is the average)."""
    successes, episodes = sum(c["successes"] for c in cells), sum(c["episodes"] for c in cells)
    return {"successes": successes, "episodes": episodes,
            "ci95": [round(v, 4) for v in wilson_interval(successes, episodes)]}


def _rate(cell: dict) -> float:
    return cell["successes"] / cell["episodes"]


def reading(result: dict) -> list[str]:
    """The table read against the paper's claim: the ranking by the pooled average, and per pair of methods the
    tasks where one is above the other outside the intervals (the rest lie inside each other's)."""
    complete, pooled = result["complete_tasks"], result["pooled_over_complete_tasks"]
    if not complete:
        return []
    ours = sorted(METHODS, key=lambda m: -_rate(pooled[m]))
    paper = sorted(PAPER["average"], key=lambda m: -PAPER["average"][m])
    lines = [f"Ranked by that average: {' > '.join(method_label(m) for m in ours)} "
             f"(the paper's: {' > '.join(method_label(m) for m in paper)}).", ""]
    for a, b in (("vggt_dp", "dp3"), ("vggt_dp", "dp"), ("dp3", "dp"), ("state", "vggt_dp")):
        above = [t for t in complete if not intervals_overlap(result["tasks"][t][a]["ci95"], result["tasks"][t][b]["ci95"])
                 and _rate(result["tasks"][t][a]) > _rate(result["tasks"][t][b])]
        below = [t for t in complete if not intervals_overlap(result["tasks"][t][a]["ci95"], result["tasks"][t][b]["ci95"])
                 and _rate(result["tasks"][t][a]) < _rate(result["tasks"][t][b])]
        ahead = sum(_rate(result["tasks"][t][a]) > _rate(result["tasks"][t][b]) for t in complete)
        lines.append(f"- {method_label(a)} against {method_label(b)}: above outside the intervals on {len(above)} of "
                     f"{len(complete)} tasks ({', '.join(above) or 'none'}), below outside them on {len(below)} "
                     f"({', '.join(below) or 'none'}); ahead on the point estimate on {ahead}.")
    in_order = [t for t in complete if _rate(result["tasks"][t]["vggt_dp"]) > _rate(result["tasks"][t]["dp3"])
                > _rate(result["tasks"][t]["dp"])]
    lines += [f"- VGGT-DP > DP3 > DP on the point estimates on {len(in_order)} of {len(complete)} tasks "
              f"({', '.join(in_order) or 'none'}).", ""]
    return lines


def lookup_section(result: dict) -> list[str]:
    """The lookup references per task, and which learned methods lie above VINN (tokens) outside the intervals:
    a visual policy that only recalls its demos scores what the lookup scores."""
    done = [t for t in result["tasks"] if any(m in result["tasks"][t] for m in LOOKUPS)]
    if not done:
        return []
    lines = ["## The lookup references", "",
             "VINN (Pari et al. 2021): no training; the action chunk is the softmax(-distance) weighted mean of the "
             "5 nearest demo frames' chunks, by the frozen encoder's pooled tokens (VINN (tokens)) or by the 39-d "
             "state (VINN (state)), features standardised over the demo frames (vggtdp/methods/vinn). Same check "
             "seeds and protocol as the table.", "",
             "| task | " + " | ".join(method_label(m) for m in LOOKUPS) + " | learned methods above VINN (tokens) outside "
             "the intervals | inside or below |", "|---|" + "---|" * len(LOOKUPS) + "---|---|"]
    for task in done:
        cells = result["tasks"][task]
        row = [task] + [("not run" if (c := cells.get(m)) is None else
                         f"{c['successes']}/{c['episodes']} {100 * _rate(c):.0f} % [{100 * c['ci95'][0]:.0f}-"
                         f"{100 * c['ci95'][1]:.0f}]") for m in LOOKUPS]
        base = cells.get("vinn")
        learned = [m for m in METHODS if m in cells]
        above = [m for m in learned if base and not intervals_overlap(cells[m]["ci95"], base["ci95"])
                 and _rate(cells[m]) > _rate(base)]
        row += [", ".join(method_label(m) for m in above) or ("none" if base else "-"),
                ", ".join(method_label(m) for m in learned if m not in above) if base else "-"]
        lines.append("| " + " | ".join(row) + " |")
    pooled = result["lookup_pooled"]
    lines += ["", "Pooled over the tasks each has run: " + "; ".join(
        f"{method_label(m)} {p['successes']}/{p['episodes']} [{100 * p['ci95'][0]:.0f}-{100 * p['ci95'][1]:.0f}] "
        f"on {len(result['lookup_tasks'][m])} tasks" for m, p in pooled.items()) + ".", ""]
    return lines


def coverage_section(result: dict) -> list[str]:
    coverage = result.get("goal_coverage")
    if not coverage:
        return []
    lines = ["## Goal coverage", "",
             "How far each check seed's goal lies from the nearest of the ten demos' goals, cut at the task's "
             "success radius r (scripts/goal_bands.py -> goal_bands.json): the share of check goals in each band, and "
             "the nearest-demo ceiling, the success of a policy that put the object exactly at its nearest demo's goal "
             "(the share within r). Per method, its check-seed successes in each band, where its cell keeps the "
             "episode table (cells made before the campaign kept it show -). Where the goal is fixed, only the object "
             "moves: the last column is the share of check episodes whose object starts beyond r of every demo's.", "",
             "| task | r (cm) | " + " | ".join(f"goals {b}" for b in BANDS) + " | nearest-demo ceiling | "
             + " | ".join(f"{method_label(m)} {BANDS[0]} / {BANDS[1]} / {BANDS[2]}" for m in METHODS + LOOKUPS)
             + " | object beyond r |", "|---|---|" + "---|" * (len(BANDS) + 2 + len(METHODS + LOOKUPS))]
    for task, c in coverage.items():
        row = [task, f"{c['radius_cm']:g}"] + [f"{100 * c['share'][b]:.0f} %" for b in BANDS]
        row.append(f"{100 * c['nearest_demo_ceiling']:.0f} %")
        for m in METHODS + LOOKUPS:
            bands = c["methods"].get(m)
            row.append("-" if bands is None else " / ".join(f"{v['successes']}/{v['episodes']}" for v in bands.values()))
        row.append(f"{100 * c['object_beyond_radius']:.0f} %")
        lines.append("| " + " | ".join(row) + " |")
    notes = sorted({c["radius_note"] for c in coverage.values() if not c["radius_note"].startswith("the object within")})
    return lines + ["", "r: " + "; ".join(f"{t}: {c['radius_note']}" for t, c in coverage.items()
                                          if not c["radius_note"].startswith("the object within")) + "." if notes else "", ""]


def _apart(cells: dict) -> list[str]:
    """Pairs outside each other's 95 % intervals, the higher first."""
    names, out = sorted(cells), []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if not intervals_overlap(cells[a]["ci95"], cells[b]["ci95"]):
                hi, lo = (a, b) if cells[a]["successes"] / cells[a]["episodes"] > cells[b]["successes"] / cells[b]["episodes"] else (b, a)
                out.append(f"{method_label(hi)} > {method_label(lo)}")
    return out


def markdown(result: dict) -> str:
    head = "| task | steps | " + " | ".join(f"{method_label(m)} (ours) | (paper)" for m in METHODS) + " | outside the intervals |"
    lines = ["# The ten-task table at CPU scale", "",
             f"{result['cells_done']} of {result['cells_total']} cells. Ours: the shipped snapshot (the best of five EMA "
             "snapshots on the 20 protocol seeds) on check seeds nothing was chosen on: successes/episodes, rate and 95 % "
             "Wilson interval; in brackets, in %, the paper's protocol on the same training run (the mean of its "
             "top-5 EMA snapshots on the protocol seeds). Paper: its Table 1 "
             "(MetaWorld v2, GPU scale; the state policy is ours only, the ceiling). Written by scripts/ten_task_table.py "
             "from cells/.", "", head, "|---|---|" + "---|---|" * len(METHODS) + "---|"]
    for task, cells in result["tasks"].items():
        steps = sorted({c["steps"] for c in cells.values()})
        row = [task, "/".join(str(s) for s in steps)]
        for m in METHODS:
            c = cells.get(m)
            row.append("not run" if c is None else
                       f"{c['successes']}/{c['episodes']} {100 * c['successes'] / c['episodes']:.0f} % "
                       f"[{100 * c['ci95'][0]:.0f}-{100 * c['ci95'][1]:.0f}] ({100 * c['protocol_mean']:.0f})")
            paper = PAPER["success"].get(task, {}).get(m)
            row.append("-" if paper is None else f"{paper[0]:g} ± {paper[1]:g}")
        row.append("; ".join(_apart({m: c for m, c in cells.items() if m in METHODS})) or "none")
        lines.append("| " + " | ".join(row) + " |")
    pooled = result["pooled_over_complete_tasks"]
    average = ("none yet" if not result["complete_tasks"] else
               ", ".join(f"{method_label(m)} {result['average_over_complete_tasks'][m]} % ({p['successes']}/{p['episodes']} "
                         f"[{100 * p['ci95'][0]:.0f}-{100 * p['ci95'][1]:.0f}])" for m, p in pooled.items())
               + "; outside the intervals: " + ("; ".join(_apart(pooled)) or "none"))
    lines += ["", f"Average over the {len(result['complete_tasks'])} tasks every method has run ({', '.join(result['complete_tasks'])}), "
              f"their check-seed episodes pooled, 95 % Wilson interval: {average}"
              + f" (the paper's over ten: {', '.join(f'{method_label(m)} {v}' for m, v in PAPER['average'].items())}).",
              "", *reading(result), "Commits and wall times per cell: results.json.", "", "![success](success.png)", ""]
    lines += lookup_section(result) + coverage_section(result)
    phases = _phase_rows(result)
    if phases:
        lines += ["## How far the failing episodes got", "",
                  "The check-seed episodes each cell failed (the eval stage's phase table, from the simulator's info): the "
                  "share that came near the object and that grasped it (MetaWorld's flags; reach has none), and "
                  "medians of how far the object moved and of its final distance to the goal (reach: the hand's).", "",
                  "| task | method | failures | " + " | ".join(label for _, label, _ in PHASES) + " |",
                  "|---|---|---:|" + "---:|" * len(PHASES), *phases, ""]
    return "\n".join(lines)


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(result["tasks"]) or ["(none yet)"]
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(tasks)), 3.6))
    shown = list(METHODS) + [m for m in LOOKUPS if result.get("lookup_tasks", {}).get(m)]
    width = 0.8 / len(shown)
    for i, m in enumerate(shown):
        xs, rates, errs = [], [], [[], []]
        for j, task in enumerate(result["tasks"]):
            c = result["tasks"][task].get(m)
            if c is None:
                continue
            rate = c["successes"] / c["episodes"]
            xs.append(j + (i - (len(shown) - 1) / 2) * width)
            rates.append(100 * rate)
            errs[0].append(100 * (rate - c["ci95"][0]))
            errs[1].append(100 * (c["ci95"][1] - rate))
        ax.bar(xs, rates, width, yerr=errs, capsize=2, label=method_label(m), hatch="//" if m in LOOKUPS else None)
    ax.set_xticks(range(len(tasks)), [t.removesuffix("-v3") for t in tasks], rotation=20, fontsize=8)
    ax.set_ylabel("success on check seeds (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"Ten-task table at CPU scale ({result['cells_done']}/{result['cells_total']} cells), 95 % intervals",
                 fontsize=9)
    ax.legend(fontsize=7, ncol=len(shown))
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="the campaign's folder (holding cells/)")
    parser.add_argument("--no-figure", action="store_true", help="results.json and results.md only")
    args = parser.parse_args()
    result = table(args.folder)
    (args.folder / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.folder / "results.md").write_text(markdown(result))
    if not args.no_figure:
        figure(result, args.folder / "success.png")
    print(f"{result['cells_done']}/{result['cells_total']} cells -> {args.folder}/results.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
