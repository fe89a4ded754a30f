"""curves.jsonl -> curves.png (the report's learning-curve figure), curves.json and curves.md, in this folder
or the one given (python plot.py [FOLDER], e.g. results/2026-12-16-goal-drawn, whose curves.py ran with --log there)."""
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from vggtdp.report.results import learning_curve_figure, method_label  # noqa: E402


def series_label(row):
    """"VGGT-DP" for a default run, "VGGT-DP, 168 px, 50 demos (bf16)" for a variant."""
    variant = dict(row.get("variant", {}))
    parts = []
    if variant.get("env.image_size") is not None and variant.get("env.image_size") == variant.get("encoder.image_size"):
        parts.append(f"{variant.pop('env.image_size')} px")
        variant.pop("encoder.image_size")
    if "demos.n_episodes" in variant:
        parts.append(f"{variant.pop('demos.n_episodes')} demos")
        variant.pop("demos.max_attempts", None)
    parts += [f"{k} {v}" for k, v in variant.items()]
    if row.get("train_seed"):
        parts.append(f"seed {row['train_seed']}")
    precision = row.get("precision", "fp32")
    return ", ".join([method_label(row["method"])] + parts) + ("" if precision == "fp32" else f" ({precision})")


def main():
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    rows = [json.loads(line) for line in (folder / "curves.jsonl").read_text().splitlines() if line.strip()]
    for r in rows:  # the bf16 quality guard's runs and the variants are curves of their own
        r["series"] = series_label(r)
    diagnosed = [r for r in rows if "diagnostics" in r]
    rows = [r for r in rows if "rate" in r]  # the rest are diagnostics of a run evaluated before (--diagnose-existing)
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    series = list(dict.fromkeys(r["series"] for r in rows))
    defaults = [method_label(m) for m in ("vggt_dp", "dp", "dp3", "state")]
    methods = [m for m in defaults if m in series] + [s for s in series if s not in defaults]
    curve = sorted(({**r, "method": r["series"], "success": r["rate"]} for r in rows),
                   key=lambda r: (tasks.index(r["task"]), methods.index(r["method"]), r["step"]))
    learning_curve_figure(curve, tasks, methods, folder / "curves.png")
    (folder / "curves.json").write_text(json.dumps(curve, indent=1) + "\n")
    lines = ["| task | method | step | success on the 20 curve seeds [95 %] | demo seeds (final) | samples/s (1 thread) |",
             "|---|---|---|---|---|---|"]
    for r in curve:
        demo = r.get("demo_seeds")
        lines.append(f"| {r['task']} | {method_label(r['method'])} | {r['step']} | {r['successes']}/{r['episodes']} "
                     f"[{100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f}] | "
                     + (f"{demo['successes']}/{demo['episodes']}" if demo else "") + " | "
                     + (f"{r['samples_per_s']:.0f}" if "samples_per_s" in r else "") + " |")
    if diagnosed:
        lines += ["", "Diagnostics of the last snapshot (the eval stage's: condition probe on the first frames of the "
                  "probe episodes 300000.., ridge R^2 on held-out episodes; open loop on the demos)", "",
                  "| task | method | step | condition R^2 object / goal | open-loop chunk error | first-action spread (demos) |",
                  "|---|---|---|---|---|---|"]
        step = {(r["task"], r["series"], r["epoch"]): r["step"] for r in rows}
        for r in diagnosed:
            r.setdefault("step", step.get((r["task"], r["series"], r["epoch"]), ""))
            probe, loop = r["diagnostics"]["condition_probe"], r["diagnostics"]["open_loop"]
            r2 = " / ".join(f"{probe[k]:.2f}" if k in probe else "-" for k in ("object", "goal"))
            lines.append(f"| {r['task']} | {method_label(r['series'])} | {r['step']} | {r2} | {loop['chunk_mae']:.3f} | "
                         f"{loop['first_action_spread']:.3f} ({loop['demo_first_action_spread']:.3f}) |")
    commits = sorted({r["commit"] for r in rows + diagnosed})
    (folder / "curves.md").write_text(f"Learning curves (curves.py, commit {', '.join(commits)}, params.yaml of that commit; "
                                    "see README.md)\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
