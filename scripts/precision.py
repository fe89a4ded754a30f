"""The levers on the precision gap (issue 26, item 2), as a campaign (vggtdp/campaigns.py).

results/precision/levers.yaml names each lever as overrides over params.yaml. `declare` writes every lever's
profile (results/precision/profiles/LEVER.yaml: params.yaml, the file's `base`, the lever's overrides, the
three tasks at their ten-task budgets) and campaigns/precision.yaml, the campaign of their cells, which
scripts/campaign.py runs (on this machine or on Ray), keeping each cell's record under
results/precision/LEVER/<method>/<task>.json; a lever that overrides only `eval` keys evaluates the default
lever's trained policies instead of retraining.
`summary` reads every finished cell and writes levers.{json,md,png} (success and demo replays with 95 %
intervals, each lever against the default, and how far failing episodes got), pooled.json (the file's
`replications`: a design's levers on different seeds, pooled) and summary.json, the default design's cells
in the issue's shape, pooled over its replications (levers.md opens with them set against the issue's targets).

    .venv/bin/python scripts/precision.py declare
    .venv/bin/python scripts/campaign.py run campaigns/precision.yaml --cells paper:vggt_dp:reach-v3 --commit
    .venv/bin/python scripts/precision.py summary
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import TASKS_WITHOUT_PHASE_FLAGS  # noqa: E402
from vggtdp.evaluation.protocol import intervals_overlap, wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402

FOLDER = Path("results/precision")
BUDGETS = Path("results/ten-task/budget/budget.json")


def levers(folder: Path = FOLDER) -> dict:
    return yaml.safe_load((ROOT / folder / "levers.yaml").read_text())


def _merge(into: dict, over: dict) -> None:
    """A plain deep merge: vggtdp.config's merge would make a lever's `methods` the profile's only methods."""
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = copy.deepcopy(value)


def eval_only(spec: dict, lever: str) -> bool:
    """Whether `lever` changes evaluation alone (the default's trained policies serve it)."""
    return set(spec["levers"][lever]) <= {"eval"}


def affected(spec: dict, lever: str, methods: list[str]) -> list[str]:
    """The methods `lever` can change (the others' cells would repeat the default's): `methods.<m>` keys
    change m, `encoder`, `augment` and `goal_frames` keys the methods that read VGGT tokens, any other key every
    method."""
    from vggtdp import methods as registry

    over = spec["levers"][lever]
    token_keys = {"encoder", "augment", "goal_frames"}
    if not over or not set(over) <= {"methods", *token_keys}:  # the default, or a lever of shared keys
        return list(methods)
    return [m for m in methods if m in over.get("methods", {}) or (token_keys & set(over) and registry.get(m).reads_tokens)]


def write_profile(spec: dict, lever: str, budgets: dict, path: Path) -> list[str]:
    """params.yaml + base + the lever's overrides, the tasks at their budgets; validated before it is written.
    Returns the tasks it holds."""
    from vggtdp.config import PROJECT_PARAMS, parse_params

    tasks = [t for t in spec["tasks"] if t in budgets]
    if len(tasks) < len(spec["tasks"]):  # its cells wait; a later run, once the curve is in, adds them
        print(f"precision: no ten-task budget yet for {sorted(set(spec['tasks']) - set(tasks))} in {BUDGETS}; "
              "left out of this run", file=sys.stderr)
    if not tasks:
        sys.exit(f"precision: none of {spec['tasks']} has a budget in {BUDGETS}; run the budget curves first")
    params = yaml.safe_load(PROJECT_PARAMS.read_text())
    _merge(params, spec["base"])
    _merge(params, spec["levers"][lever])
    params["tasks"] = {t: {"train_steps": budgets[t]["steps"]} for t in tasks}
    params["viewpoint"]["task"] = tasks[0]  # the viewpoint stage is not part of a lever
    parse_params(copy.deepcopy(params))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# Lever {lever!r} of {FOLDER.as_posix()}/levers.yaml, written by scripts/precision.py: params.yaml, "
                    f"the file's base and {spec['levers'][lever]}; budgets from {BUDGETS.as_posix()}.\n"
                    + yaml.safe_dump(params, sort_keys=False))
    return tasks


