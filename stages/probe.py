"""DVC stage `probe@<task>`: what differs between episodes (object and goal positions), and which frozen
features carry it -> data/probe/<task>.npz (first frames of new episodes, which the eval stage probes each
policy's condition on) and metrics/probe/<task>.json (R^2 of ridge and projector-shaped probes)."""

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from vggtdp.config import load_params
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.evaluation import diagnostics
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out-dir", default="data/probe")
    parser.add_argument("--metrics-dir", default="metrics/probe")
    args = parser.parse_args()
    params = load_params(args.params)
    cfg, e = params.diagnose, params.encoder
    torch.set_num_threads(cfg.threads)
    name = f"probe@{args.task}"

    import mlflow

    with stage_run(name, params.tracking, params={"task": args.task, "diagnose": asdict(cfg)},
                   inputs=[args.params]):
        start = time.perf_counter()
        frames = diagnostics.first_frames(args.task, params.env, cfg.seeds, params.point_cloud)
        out = Path(args.out_dir) / f"{args.task}.npz"
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, seeds=np.asarray(cfg.seeds), **frames)
        targets = diagnostics.episode_targets(frames["state"])
        views = [params.env.cameras.index(c) for c in params.encoder_cameras]
        result = {"task": args.task, "episodes": cfg.n_episodes, "train_episodes": cfg.n_train,
                  "targets": {k: v.shape[1] for k, v in targets.items()}, "ridge": {}, "projector": {}}
        for label, random_weights in (("tokens", False), ("random_tokens", True)):
            encoder = encoder_from_config(e, random_weights=random_weights)
            tokens = diagnostics.encode_frames(encoder, frames["rgb"][:, views])
            result["ridge"][label] = diagnostics.ridge_r2(diagnostics.token_ridge_features(tokens), targets, cfg.n_train)
            if label == "tokens" and cfg.projector_steps:
                m = params.methods.get("vggt_dp")
                shape = dict(width=m.width, layers=m.layers, heads=m.heads) if m else {}
                for norm in ("none", "center"):
                    result["projector"][f"tokens_{norm}"] = diagnostics.projector_r2(
                        tokens, targets, cfg.n_train, steps=cfg.projector_steps, token_norm=norm, **shape)
        result["ridge"]["pixels"] = diagnostics.pixel_ridge_r2(frames["rgb"], targets, cfg.n_train)
        result["wall_s"] = round(time.perf_counter() - start, 1)
        mlflow.log_metrics({f"{kind}.{feature}.{target}": r2 for kind in ("ridge", "projector")
                            for feature, scores in result[kind].items() for target, r2 in scores.items()})
        metrics = Path(args.metrics_dir) / f"{args.task}.json"
        metrics.parent.mkdir(parents=True, exist_ok=True)
        write_json(metrics, result)
    print(f"{name}: R^2 on {cfg.n_episodes - cfg.n_train} held-out episodes: "
          + "; ".join(f"{kind} {feature} {scores}" for kind in ("ridge", "projector")
                      for feature, scores in result[kind].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
