"""How much the paper's protocol adds: its figure beside the unbiased one, from the protocol campaign's cells
(results/protocol/cells/<method>/<task>.json, written by scripts/campaign.py from campaigns/protocol.yaml).

    .venv/bin/python scripts/protocol_table.py results/protocol

Each cell trained once and rolled out K evenly spaced EMA snapshots, each on its own fresh episodes
(eval.fresh_seeds, as the paper's unseeded environment draws new goals at every evaluation). The paper's figure
is the mean (and std) of the top 5 of those K evaluations; the unbiased one is the snapshot that protocol ships
(its best) on held-out check seeds nothing was chosen on. Per cell and pooled:

- `inflation`: the paper-protocol mean minus the held-out rate, in points, with a 95 % parametric-bootstrap
  interval (every snapshot's and the held-out successes redrawn from binomials at their measured rates; the draws'
  spread, centred on the measured figure: see `centred_interval`);
- the paper-protocol figure simulated from the cell's own per-snapshot binomials (`simulated_from_snapshots`),
  and from a policy whose every snapshot had the held-out rate (`simulated_noise_only`: selection on noise);
- the methods ranked per task under each protocol.

Writes summary.json, protocol.md and inflation.png beside cells/. Reads nothing but the cells.
"""

from __future__ import annotations

import json
import zlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.evaluation.protocol import wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402
from vggtdp.report.results import method_label, summary_cli  # noqa: E402

TOP_K = 5
DRAWS = 4000  # bootstrap and simulation draws
METHOD_ORDER = ("vggt_dp", "dp", "dp3", "state", "vinn", "vinn_state")


def top_k_mean(successes: np.ndarray, episodes: int, k: int = TOP_K) -> np.ndarray:
    """successes [..., K] of K evaluations of `episodes` each -> the mean rate of the k best, [...]."""
    return np.sort(successes, axis=-1)[..., -k:].mean(axis=-1) / episodes


def centred_interval(estimate: float, draws: np.ndarray) -> list[float]:
    """A 95 % interval for `estimate` with the bootstrap draws' spread, centred on it. Redrawing every snapshot at
    its measured rate selects on noise a second time (measured rates spread wider than true ones), so the draws'
    top 5 sit above the figure they were drawn from (simulated_from_snapshots against paper_protocol_mean) and
    their raw percentiles would put the estimate near the interval's lower end."""
    low, high = np.percentile(draws - draws.mean(), [2.5, 97.5])
    return [round(float(estimate + low), 1), round(float(estimate + high), 1)]


def cell_summary(record: dict, rng: np.random.Generator) -> dict:
    if not record.get("fresh_seeds"):
        raise ValueError(f"cell at {record['commit']} was not evaluated with eval.fresh_seeds: not the paper's protocol")
    per_seed = list(record["per_seed"].values())
    scores = [s["top_k_mean"] for s in per_seed]
    held = record["check_seeds"]
    n = record["episodes_per_evaluation"]
    counts = np.array([[round(r * n) for r in s["by_epoch"].values()] for s in per_seed])  # [seeds, K]
    rate = held["successes"] / held["episodes"]
    # parametric bootstrap: every evaluation redrawn at its measured rate
    boot_paper = top_k_mean(rng.binomial(n, counts / n, size=(DRAWS, *counts.shape)), n).mean(-1)
    boot_held = rng.binomial(held["episodes"], rate, size=DRAWS) / held["episodes"]
    noise_only = top_k_mean(rng.binomial(n, rate, size=(DRAWS, *counts.shape)), n).mean(-1)
    inflation = 100 * (float(np.mean(scores)) - rate)
    # the std over training seeds, as the paper's ±; one seed has none (null, not a 0 that reads as no spread)
    spread = round(float(np.std(scores)), 4) if len(scores) > 1 else None
    return {"paper_protocol_mean": round(float(np.mean(scores)), 4), "paper_protocol_std": spread,
            "snapshots": int(counts.shape[1]), "episodes_per_snapshot": n, "training_seeds": len(per_seed),
            "heldout_successes": held["successes"], "heldout_episodes": held["episodes"],
            "heldout_ci95": [round(v, 4) for v in wilson_interval(held["successes"], held["episodes"])],
            "inflation": round(inflation, 1),
            "inflation_ci95": centred_interval(inflation, 100 * (boot_paper - boot_held)),
            "simulated_from_snapshots": round(float(boot_paper.mean()), 4),
            "simulated_noise_only": round(float(noise_only.mean()), 4),
            "commit": record["commit"], "machine": record.get("machine"), "_boot": 100 * (boot_paper - boot_held)}


def ranking(cells: dict, key) -> list[str]:
    return sorted(cells, key=lambda m: (-key(cells[m]), m))