CAMPAIGN = Path("campaigns/precision.yaml")
DEFAULT_METHODS = ["vggt_dp", "state"]  # what a lever is read against; the default design runs every method


def declare(spec: dict, campaign: Path = CAMPAIGN) -> dict:
    """Every lever's profile (profiles/LEVER.yaml) and the campaign of their cells (campaigns/precision.yaml):
    each lever on the three tasks for the methods it can change; a lever of `eval` keys evaluates the default's
    trained policies (`models_from`) instead of training its own. A lever's profile already written is kept:
    it is what its cells ran with (delete it to write it again from today's params.yaml)."""
    budgets = json.loads((ROOT / BUDGETS).read_text())
    profiles, cells = {}, []
    for lever in spec["levers"]:
        profile = FOLDER / "profiles" / f"{lever}.yaml"
        if (ROOT / profile).exists():
            tasks = list(yaml.safe_load((ROOT / profile).read_text())["tasks"])
        else:
            tasks = write_profile(spec, lever, budgets, ROOT / profile)
        run = ["vggt_dp", "dp", "dp3", "state"] if lever == spec["default"] else DEFAULT_METHODS
        methods = affected(spec, lever, run)
        profiles[lever] = profile.as_posix()
        if methods:
            cells.append({"profile": lever, "tasks": tasks, "methods": methods,
                          **({"models_from": spec["default"]} if eval_only(spec, lever) else {})})
    outs = [(FOLDER / name).as_posix() for name in ("levers.json", "pooled.json", "summary.json", "levers.md", "levers.png")]
    declared = {"profiles": profiles, "cells": cells, "results": f"{FOLDER.as_posix()}/{{profile}}/{{method}}/{{task}}.json",
                "tables": [{"cmd": "python scripts/precision.py summary", "outs": outs,
                            "deps": ["scripts/precision.py", (FOLDER / "levers.yaml").as_posix()]}]}
    header = ("# The precision levers (results/precision/README.md), written by `scripts/precision.py declare` from\n"
              "# results/precision/levers.yaml: edit that file and declare again.\n"
              "#   .venv/bin/python scripts/campaign.py run campaigns/precision.yaml --cells paper:vggt_dp:reach-v3 --commit\n")
    (ROOT / campaign).parent.mkdir(parents=True, exist_ok=True)
    (ROOT / campaign).write_text(header + yaml.safe_dump(declared, sort_keys=False))
    return declared


def cell_summary(cell: dict) -> dict:
    """One finished cell: final-snapshot successes and demo replays pooled over training seeds, and the
    failing episodes' phases (shares pooled over seeds; per-seed medians in cm listed)."""
    demo = cell.get("demo_seeds", {"successes": 0, "episodes": 0})
    failures = [s["phases"]["best"]["failures"] for s in cell["per_seed"].values()]
    n = sum(f["episodes"] for f in failures)
    phases = {"episodes": n}
    for key in ("near_object", "grasp_success"):
        if n and all(key in f for f in failures if f["episodes"]):
            phases[key] = sum(f[key] * f["episodes"] for f in failures if f["episodes"]) / n
    for key in ("object_moved_cm", "final_to_goal_cm"):
        phases[key] = [f.get(key) for f in failures if f["episodes"]]
    steps = {seed["steps"] for seed in cell["train"]["seeds"].values()}
    if len(steps) != 1:
        raise ValueError(f"training seeds of one cell trained for different steps {sorted(steps)}")
    return {"steps": steps.pop(), "successes": cell["successes"], "episodes": cell["episodes"],
            "ci95": wilson_interval(cell["successes"], cell["episodes"]),
            "demo_successes": demo["successes"], "demo_episodes": demo["episodes"],
            "actions_per_call": cell.get("actions_per_call"), "training_seeds": cell["n_seeds"],
            "seeds": _seeds(cell), "failures": phases, "commit": cell["commit"]}


def _seeds(cell: dict) -> str:
    """The cell's training seeds and the first of its new evaluation seeds, e.g. "0, 1; 500000..": a
    replication lever trains and scores on seeds of its own."""
    return f"{', '.join(sorted(cell['train']['seeds'], key=int))}; {cell['seed_ranges']['protocol'][0]}.."


