"""DVC stage `report`: the results table (Markdown, JSON) against the paper's numbers, and figures
(success per task, viewpoint curve, encoder latency) -> report/."""

import json
import shutil
import sys
from pathlib import Path

from vggtdp import methods as registry
from vggtdp.report.results import (diagnostics_table, learning_curve_figure, learning_curves, markdown, phase_lines,
                                   results_table, success_figure, viewpoint_figure)
from vggtdp.outputs import write_json, write_text_atomic
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__)
    parser.add_argument("--eval-dir", required=True, help="the eval stages' records (<method>/<task>.json)")
    parser.add_argument("--train-dir", required=True, help="the train stages' records (<method>/<task>.json)")
    parser.add_argument("--probe-dir", required=True, help="the probe stages' records (<task>.json)")
    parser.add_argument("--videos-dir", required=True, help="the eval stages' GIFs (<method>/<task>/)")
    parser.add_argument("--viewpoint", required=True, help="the viewpoint stage's record")
    parser.add_argument("--geometry", required=True, help="the pretrain stage's record")
    parser.add_argument("--latency", required=True, help="the bench stage's figure")
    parser.add_argument("--curves", required=True, help="the learning curves to write (DVC plot data)")
    parser.add_argument("--out-dir", required=True)
    args, params = parse(parser)
    tasks, methods = list(params.tasks), params.run_methods
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = results_table(tasks, methods, Path(args.eval_dir))
    viewpoint = json.loads(Path(args.viewpoint).read_text()) if Path(args.viewpoint).exists() else None
    weights = {json.loads(p.read_text()).get("encoder_weights") for p in Path(args.eval_dir).rglob("*.json")} - {None}
    checkpoint = Path(params.encoder.checkpoint).name if params.encoder.checkpoint else None
    label = "; ".join(f"{checkpoint} ({w[:len('sha256:') + 12]})" if w.startswith("sha256:") and checkpoint else w
                      for w in sorted(weights))
    # the encoder the token-reading methods' columns come from
    labels = {m: f"[{params.encoder.arch}, {label}]" for m in methods if registry.get(m).reads_tokens} if weights else {}
    geometry = json.loads(Path(args.geometry).read_text()) if Path(args.geometry).exists() else None
    notes = [f"VGGT encoder: `{params.encoder.arch}` with weights {', '.join(sorted(weights)) or 'n/a'}"
             + (" (random: no pretrained geometry)" if any(w.startswith("random") for w in weights) else
                " (from `encoder.checkpoint`: " + str(params.encoder.checkpoint) + ")"),
             f"{params.eval.n_episodes} episodes per evaluation, up to {params.eval.max_steps} steps; training "
             + ", ".join(f"{t}: {c.train_steps} steps" if c.train_steps else f"{t}: {params.train.epochs} epochs"
                         for t, c in params.tasks.items())
             + "; " + (f"EMA snapshots every {params.eval.every_epochs} epochs and the last" if params.eval.snapshots
                       is None else f"{params.eval.snapshots} evenly spaced EMA snapshot(s), the last at the end")
             + f"; top-{params.eval.top_k}; training seeds {params.train.seeds}; U-Net down_dims "
               f"{params.policy.down_dims}.",
             "The paper's numbers come from MetaWorld v2 (mujoco-py) and its GPU-scale training; ours from v3 at "
             "the scale in params.yaml."]
    write_json(out / "results.json", {"table": table, "viewpoint": viewpoint, "notes": notes, "column_labels": labels,
                                      "geometry": geometry})
    diagnostics = (phase_lines(tasks, methods, Path(args.eval_dir), Path(args.videos_dir), out)
                   + diagnostics_table(tasks, methods, Path(args.eval_dir), Path(args.probe_dir)))
    write_text_atomic(out / "results.md", markdown(table, methods, notes, labels, geometry, diagnostics))
    success_figure(table, methods, out / "success.png")
    curves = learning_curves(tasks, methods, Path(args.eval_dir), Path(args.train_dir))
    Path(args.curves).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.curves, curves, indent=1)  # the DVC plot
    learning_curve_figure(curves, tasks, methods, out / "learning_curves.png")
    viewpoint_figure(viewpoint["curve"] if viewpoint else None, out / "viewpoint.png")
    if Path(args.latency).exists():
        shutil.copy(args.latency, out / "latency.png")

    import mlflow

    with stage_run("report", params.tracking, params={"tasks": tasks, "methods": methods},
                   inputs=[args.params, args.eval_dir]):
        for name in ("results.md", "results.json", "success.png", "learning_curves.png", "viewpoint.png"):
            mlflow.log_artifact(str(out / name))
        for row in curves:
            mlflow.log_metric(f"success.{row['method']}.{row['task']}.seed{row['seed']}", row["success"], step=row["step"])
        for method, avg in table["average"].items():
            if avg["ours"] is not None:
                mlflow.log_metric(f"average_success.{method}", avg["ours"])
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
