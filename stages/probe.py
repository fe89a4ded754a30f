"""DVC stage `probe@<task>`: what differs between episodes (object and goal positions), and which frozen
features carry it -> data/probe/<task>.npz (first frames of new episodes, which the eval stage probes each
policy's condition on), the R^2 of ridge and projector-shaped probes (--details) and the headline (--metrics)."""

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from vggtdp import headlines
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.evaluation import probes
from vggtdp.evaluation.projector_probe import projector_r2, projector_shape
from vggtdp.evaluation.first_frames import first_frames
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, task=True, record="every probe's R^2")
    parser.add_argument("--frames", required=True, type=Path, help="the first frames to write (<task>.npz)")
    args, params = parse(parser)
    cfg, e = params.diagnose, params.encoder
    torch.set_num_threads(cfg.threads)
    name = f"probe@{args.task}"

    import mlflow

    with stage_run(name, params.tracking, params={"task": args.task, "diagnose": asdict(cfg)},
                   inputs=[args.params]):
        start = time.perf_counter()
        frames = first_frames(args.task, params.env, cfg.seeds, params.point_cloud)
        out = args.frames
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, seeds=np.asarray(cfg.seeds), **frames)
        targets = probes.episode_targets(frames["state"])
        views = [params.env.cameras.index(c) for c in params.encoder_cameras]
        result = {"task": args.task, "episodes": cfg.n_episodes, "train_episodes": cfg.n_train,
                  "targets": {k: v.shape[1] for k, v in targets.items()}, "ridge": {}, "projector": {}}
        for label, random_weights in (("tokens", False), ("random_tokens", True)):
            encoder = encoder_from_config(e, random_weights=random_weights)
            tokens = probes.encode_frames(encoder, frames["rgb"][:, views])
            result["ridge"][label] = probes.ridge_r2(probes.token_ridge_features(tokens), targets, cfg.n_train)
            if label == "tokens" and cfg.projector_steps:
                shape = projector_shape(params)
                for norm in ("none", "center"):
                    result["projector"][f"tokens_{norm}"] = projector_r2(
                        tokens, targets, cfg.n_train, steps=cfg.projector_steps, token_norm=norm, **shape)
        result["ridge"]["pixels"] = probes.pixel_ridge_r2(frames["rgb"], targets, cfg.n_train)
        result["wall_s"] = round(time.perf_counter() - start, 1)
        mlflow.log_metrics({f"{kind}.{feature}.{target}": r2 for kind in ("ridge", "projector")
                            for feature, scores in result[kind].items() for target, r2 in scores.items()})
        headlines.write(result, headlines.probe(result), details=args.details, metrics=args.metrics)
    print(f"{name}: R^2 on {cfg.n_episodes - cfg.n_train} held-out episodes: "
          + "; ".join(f"{kind} {feature} {scores}" for kind in ("ridge", "projector")
                      for feature, scores in result[kind].items()))
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