def table(folder: Path = FOLDER) -> dict:
    """{lever: {task: {method: cell_summary}}} from the finished cells, each against the default lever's."""
    spec = levers(folder)
    result = {}
    for lever in spec["levers"]:
        for path in sorted((ROOT / folder / lever).glob("*/*.json")):
            cell = cell_summary(json.loads(path.read_text()))
            result.setdefault(lever, {}).setdefault(path.stem, {})[path.parent.name] = cell
    for cell, base in _against_default(spec, result):
        cell["against_default"] = _against(cell, base)
    return result


def _against_default(spec: dict, result: dict):
    """(cell, the default's cell of its task and method) for every other lever's (or design's) cell."""
    default = result.get(spec["default"], {})
    for lever, tasks in result.items():
        for task, methods in tasks.items():
            for method, cell in methods.items():
                base = default.get(task, {}).get(method)
                if base and lever != spec["default"]:
                    yield cell, base


def _against(cell: dict, base: dict, ci: str = "ci95", n: str = "successes", d: str = "episodes") -> str:
    if intervals_overlap(cell[ci], base[ci]):
        return "inside the intervals"
    return "above" if cell[n] / cell[d] > base[n] / base[d] else "below"


# The targets set VGGT-DP against the state policy (a ratio) and the other visual methods (intervals).
SUBJECT, REFERENCE = "vggt_dp", "state"
COUNTS = ("successes", "episodes", "demo_successes", "demo_episodes")


def default_cells(spec: dict, result: dict) -> dict:
    """{task: {method: cell}}: the default design's cells, each pooled over the default's replications
    (levers.yaml `replications`) where every one of them has it, else the default lever's own cell.
    `levers` names the commit of each cell pooled."""
    pools = pooled(spec, result).get(spec["default"], {})
    cells = {}
    for task, methods in result.get(spec["default"], {}).items():
        for method, cell in methods.items():
            names = pools.get(task, {}).get(method, {}).get("levers", [spec["default"]])
            group = {name: result[name][task][method] for name in names}
            steps = {c["steps"] for c in group.values()}
            if len(steps) != 1:
                raise ValueError(f"{task} {method}: replications {names} trained for different steps {sorted(steps)}")
            cells.setdefault(task, {})[method] = {
                "steps": steps.pop(), **{k: sum(c[k] for c in group.values()) for k in COUNTS},
                "commit": cell["commit"], "levers": {name: c["commit"] for name, c in group.items()}}
    return cells


def summary_of(spec: dict, result: dict) -> dict:
    """The default design's cells in the issue's shape: tasks.<task>.<method>, pooled over its replications."""
    return {"lever": spec["default"], "tasks": default_cells(spec, result)}


def default_table(spec: dict, result: dict) -> str:
    """The default design against the issue's targets, one row a task: each method's success and demo replays
    (95 % Wilson), VGGT-DP's ratio to the state policy, and VGGT-DP against each other visual method."""
    cells = default_cells(spec, result)
    methods = sorted({m for ms in cells.values() for m in ms}, key=lambda m: (m != SUBJECT, m != REFERENCE, m))
    others = [m for m in methods if m not in (SUBJECT, REFERENCE)]
    lines = [f"| task (steps) | {' | '.join(methods)} | {SUBJECT} / {REFERENCE} | {SUBJECT} against "
             f"{', '.join(others)} |", "|---" * (len(methods) + 3) + "|"]
    for task in spec["tasks"]:
        ms = {m: {**c, "ci95": wilson_interval(c["successes"], c["episodes"]),
                  "demo_ci95": wilson_interval(c["demo_successes"], c["demo_episodes"])}
              for m, c in cells.get(task, {}).items()}
        if not ms:
            continue
        steps = sorted({c["steps"] for c in ms.values()})
        text = [f"{ms[m]['successes']}/{ms[m]['episodes']}, {_share(ms[m])}; demos {ms[m]['demo_successes']}/"
                f"{ms[m]['demo_episodes']}" if m in ms else "-" for m in methods]
        subject, reference = ms.get(SUBJECT), ms.get(REFERENCE)
        ratio = (f"{(subject['successes'] / subject['episodes']) / (reference['successes'] / reference['episodes']):.2f}x"
                 if subject and reference and reference["successes"] else "-")
        against = "; ".join(f"{m}: {_against(subject, ms[m])}" for m in others if subject and m in ms) or "-"
        lines.append(f"| {task} ({', '.join(f'{s:,}' for s in steps)}) | {' | '.join(text)} | {ratio} | {against} |")
    return "\n".join(lines) + "\n"


