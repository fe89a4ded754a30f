"""DVC stage `pretrain`: geometry pretraining of the CPU aggregator on multi-view MetaWorld renders.

Writes the checkpoint (official layout: aggregator.*, camera_head.*, depth_head.*, ray_head.*) that the tokens
stage loads by default, the report (--details: held-out depth and camera metrics against the two
baselines, and the linear probe), its headline figures (--metrics) and a depth figure. Rendered scenes and
training state live in --work-dir (not stage outputs): a killed stage resumes, a rerun reuses matching scenes.
"""

import sys
from dataclasses import asdict
from pathlib import Path

from vggtdp import headlines
from vggtdp.pretraining.run import format_summary, run_pretraining
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, record="the held-out evaluation report")
    parser.add_argument("--work-dir", required=True, help="rendered scenes and training state (kept for resuming)")
    parser.add_argument("--checkpoint", required=True, help="the encoder checkpoint to write (safetensors)")
    parser.add_argument("--figure", required=True, help="predicted against true depth (PNG)")
    args, params = parse(parser)
    cfg = params.pretrain
    work = Path(args.work_dir)

    import mlflow

    with stage_run("pretrain", params.tracking, params={"pretrain": asdict(cfg)},
                   inputs=[args.params]):
        report = run_pretraining(cfg, scenes_path=work / "scenes.zarr", state_dir=work,
                                 checkpoint_path=Path(args.checkpoint), figure_path=Path(args.figure),
                                 log_metrics=lambda metrics, step: mlflow.log_metrics(metrics, step=step))
        headlines.write(report, headlines.pretrain(report), details=args.details, metrics=args.metrics)
        flat = {f"{section}.{k}": v for section in ("pretrained", "mean_baseline", "random_weights_trained_heads")
                for k, v in report.get(section, {}).items() if isinstance(v, (int, float))}
        flat |= {f"probe.{name}.mean_r2": report["probe"][name]["mean_r2"]
                 for name in ("pretrained", "random_weights", "raw_pixels")}
        mlflow.log_metrics(flat)
        for path in (args.details, args.figure):
            mlflow.log_artifact(path)
    print(format_summary(report))
    print(f"checkpoint -> {args.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
