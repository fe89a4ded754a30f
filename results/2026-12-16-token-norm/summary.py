"""Centred against raw tokens for VGGT-DP, pooled over training seeds: the last snapshot of every curve run
(this folder's curves.jsonl and the seed-0 runs of ../2026-12-16-goal-drawn), on the 20 curve seeds
400000.. and the 10 demo seeds, with 95 % Wilson intervals, and whether the pooled intervals part.
Writes summary.md, summary.json and summary.png here.  Run:  python summary.py
"""
import json
import sys
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from vggtdp.evaluation.protocol import intervals_overlap, rate_summary  # noqa: E402

SOURCES = [HERE.parent / "2026-12-16-goal-drawn" / "curves.jsonl", HERE / "curves.jsonl"]


def last_snapshots():
    """The rows of VGGT-DP's (bf16) runs that carry the demo replay, i.e. each run's last snapshot."""
    rows = []
    for source in SOURCES:
        if source.exists():
            rows += [json.loads(line) for line in source.read_text().splitlines() if line.strip()]
    return [r for r in rows if r["method"] == "vggt_dp" and r.get("precision") == "bf16" and "demo_seeds" in r]


def figure(table, out):
    """Pooled success per task, raw against centred tokens, on the curve seeds and on the demo seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tasks = sorted({t["task"] for t in table})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, (key, title) in zip(axes, (("curve", "20 curve seeds 400000.. per run"), ("demo", "10 demo seeds per run"))):
        for k, norm in enumerate(("none", "center")):
            rows = {t["task"]: t[key] for t in table if t["token_norm"] == norm}
            xs = [i + (k - 0.5) * 0.38 for i, task in enumerate(tasks) if task in rows]
            stats = [rows[task] for task in tasks if task in rows]
            rate = [100 * s["rate"] for s in stats]
            err = [[r - 100 * s["ci95"][0] for r, s in zip(rate, stats)], [100 * s["ci95"][1] - r for r, s in zip(rate, stats)]]
            ax.bar(xs, rate, 0.36, yerr=err, capsize=3, label=f"token_norm {norm}")
            for x, s in zip(xs, stats):
                ax.text(x, 2, f"{s['successes']}/{s['episodes']}", ha="center", fontsize=7)
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_title(f"VGGT-DP, last snapshot, {title}", fontsize=9)
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success (%), 95 % interval")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main():
    runs = defaultdict(list)  # (task, token_norm) -> last-snapshot rows, one per training seed
    for r in last_snapshots():
        runs[r["task"], r.get("variant", {}).get("token_norm", "none")].append(r)
    table, lines = [], ["| task | token_norm | training seeds | curve seeds, per run | pooled [95 %] | demo seeds, per run "
                        "| pooled [95 %] | step |", "|---|---|---|---|---|---|---|---|"]
    for (task, norm), rs in sorted(runs.items()):
        rs.sort(key=lambda r: r.get("train_seed", 0))
        curve = rate_summary(sum(r["successes"] for r in rs), sum(r["episodes"] for r in rs))
        demo = rate_summary(sum(r["demo_seeds"]["successes"] for r in rs), sum(r["demo_seeds"]["episodes"] for r in rs))
        table.append({"task": task, "token_norm": norm, "train_seeds": [r.get("train_seed", 0) for r in rs],
                      "commits": sorted({r["commit"] for r in rs}), "step": rs[0]["step"], "curve": curve, "demo": demo,
                      "per_run": [{"curve": r["successes"], "demo": r["demo_seeds"]["successes"]} for r in rs]})
        cell = lambda s: f"{s['successes']}/{s['episodes']} [{100 * s['ci95'][0]:.0f}-{100 * s['ci95'][1]:.0f}]"
        lines.append(f"| {task} | {norm} | {', '.join(str(s) for s in table[-1]['train_seeds'])} | "
                     f"{', '.join(str(r['successes']) for r in rs)} of 20 | {cell(curve)} | "
                     f"{', '.join(str(r['demo_seeds']['successes']) for r in rs)} of 10 | {cell(demo)} | {rs[0]['step']} |")
    verdicts = []
    for task in sorted({t["task"] for t in table}):
        pair = {t["token_norm"]: t for t in table if t["task"] == task}
        if set(pair) != {"none", "center"}:
            continue
        for key, what in (("curve", "curve seeds"), ("demo", "demo seeds")):
            a, b = pair["center"][key], pair["none"][key]
            apart = not intervals_overlap(a["ci95"], b["ci95"])
            verdicts.append({"task": task, "on": key, "center": a["rate"], "none": b["rate"], "intervals_apart": apart})
            lines_word = "outside the intervals" if apart else "inside the intervals"
            verdicts[-1]["text"] = (f"{task}, {what}: centred {100 * a['rate']:.0f} % against {100 * b['rate']:.0f} %, "
                                    f"{lines_word}")
    (HERE / "summary.json").write_text(json.dumps({"runs": table, "verdicts": verdicts}, indent=1) + "\n")
    (HERE / "summary.md").write_text("VGGT-DP (bf16), last snapshot of each curve run, pooled over training seeds "
                                     "(summary.py; commits " + ", ".join(sorted({c for t in table for c in t["commits"]}))
                                     + ")\n\n" + "\n".join(lines) + "\n\n" + "\n".join(f"- {v['text']}" for v in verdicts) + "\n")
    figure(table, HERE / "summary.png")
    print((HERE / "summary.md").read_text())


if __name__ == "__main__":
    main()