def pooled(spec: dict, result: dict) -> dict:
    """levers.yaml's `replications` (a design: the levers that run it on different seeds) pooled:
    {design: {task: {method: successes, episodes, ci95, demos, levers}}} wherever every lever of a design has the
    cell, each design against the default's pool (the intervals of 80 episodes where two replications hold 40)."""
    pools = {}
    for design, names in spec.get("replications", {}).items():
        for task in spec["tasks"]:
            for method in sorted({m for name in names for m in result.get(name, {}).get(task, {})}):
                cells = [result.get(name, {}).get(task, {}).get(method) for name in names]
                if not all(cells):
                    continue
                pool = {k: sum(c[k] for c in cells) for k in COUNTS}
                pool.update(ci95=wilson_interval(pool["successes"], pool["episodes"]),
                            demo_ci95=wilson_interval(pool["demo_successes"], pool["demo_episodes"]), levers=names)
                pools.setdefault(design, {}).setdefault(task, {})[method] = pool
    for pool, base in _against_default(spec, pools):
        pool["against_default"] = {"success": _against(pool, base),
                                   "demos": _against(pool, base, "demo_ci95", "demo_successes", "demo_episodes")}
    return pools


def _share(c: dict) -> str:
    lo, hi = c["ci95"]
    return f"{100 * c['successes'] / c['episodes']:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]"


def _rate(c: dict) -> str:
    return f"{c['successes']}/{c['episodes']} ({_share(c)})"


