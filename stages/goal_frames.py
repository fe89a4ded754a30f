"""DVC stage `goal_frames@<task>`: frames of new episodes, the arm moved at random, encoded by the frozen encoder and
labelled with the goal's position -> data/goal_frames/<task>.npz, for VGGT-DP's goal estimator
(methods.vggt_dp.goal_estimator: frames). With goal_frames.episodes 0 (the paper's pipeline) an empty set."""

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

import vggtdp.envs  # noqa: F401  (headless GL settings, before mujoco loads)
from vggtdp.data.goal_frames import write_goal_frames
from vggtdp.data.labels import GOAL
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.evaluation.first_frames import moving_frames
from vggtdp.evaluation.probes import encode_frames
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, task=True, record="the set's size and the seeds it used")
    parser.add_argument("--frames", required=True, type=Path, help="the goal frames to write (<task>.npz)")
    args, params = parse(parser)
    cfg, e = params.goal_frames, params.encoder
    torch.set_num_threads(e.threads)
    encoder = encoder_from_config(e)  # on the CPU, as the probe stage's (encode_frames)
    cameras = params.encoder_cameras

    import mlflow

    with stage_run(f"goal_frames@{args.task}", params.tracking, params={"task": args.task, **asdict(cfg)},
                   inputs=[args.params], tags={"encoder_fingerprint": encoder.fingerprint_hash()}):
        start = time.perf_counter()
        if cfg.episodes:
            frames = moving_frames(args.task, params.env, cfg.seeds, cameras, cfg.frames_per_episode,
                                   cfg.random_steps)
            tokens = encode_frames(encoder, frames["rgb"], batch_size=e.batch_size)
        else:  # the paper's pipeline: an empty set
            frames = {"state": np.zeros((0, 39)), "episode": np.zeros(0, np.int64)}
            tokens = np.zeros((0, len(cameras), 0, 0), np.float16)
        write_goal_frames(args.frames, tokens=tokens, states=frames["state"], episode=frames["episode"],
                          seeds=cfg.seeds, task=args.task, fingerprint_hash=encoder.fingerprint_hash())
        goals = frames["state"][:, GOAL]
        summary = {"task": args.task, "episodes": cfg.episodes, "frames": len(tokens), "seeds": cfg.seeds,
                   "goal_spread_m": goals.std(0).round(4).tolist() if len(goals) else None,
                   "wall_s": round(time.perf_counter() - start, 1)}
        mlflow.log_metrics({"frames": len(tokens), "wall_s": summary["wall_s"]})
        write_json(args.details, summary)
        write_json(args.metrics, {"frames": len(tokens)})
    print(f"goal_frames@{args.task}: {len(tokens)} frames of {cfg.episodes} episodes in {summary['wall_s']:.0f} s "
          f"-> {args.frames}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
