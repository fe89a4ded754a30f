"""Can a projector-shaped probe pull the goal out of the frozen tokens, with the mean pool (paper) or
attention pooling (methods.vggt_dp.pool)?

First frames of `--episodes` new episodes (seeds 300000.., the probe stage's), tokens of the pipeline's
encoder (params.yaml), the projector-shaped probe of `vggtdp.evaluation.probes.projector_r2` fitted
on the first 75 % and scored (R^2 of object and goal positions) on the rest.
Run:  python goal_probe.py --tasks reach-v3 pick-out-of-hole-v3   (one thread; a few minutes per task)
goal_probe_f9f6614.jsonl ran before MetaWorldEnv.reset drew the first frame's goal in the right place
(its goal R^2 are void); goal_probe.jsonl after.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import vggtdp.envs  # noqa: F401,E402  (headless GL before mujoco)
from vggtdp.config import load_params  # noqa: E402
from vggtdp.evaluation import first_frames, probes  # noqa: E402
from vggtdp.evaluation.evaluate import closed_loop_encoder  # noqa: E402
from vggtdp.tracking import git_commit  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", nargs="*", default=["reach-v3", "pick-out-of-hole-v3"])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", default=str(Path(__file__).with_name("goal_probe.jsonl")))
    args = parser.parse_args()
    torch.set_num_threads(1)
    params = load_params(ROOT / "params.yaml")
    os.chdir(ROOT)  # params.yaml's paths are relative to the project root
    encoder = closed_loop_encoder(params, None)
    commit = git_commit(ROOT)
    n_train = int(0.75 * args.episodes)
    for task in args.tasks:
        frames = first_frames.first_frames(task, params.env, list(range(300000, 300000 + args.episodes)), progress=False)
        views = [params.env.cameras.index(c) for c in params.encoder_cameras]
        tokens = probes.encode_frames(encoder, frames["rgb"][:, views])
        targets = probes.episode_targets(frames["state"])
        for pool in ("mean", "attention"):
            for token_norm in ("none", "center"):
                t0 = time.time()
                r2 = probes.projector_r2(tokens, targets, n_train, steps=args.steps, pool=pool, token_norm=token_norm)
                row = {"task": task, "pool": pool, "token_norm": token_norm, "steps": args.steps,
                       "episodes": f"300000..{300000 + args.episodes - 1}", "n_train": n_train, "r2": r2,
                       "seconds": round(time.time() - t0), "commit": commit}
                print(json.dumps(row), flush=True)
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
