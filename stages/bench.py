"""DVC stage `bench`: encoder latency with and without frame-wise token reuse -> every record (--details), a
figure, DVC plot data (--latency-plot, --speedup-plot) and the headline speed-ups (--metrics)."""

import sys
from dataclasses import asdict
from pathlib import Path

import torch

from vggtdp.benchmarks.latency import latency_figure, latency_grid
from vggtdp import headlines
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.runtime import resolve_device
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, record="the setting and every (T, batch) record")
    parser.add_argument("--figure", required=True, help="latency against batch size (PNG)")
    parser.add_argument("--latency-plot", required=True, help="DVC plot data: latency per (T, batch) and mode")
    parser.add_argument("--speedup-plot", required=True, help="DVC plot data: FTR's speed-up per (T, batch)")
    args, params = parse(parser)
    cfg, enc = params.bench, params.encoder
    torch.set_num_threads(cfg.threads)
    device = resolve_device(enc.device)
    encoder = encoder_from_config(enc).to(device)
    views = len(params.encoder_cameras)
    setting = {"arch": enc.arch, "weights": encoder.weights, "views": views, "image_size": enc.image_size,
               "dtype": encoder.resolved_dtype(), "device": str(device), "threads": cfg.threads,
               "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"}

    import mlflow

    with stage_run("bench", params.tracking, params={"bench": asdict(cfg), "encoder": asdict(enc)},
                   inputs=[args.params],
                   tags={"encoder_weights": encoder.weights}):
        records = latency_grid(encoder, n_obs_steps=cfg.n_obs_steps, batch_sizes=cfg.batch_sizes, views=views,
                               image_size=enc.image_size, warmup=cfg.warmup, repeats=cfg.repeats)
        headlines.write({"setting": setting, "records": records}, headlines.bench(records, params.policy.n_obs_steps),
                        details=args.details, metrics=args.metrics)
        # DVC plot data: one row per (T, batch) and mode, to compare experiments with `dvc plots diff`
        rows = [{"n_obs_steps": r["n_obs_steps"], "batch_size": r["batch_size"], "ftr": ftr,
                 "latency_ms": r["with_ftr_ms" if ftr else "without_ftr_ms"]} for r in records for ftr in (True, False)]
        write_json(args.latency_plot, rows, indent=1)
        speedups = [{"n_obs_steps": r["n_obs_steps"], "batch_size": r["batch_size"], "speedup": r["speedup"],
                     "ideal": r["ideal_speedup"]} for r in records]
        write_json(args.speedup_plot, speedups, indent=1)
        title = (f"VGGT encoder latency, {enc.arch} ({encoder.weights}), {views} views at {enc.image_size} px, "
                 f"{setting['dtype']} on {setting['device_name']}")
        figure = latency_figure(records, Path(args.figure), title)
        mlflow.log_artifact(str(figure))
        mlflow.log_artifact(args.details)
        for r in records:
            mlflow.log_metric(f"speedup_T{r['n_obs_steps']}", r["speedup"], step=r["batch_size"])
    for r in records:
        print(f"T={r['n_obs_steps']} batch={r['batch_size']:>3}: without FTR {r['without_ftr_ms']:8.1f} ms, "
              f"with FTR {r['with_ftr_ms']:8.1f} ms, speed-up {r['speedup']:.2f} (ideal {r['ideal_speedup']})")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
