"""DVC stage `tokens@<task>`: the frozen VGGT encoder over every demo frame -> a token store (zarr), with the
run's summary (--details) and its headline figure (--metrics)."""

import sys
from dataclasses import asdict
from pathlib import Path

import torch

from vggtdp import headlines
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.token_store import precompute_tokens
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.runtime import resolve_device
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, task=True, record="the run's summary and the encoder's fingerprint")
    parser.add_argument("--demos", required=True, type=Path, help="the task's demo store")
    parser.add_argument("--store", required=True, type=Path, help="the token store to write (<task>.zarr)")
    args, params = parse(parser)
    cfg = params.encoder
    torch.set_num_threads(cfg.threads)
    demos = open_demo_store(args.demos)
    encoder = encoder_from_config(cfg).to(resolve_device(cfg.device))
    out = args.store
    inputs = [args.params, str(demos.path)]

    import mlflow

    tags = {"encoder_weights": encoder.weights, "encoder_fingerprint": encoder.fingerprint_hash()}
    with stage_run(f"tokens@{args.task}", params.tracking, params={"task": args.task, "encoder": asdict(cfg),
                                                               "augment": asdict(params.augment)},
                   inputs=inputs, tags=tags):
        summary = precompute_tokens(encoder, demos, params.encoder_cameras, out, batch_size=cfg.batch_size,
                                    shifted_copies=params.augment.shifted_copies, shift_px=params.augment.shift_px)
        mlflow.log_metrics({"frames": summary.frames, "frames_per_s": summary.frames_per_s,
                            "wall_s": summary.wall_s, "store_mb": summary.store_bytes / 2**20})
        headlines.write({**asdict(summary), "fingerprint": encoder.fingerprint()}, headlines.tokens(asdict(summary)),
                        details=args.details, metrics=args.metrics)
    print(f"{args.task}: {summary.frames} frames at {summary.frames_per_s:.1f} frames/s, "
          f"{summary.store_bytes / 2**20:.0f} MB, weights {summary.weights} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
