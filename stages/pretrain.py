"""DVC stage `pretrain`: geometry pretraining of the CPU aggregator on multi-view MetaWorld renders.

Writes the checkpoint (official layout: aggregator.*, camera_head.*, depth_head.*, ray_head.*) that the tokens
stage loads by default, metrics/pretrain.json (held-out depth and camera metrics against the two
baselines, and the linear probe) and plots/pretrain_depth.png. Rendered scenes and training state
live in data/pretrain/ (not stage outputs): a killed stage resumes, a rerun reuses matching scenes.
"""

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path

from vggtdp.config import load_params
from vggtdp.pretraining.run import format_summary, run_pretraining, write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--work-dir", default="data/pretrain")
    parser.add_argument("--checkpoint", default="models/pretrained/cpu-small-geometry.safetensors")
    parser.add_argument("--metrics", default="metrics/pretrain.json")
    parser.add_argument("--figure", default="plots/pretrain_depth.png")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    cfg = params.pretrain
    work = Path(args.work_dir)

    import mlflow

    with stage_run("pretrain", params.tracking, params={"pretrain": asdict(cfg)},
                   inputs=[args.params]):
        report = run_pretraining(cfg, scenes_path=work / "scenes.zarr", state_dir=work,
                                 checkpoint_path=Path(args.checkpoint), figure_path=Path(args.figure),
                                 log_metrics=lambda metrics, step: mlflow.log_metrics(metrics, step=step))
        write_json(report, Path(args.metrics))
        flat = {f"{section}.{k}": v for section in ("pretrained", "mean_baseline", "random_weights_trained_heads")
                for k, v in report.get(section, {}).items() if isinstance(v, (int, float))}
        flat |= {f"probe.{name}.mean_r2": report["probe"][name]["mean_r2"]
                 for name in ("pretrained", "random_weights", "raw_pixels")}
        mlflow.log_metrics(flat)
        for path in (args.metrics, args.figure):
            mlflow.log_artifact(path)
    print(format_summary(report))
    print(f"checkpoint -> {args.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
