"""DVC stage `tokens@<task>`: the frozen VGGT encoder over every demo frame -> data/tokens/<task>.zarr."""

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import torch

from vggtdp.config import load_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.token_store import precompute_tokens
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.runtime import resolve_device
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--demos-dir", default="data/demos")
    parser.add_argument("--out-dir", default="data/tokens")
    parser.add_argument("--metrics-dir", default="metrics/tokens")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    cfg = params.encoder
    torch.set_num_threads(cfg.threads)
    demos = open_demo_store(Path(args.demos_dir) / f"{args.task}.zarr")
    encoder = encoder_from_config(cfg).to(resolve_device(cfg.device))
    out = Path(args.out_dir) / f"{args.task}.zarr"
    inputs = [args.params, str(demos.path)]

    import mlflow

    tags = {"encoder_weights": encoder.weights, "encoder_fingerprint": encoder.fingerprint_hash()}
    with stage_run(f"tokens@{args.task}", params.tracking, params={"task": args.task, "encoder": asdict(cfg)},
                   inputs=inputs, tags=tags):
        summary = precompute_tokens(encoder, demos, params.encoder_cameras, out, batch_size=cfg.batch_size)
        mlflow.log_metrics({"frames": summary.frames, "frames_per_s": summary.frames_per_s,
                            "wall_s": summary.wall_s, "store_mb": summary.store_bytes / 2**20})
        metrics = Path(args.metrics_dir) / f"{args.task}.json"
        metrics.parent.mkdir(parents=True, exist_ok=True)
        write_json(metrics, {**asdict(summary), "fingerprint": encoder.fingerprint()})
    print(f"{args.task}: {summary.frames} frames at {summary.frames_per_s:.1f} frames/s, "
          f"{summary.store_bytes / 2**20:.0f} MB, weights {summary.weights} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
