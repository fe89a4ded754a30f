"""Per-task training budgets from the state policy's curves (the ten-task campaign, issue 27 item 1).

Reads the finished cells of a curve profile (scripts/campaign.py's --out, e.g. results/ten-task/budget),
each an eval JSON with success per EMA snapshot, and writes beside them budget.json, budget.md and
budget.png. The rule, fixed before looking at the curves: smooth each curve with a running mean over
three snapshots (the snapshot and its two neighbours); a task's budget is the first snapshot whose
smoothed success reaches 90 % of the curve's smoothed maximum, rounded up to 250 steps, at least 1,000
(the visual methods were still climbing at 1,000 steps on reach where the state policy had stopped:
results/2026-12-15-learning-curves), capped at the curve's last step. Every point carries its episodes
and a 95 % Wilson interval.

    .venv/bin/python scripts/budget_curves.py results/ten-task/budget --profile results/ten-task/params.yaml

`--profile` also writes the campaign's profile: params.yaml with every budgeted task and its
`train_steps`, and the campaign's protocol (PROFILE below); rerun it as more curves land.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.evaluation.protocol import wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402

REACH = 0.9  # of the smoothed maximum
ROUND = 250  # steps
FLOOR = 1000  # steps: no method is judged before the visual ones can learn
# The ten-task campaign's settings over params.yaml: five evenly spaced snapshots scored on the 20 protocol
# seeds (the paper's top-5), the shipped (best) snapshot on 50 check seeds nothing was chosen on, no demo
# replays, diagnostics or videos (the table reads none of them); one training thread, so two cells can share
# the two cores; all four methods (the CPU default leaves DP3 out).
PROFILE = {"eval": {"snapshots": 5, "top_k": 5, "demo_episodes": 0, "check_episodes": 50, "diagnostics": False,
                    "video_episodes": 0},
           "train": {"threads": 1},
           "pipeline": {"demo_methods": ["dp", "dp3", "state"]}}


def curve(cell: dict) -> list[dict]:
    """[{step, epoch, successes, episodes, rate, ci95}] of one training seed's snapshots."""
    run = next(iter(cell["train"]["seeds"].values()))
    n = cell["episodes_per_evaluation"]
    points = []
    for epoch, rate in sorted(((int(e), r) for e, r in cell["per_seed"]["0"]["by_epoch"].items())):
        successes = round(rate * n)
        points.append({"step": round(epoch * run["steps"] / run["epochs"]), "epoch": epoch, "successes": successes,
                       "episodes": n, "rate": successes / n, "ci95": wilson_interval(successes, n)})
    return points


def budget(points: list[dict]) -> dict:
    rates = [p["rate"] for p in points]
    smooth = [sum(rates[max(0, i - 1):i + 2]) / len(rates[max(0, i - 1):i + 2]) for i in range(len(rates))]
    best = max(smooth)
    first = next(i for i, s in enumerate(smooth) if s >= REACH * best)
    steps = min(points[-1]["step"], max(FLOOR, ROUND * math.ceil(points[first]["step"] / ROUND)))
    return {"steps": steps, "chosen_at_step": points[first]["step"], "smoothed": smooth, "smoothed_max": best,
            "why": f"smoothed success {smooth[first]:.2f} at step {points[first]['step']} >= {REACH:.0%} of the "
                   f"curve's smoothed maximum {best:.2f}" + (f"; the {FLOOR}-step floor" if steps == FLOOR else "")}


def write_profile(path: Path, budgets: dict[str, int]) -> None:
    """params.yaml with the budgeted tasks (in the paper's order) and the campaign's protocol, validated."""
    import yaml

    from vggtdp.config import PAPER_TASKS, PROJECT_PARAMS, parse_params

    params = yaml.safe_load(PROJECT_PARAMS.read_text())
    params["tasks"] = {task: {"train_steps": budgets[task]} for task in PAPER_TASKS if task in budgets}
    params["viewpoint"]["task"] = next(iter(params["tasks"]))  # the viewpoint stage is not part of the campaign
    for section, values in PROFILE.items():
        params[section].update(values)
    parse_params(params)  # a profile that does not load is an error here, not in the campaign
    header = (f"# The ten-task campaign's profile, written by scripts/budget_curves.py from {path.parent}/budget.json:\n"
              f"# params.yaml with each task's train_steps (from the state policy's curve) and {PROFILE}.\n"
              f"# Run: .venv/bin/python scripts/campaign.py run campaigns/ten-task.yaml --commit (campaigns/ten-task.yaml "
              f"declares the campaign)\n")
    path.write_text(header + yaml.safe_dump(params, sort_keys=False))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="the curve profile's finished cells (<folder>/state/<task>.json)")
    parser.add_argument("--method", default="state")
    parser.add_argument("--profile", type=Path, help="write the campaign profile (a params file) here")
    args = parser.parse_args()
    cells = {p.stem: json.loads(p.read_text()) for p in sorted((args.folder / args.method).glob("*.json"))}
    if not cells:
        sys.exit(f"no finished cells under {args.folder / args.method}")
    result = {}
    for task, cell in cells.items():
        points = curve(cell)
        result[task] = {**budget(points), "points": points, "commit": cell["commit"],
                        "profile": cell.get("profile"), "cell_wall_s": cell.get("cell_wall_s")}
    (args.folder / "budget.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.profile:
        write_profile(args.profile, {task: r["steps"] for task, r in result.items()})

    lines = [f"# Training budgets from the {args.method} policy's curves", "",
             f"Rule: {__doc__.split('The rule, fixed before looking at the curves: ')[1].split('Every point')[0].strip()}",
             "", "| task | budget (steps) | why | success per snapshot, successes/episodes at step | commit |",
             "|---|---|---|---|---|"]
    for task, r in result.items():
        points = ", ".join(f"{p['successes']}/{p['episodes']}@{p['step']}" for p in r["points"])
        lines.append(f"| {task} | {r['steps']} | {r['why']} | {points} | {r['commit'][:12]} |")
    lines += ["", f"{len(result)} of 10 tasks; each point: 20 curve seeds (400000..), 95 % Wilson intervals in "
                  "budget.json and the figure."]
    (args.folder / "budget.md").write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 5
    rows = math.ceil(len(result) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False, sharey=True)
    for ax, (task, r) in zip(axes.flat, result.items()):
        steps = [p["step"] for p in r["points"]]
        ax.fill_between(steps, [100 * p["ci95"][0] for p in r["points"]], [100 * p["ci95"][1] for p in r["points"]],
                        alpha=0.2)
        ax.plot(steps, [100 * p["rate"] for p in r["points"]], "o-", ms=3, label="success")
        ax.plot(steps, [100 * s for s in r["smoothed"]], "--", lw=1, label="running mean of 3")
        ax.axvline(r["steps"], color="k", lw=0.8, ls=":", label="budget")
        ax.set_title(f"{task}: {r['steps']} steps", fontsize=9)
        ax.set_xlabel("training step", fontsize=8)
        ax.set_ylim(0, 100)
    for ax in axes.flat[len(result):]:
        ax.axis("off")
    axes[0][0].set_ylabel("success % (20 episodes)")
    axes[0][0].legend(fontsize=7)
    save_figure(fig, args.folder / "budget.png")
    print(f"{len(result)} tasks -> {args.folder / 'budget.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