def markdown(spec: dict, table: dict) -> str:
    lines = ["# Levers on the precision gap", "",
             "## The default against the targets", "",
             f"The default design (`{spec['default']}`) pooled over its replications (summary.json): success on new "
             "seeds and demo replays, 95 % Wilson intervals.", "",
             default_table(spec, table).rstrip("\n"), "",
             "## Every cell", "",
             "Written by `scripts/precision.py summary` from the committed cells; each cell: the final EMA snapshot "
             "of each training seed on 20 new seeds and on 10 demo seeds, pooled over seeds, 95 % Wilson "
             "intervals. `vs default`: outside or inside the default lever's interval. `seeds`: the training seeds; the "
             "first new evaluation seed.", "",
             "| lever | task | method | steps | seeds | replan every | success | demos | vs default | failures: near "
             "object / grasped | object moved, cm (per seed) | final distance to goal, cm (per seed) | commit |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lever, tasks in table.items():
        for task in spec["tasks"]:
            for method, c in sorted(tasks.get(task, {}).items()):
                f = c["failures"]
                grasp = " / ".join(f"{100 * f[k]:.0f} %" if k in f and task not in TASKS_WITHOUT_PHASE_FLAGS else "-"
                                   for k in ("near_object", "grasp_success"))
                moved, final = (", ".join("-" if v is None else f"{v}" for v in f[k])
                                for k in ("object_moved_cm", "final_to_goal_cm"))
                lines.append(f"| {lever} | {task} | {method} | {c['steps']} | {c['seeds']} | {c['actions_per_call']} | "
                             f"{_rate(c)} | "
                             f"{c['demo_successes']}/{c['demo_episodes']} | {c.get('against_default', '-')} | "
                             f"{f['episodes']} failed: {grasp} | {moved} | {final} | {c['commit'][:10]} |")
    pools = pooled(spec, table)
    if pools:
        lines += ["", "## Replications pooled", "",
                  "Each design (levers.yaml `replications`) pooled over the levers that run it on different training and "
                  "evaluation seeds; `vs default`: success and demos against the default design's pool.", "",
                  "| design | levers | task | method | success | demos | vs default (success; demos) |",
                  "|---|---|---|---|---|---|---|"]
        for design, tasks in pools.items():
            for task, methods in tasks.items():
                for method, p in methods.items():
                    demos = _rate({"successes": p["demo_successes"], "episodes": p["demo_episodes"], "ci95": p["demo_ci95"]})
                    against = "; ".join(p["against_default"].values()) if "against_default" in p else "-"
                    lines.append(f"| {design} | {', '.join(p['levers'])} | {task} | {method} | {_rate(p)} | {demos} | "
                                 f"{against} |")
    return "\n".join(lines) + "\n"


def figure_rows(spec: dict, table: dict, pools: dict, task: str) -> list[tuple[str, str, dict]]:
    """(label, method, cell) for one task's panel, top to bottom: the default's cells, then every other lever's
    cells in levers.yaml order, then the pooled replications (`pooled`; labelled with their episode count)."""
    rows = [(lever, method, cell) for lever, tasks in table.items() for method, cell in sorted(tasks.get(task, {}).items())]
    rows.sort(key=lambda row: row[0] != spec["default"])  # stable: the default first, the rest as committed
    for design, tasks in pools.items():
        rows += [(f"{design}, pooled ({p['episodes']} ep.)", method, p) for method, p in tasks.get(task, {}).items()]
    return rows


def write_figure(spec: dict, table: dict, path: Path) -> None:
    """A forest plot per task: each cell's success with its 95 % interval, one row a cell, one colour a method, the
    default VGGT-DP's interval shaded so a lever outside it shows at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pools = pooled(spec, table)
    panels = {task: figure_rows(spec, table, pools, task) for task in spec["tasks"]}
    methods = sorted({m for rows in panels.values() for _, m, _ in rows})
    colour = {m: f"C{i}" for i, m in enumerate(methods)}
    longest = max(len(rows) for rows in panels.values())
    height = 0.22 * longest + 1.3
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), height), squeeze=False)
    for ax, (task, rows) in zip(axes[0], panels.items()):
        base = table.get(spec["default"], {}).get(task, {}).get("vggt_dp")
        if base:
            ax.axvspan(100 * base["ci95"][0], 100 * base["ci95"][1], color=colour.get("vggt_dp", "grey"), alpha=0.12)
        for y, (label, method, c) in enumerate(rows):
            rate = c["successes"] / c["episodes"]
            ax.errorbar(100 * rate, y, xerr=[[100 * (rate - c["ci95"][0])], [100 * (c["ci95"][1] - rate)]],
                        fmt="s" if "levers" in c else "o", ms=4, capsize=2, color=colour[method])
        ax.set_yticks(range(len(rows)), [f"{label} · {method}" for label, method, _ in rows], fontsize=7)
        ax.set_ylim(longest - 0.5, -0.5)  # the same row spacing in every panel, top to bottom
        ax.set_xlim(0, 100)
        ax.grid(axis="x", alpha=0.3)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("success % on new seeds (final EMA snapshot, 95 % Wilson)", fontsize=7)
    handles = [plt.Line2D([], [], marker="o", ls="", color=colour[m], label=m) for m in methods]
    handles.append(matplotlib.patches.Patch(color=colour.get("vggt_dp", "grey"), alpha=0.12,
                                            label=f"{spec['default']} vggt_dp's interval"))
    lengths = [len(rows) for rows in panels.values()]  # the legend goes where the rows leave room
    axes[0][lengths.index(min(lengths))].legend(handles=handles, loc="lower right", fontsize=7)
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("declare", help="every lever's profile and campaigns/precision.yaml, the campaign of their cells")
    sub.add_parser("summary", help="levers.{json,md,png} and summary.json from the finished cells")
    args = parser.parse_args()
    if args.command == "declare":
        declared = declare(levers())
        print(f"{CAMPAIGN}: {len(declared['profiles'])} levers; run it with scripts/campaign.py run {CAMPAIGN}")
        return 0
    spec, result, out = levers(), table(), ROOT / FOLDER
    (out / "levers.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "pooled.json").write_text(json.dumps(pooled(spec, result), indent=2) + "\n")
    (out / "summary.json").write_text(json.dumps(summary_of(spec, result), indent=2) + "\n")
    (out / "levers.md").write_text(markdown(spec, result))
    write_figure(spec, result, out / "levers.png")
    print(f"{sum(len(ms) for ts in result.values() for ms in ts.values())} cells -> {FOLDER / 'levers.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