def summarise(folder: Path, seed: int = 0) -> dict:
    tasks: dict[str, dict] = {}
    for path in sorted((folder / "cells").glob("*/*.json")):
        method, task = path.parent.name, path.stem
        # each cell's own stream: its intervals stay put as other cells land
        rng = np.random.default_rng([seed, zlib.crc32(f"{method}/{task}".encode())])
        tasks.setdefault(task, {})[method] = cell_summary(json.loads(path.read_text()), rng)
    boots = [c.pop("_boot") for cells in tasks.values() for c in cells.values()]
    flat = [c for cells in tasks.values() for c in cells.values()]
    pooled = {}
    if flat:
        inflation = float(np.mean([c["inflation"] for c in flat]))
        pooled = {"cells": len(flat), "inflation": round(inflation, 1),
                  "inflation_ci95": centred_interval(inflation, np.mean(boots, axis=0)),
                  "by_method": {m: round(float(np.mean([cells[m]["inflation"] for cells in tasks.values() if m in cells])), 1)
                                for m in METHOD_ORDER if any(m in cells for cells in tasks.values())}}
    rankings = {task: {"paper_protocol": ranking(cells, lambda c: c["paper_protocol_mean"]),
                       "heldout": ranking(cells, lambda c: c["heldout_successes"] / c["heldout_episodes"])}
                for task, cells in tasks.items()}
    return {"tasks": tasks, "pooled": pooled, "rankings": rankings, "top_k": TOP_K, "draws": DRAWS}


def _labels(methods: list[str]) -> str:
    return " > ".join(method_label(m) for m in methods)


def markdown(summary: dict) -> str:
    lines = ["# The paper's protocol against the held-out score", "",
             "Per cell: the paper's figure (the mean ± std over training seeds of the top 5 of K EMA snapshots, each "
             "rolled out on its own fresh episodes), the snapshot it ships on held-out check seeds (successes/episodes, "
             "95 % Wilson interval), the inflation (points, with a 95 % parametric-bootstrap interval), and the paper's "
             "figure simulated from the cell's own snapshot binomials and from noise alone (every snapshot at the "
             "held-out rate). Written by scripts/protocol_table.py from cells/.", "",
             "| task | method | paper protocol (%) | held-out | inflation (points) | simulated: snapshots / noise only (%) "
             "| commit |", "|---|---|---|---|---|---|---|"]
    for task, cells in summary["tasks"].items():
        for m in sorted(cells, key=lambda m: METHOD_ORDER.index(m) if m in METHOD_ORDER else 99):
            c = cells[m]
            lines.append(
                f"| {task} | {method_label(m)} | {100 * c['paper_protocol_mean']:.1f} "
                + (f"± {100 * c['paper_protocol_std']:.1f} " if c["paper_protocol_std"] is not None else "")
                + f"(top {summary['top_k']} of {c['snapshots']} x {c['episodes_per_snapshot']}) | "
                f"{c['heldout_successes']}/{c['heldout_episodes']} [{100 * c['heldout_ci95'][0]:.0f}-"
                f"{100 * c['heldout_ci95'][1]:.0f}] | {c['inflation']:+.1f} [{c['inflation_ci95'][0]:+.1f}, "
                f"{c['inflation_ci95'][1]:+.1f}] | {100 * c['simulated_from_snapshots']:.1f} / "
                f"{100 * c['simulated_noise_only']:.1f} | {c['commit'][:7]} |")
    if summary["pooled"]:
        p = summary["pooled"]
        lines += ["", f"Pooled over {p['cells']} cells: the paper's protocol reads {p['inflation']:+.1f} points above the "
                      f"held-out rate (95 % bootstrap interval {p['inflation_ci95'][0]:+.1f} to {p['inflation_ci95'][1]:+.1f}); "
                      "by method: " + ", ".join(f"{method_label(m)} {v:+.1f}" for m, v in p["by_method"].items()) + ".",
                  "", "Ranked per task:", ""]
        for task, r in summary["rankings"].items():
            same = "the same" if r["paper_protocol"] == r["heldout"] else "different"
            lines.append(f"- {task}: paper protocol {_labels(r['paper_protocol'])}; held-out {_labels(r['heldout'])} ({same}).")
    lines += ["", "![inflation](inflation.png)", ""]
    return "\n".join(lines)


def figure(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(task, m, c) for task, cells in summary["tasks"].items() for m, c in cells.items()]
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(rows) + 2), 3.6))
    for i, (task, m, c) in enumerate(rows):
        held = c["heldout_successes"] / c["heldout_episodes"]
        ax.bar(i - 0.2, 100 * held, 0.4, color="tab:blue", label="held-out (shipped snapshot)" if i == 0 else None,
               yerr=[[100 * (held - c["heldout_ci95"][0])], [100 * (c["heldout_ci95"][1] - held)]], capsize=2)
        ax.bar(i + 0.2, 100 * c["paper_protocol_mean"], 0.4, color="tab:orange",
               label=f"paper protocol (top {summary['top_k']})" if i == 0 else None)
        ax.plot([i + 0.05, i + 0.35], [100 * c["simulated_noise_only"]] * 2, color="k", lw=1,
                label="simulated, noise only" if i == 0 else None)
    ax.set_xticks(range(len(rows)), [f"{t.removesuffix('-v3')}\n{method_label(m)}" for t, m, _ in rows], fontsize=7)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    pooled = summary["pooled"]
    ax.set_title("The paper's protocol against the held-out score" + (
        f" (pooled inflation {pooled['inflation']:+.1f} points)" if pooled else " (no cell yet)"), fontsize=9)
    if rows:
        ax.legend(fontsize=7)
    save_figure(fig, path)


def main() -> int:
    return summary_cli(__doc__, summarise, markdown, figure, ("protocol.md", "inflation.png"))


if __name__ == "__main__":
    sys.exit(main())
