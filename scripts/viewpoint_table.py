"""Viewpoint robustness for every method, from the viewpoint campaign's cells
(results/viewpoint/cells/<profile>/<method>/<task>.json, written by scripts/campaign.py from campaigns/viewpoint.yaml).

    .venv/bin/python scripts/viewpoint_table.py results/viewpoint

A profile is named `no_augment` or `augment` (reported as augmentation off and on), with `-nominal` for the rig
out of calibration (the policy seeing the nominal camera poses, which matters to DP3's point cloud: its method is
reported as `<method>_nominal`), or `-frame` for training poses drawn per frame (`<method>_frame`). Writes summary.json (`tasks.<task>.<method>.<off|on>.<noise|offset>.<degrees>`: successes,
episodes, with 95 % Wilson intervals), viewpoint.md and viewpoint.png (the curves, the paper's 39/5/0/0 beside).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.evaluation.protocol import wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402
from vggtdp.report.results import PAPER, method_label, summary_cli  # noqa: E402


AUGMENTATION = {"no_augment": "off", "augment": "on"}  # a profile's name -> its augmentation


def summarise(folder: Path) -> dict:
    tasks: dict = {}
    for path in sorted((folder / "cells").glob("*/*/*.json")):
        profile, method, task = path.parent.parent.name, path.parent.name, path.stem
        base, _, variant = profile.partition("-")
        augmentation = AUGMENTATION[base]
        name = f"{method}_{variant}" if variant else method
        record = json.loads(path.read_text())
        curves = tasks.setdefault(task, {}).setdefault(name, {}).setdefault(augmentation, {})
        for point in record["viewpoint"]["curve"]:
            n, k = point["episodes"], point["successes"]
            curves.setdefault(point.get("mode", "noise"), {})[f"{point['degrees']:g}"] = {
                "successes": k, "episodes": n, "ci95": [round(v, 4) for v in wilson_interval(k, n)]}
        curves["commit"] = record["commit"]
    return {"tasks": tasks, "paper": {"task": PAPER["viewpoint"]["task"], "method": PAPER["viewpoint"]["method"],
                                      "noise": {str(d): s for d, s in PAPER["viewpoint"]["curve"]}}}


VARIANTS = {"nominal": "nominal poses", "frame": "a pose per frame"}  # a profile's suffix, as tables name it


def _label(name: str) -> str:
    for suffix, words in VARIANTS.items():
        if name.endswith(f"_{suffix}"):
            return f"{method_label(name[:-len(suffix) - 1])} ({words})"
    return method_label(name)


def markdown(summary: dict) -> str:
    lines = ["# Viewpoint robustness", "",
             "Success under per-step camera noise (± degrees, each render) and fixed offsets (each camera turned once by "
             "the angle, for the whole episode), successes/episodes [95 % Wilson interval]. Written by "
             "scripts/viewpoint_table.py from cells/.", ""]
    for task, methods in summary["tasks"].items():
        lines += [f"## {task}", "", "| method | augmentation | mode | " + " | ".join(["0", "5", "10", "15"]) + " | commit |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, by_aug in methods.items():
            for augmentation, curves in by_aug.items():
                for mode in ("noise", "offset"):
                    points = curves.get(mode, {})
                    if not points:
                        continue
                    cells = [(f"{p['successes']}/{p['episodes']} [{100 * p['ci95'][0]:.0f}-{100 * p['ci95'][1]:.0f}]"
                              if (p := points.get(d)) else "-") for d in ("0", "5", "10", "15")]
                    lines.append(f"| {_label(name)} | {augmentation} | {mode} | " + " | ".join(cells)
                                 + f" | {curves['commit'][:7]} |")
        lines.append("")
    paper = summary["paper"]
    lines += [f"The paper ({paper['task']}, VGGT-DP, per-step noise): "
              + ", ".join(f"{d} degrees {s} %" for d, s in paper["noise"].items()) + ".", "",
              "![viewpoint](viewpoint.png)", ""]
    return "\n".join(lines)


def figure(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(summary["tasks"]) or ["(no cell yet)"]
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        paper = summary["paper"]["noise"]
        ax.plot([float(d) for d in paper], list(paper.values()), "o--", color="gray", label="paper VGGT-DP (stick-pull)")
        for name, by_aug in summary["tasks"].get(task, {}).items():
            for augmentation, curves in by_aug.items():
                for mode, style in (("noise", "o-"), ("offset", "s:")):
                    points = curves.get(mode, {})
                    if points:
                        xs = sorted(points, key=float)
                        ax.plot([float(x) for x in xs], [100 * points[x]["successes"] / points[x]["episodes"] for x in xs],
                                style, label=f"{_label(name)}, {augmentation}, {mode}")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("degrees")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1))
    save_figure(fig, path, bbox_inches="tight")


def main() -> int:
    return summary_cli(__doc__, summarise, markdown, figure, ("viewpoint.md", "viewpoint.png"))


if __name__ == "__main__":
    sys.exit(main())
