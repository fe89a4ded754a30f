"""DVC stage `bench`: encoder latency with and without frame-wise token reuse -> bench/*.json, bench/latency.png."""

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import torch

from vggtdp.benchmarks.latency import latency_figure, latency_grid
from vggtdp.config import load_params
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.runtime import resolve_device
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out-dir", default="bench")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    params = load_params(args.params)
    cfg, enc = params.bench, params.encoder
    torch.set_num_threads(cfg.threads)
    device = resolve_device(enc.device)
    encoder = encoder_from_config(enc).to(device)
    views = len(params.encoder_cameras)
    setting = {"arch": enc.arch, "weights": encoder.weights, "views": views, "image_size": enc.image_size,
               "dtype": encoder.resolved_dtype(), "device": str(device), "threads": cfg.threads,
               "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"}
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    import mlflow

    with stage_run("bench", params.tracking, params={"bench": asdict(cfg), "encoder": asdict(enc)},
                   inputs=[args.params],
                   tags={"encoder_weights": encoder.weights}):
        records = latency_grid(encoder, n_obs_steps=cfg.n_obs_steps, batch_sizes=cfg.batch_sizes, views=views,
                               image_size=enc.image_size, warmup=cfg.warmup, repeats=cfg.repeats)
        write_json(out / "latency.json", {"setting": setting, "records": records})
        # DVC plot data: one row per (T, batch) and mode, to compare experiments with `dvc plots diff`
        rows = [{"n_obs_steps": r["n_obs_steps"], "batch_size": r["batch_size"], "ftr": ftr,
                 "latency_ms": r["with_ftr_ms" if ftr else "without_ftr_ms"]} for r in records for ftr in (True, False)]
        write_json(out / "latency_plot.json", rows, indent=1)
        speedups = [{"n_obs_steps": r["n_obs_steps"], "batch_size": r["batch_size"], "speedup": r["speedup"],
                     "ideal": r["ideal_speedup"]} for r in records]
        write_json(out / "ftr_speedup.json", speedups, indent=1)
        summary = {f"speedup_T{r['n_obs_steps']}_b{r['batch_size']}": round(r["speedup"], 3) for r in records}
        write_json(out / "summary.json", summary, indent=1)
        title = (f"VGGT encoder latency, {enc.arch} ({encoder.weights}), {views} views at {enc.image_size} px, "
                 f"{setting['dtype']} on {setting['device_name']}")
        figure = latency_figure(records, out / "latency.png", title)
        mlflow.log_artifact(str(figure))
        mlflow.log_artifact(str(out / "latency.json"))
        for r in records:
            mlflow.log_metric(f"speedup_T{r['n_obs_steps']}", r["speedup"], step=r["batch_size"])
    for r in records:
        print(f"T={r['n_obs_steps']} batch={r['batch_size']:>3}: without FTR {r['without_ftr_ms']:8.1f} ms, "
              f"with FTR {r['with_ftr_ms']:8.1f} ms, speed-up {r['speedup']:.2f} (ideal {r['ideal_speedup']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
