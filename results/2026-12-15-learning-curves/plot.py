"""curves.jsonl -> curves.png (the report's learning-curve figure), curves.json and curves.md."""
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from vggtdp.report.results import _name, learning_curve_figure  # noqa: E402


def main():
    rows = [json.loads(line) for line in (HERE / "curves.jsonl").read_text().splitlines() if line.strip()]
    for r in rows:  # the bf16 quality guard's runs are curves of their own
        precision = r.get("precision", "fp32")
        r["series"] = (r["method"] if precision == "fp32" else f"{r['method']}-{precision}") + "".join(
            f"-{k}={v}" for k, v in r.get("variant", {}).items())
    diagnosed = [r for r in rows if "diagnostics" in r]
    rows = [r for r in rows if "rate" in r]  # the rest are diagnostics of a run evaluated before (--diagnose-existing)
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    series = list(dict.fromkeys(r["series"] for r in rows))
    methods = [m for m in ("vggt_dp", "dp", "dp3", "state") if m in series] + [s for s in series if "-" in s]
    curve = sorted(({**r, "method": r["series"], "success": r["rate"]} for r in rows),
                   key=lambda r: (tasks.index(r["task"]), methods.index(r["method"]), r["step"]))
    learning_curve_figure(curve, tasks, methods, HERE / "curves.png")
    (HERE / "curves.json").write_text(json.dumps(curve, indent=1) + "\n")
    lines = ["| task | method | step | success on the 20 curve seeds [95 %] | demo seeds (final) | samples/s (1 thread) |",
             "|---|---|---|---|---|---|"]
    for r in curve:
        demo = r.get("demo_seeds")
        lines.append(f"| {r['task']} | {_name(r['method'])} | {r['step']} | {r['successes']}/{r['episodes']} "
                     f"[{100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f}] | "
                     + (f"{demo['successes']}/{demo['episodes']}" if demo else "") + " | "
                     + (f"{r['samples_per_s']:.0f}" if "samples_per_s" in r else "") + " |")
    if diagnosed:
        lines += ["", "Diagnostics of the last snapshot (the eval stage's: condition probe on the first frames of the "
                  "probe episodes 300000.., ridge R^2 on held-out episodes; open loop on the demos)", "",
                  "| task | method | step | condition R^2 object / goal | open-loop chunk error | first-action spread (demos) |",
                  "|---|---|---|---|---|---|"]
        for r in diagnosed:
            probe, loop = r["diagnostics"]["condition_probe"], r["diagnostics"]["open_loop"]
            r2 = " / ".join(f"{probe[k]:.2f}" if k in probe else "-" for k in ("object", "goal"))
            lines.append(f"| {r['task']} | {_name(r['series'])} | {r.get('step', '')} | {r2} | {loop['chunk_mae']:.3f} | "
                         f"{loop['first_action_spread']:.3f} ({loop['demo_first_action_spread']:.3f}) |")
    commits = sorted({r["commit"] for r in rows + diagnosed})
    (HERE / "curves.md").write_text(f"Learning curves (curves.py, commit {', '.join(commits)}, params.yaml of that commit; "
                                    "see README.md)\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
