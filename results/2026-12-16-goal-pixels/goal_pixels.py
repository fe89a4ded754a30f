"""How many pixels does each task's goal marker cover in the views the policies see?

For each episode seed (the curve seeds 400000..): the first frame, per camera, with and without the goal
site drawn (`vggtdp.evaluation.first_frames.marker_pixels`), at env.image_size and larger sizes. A goal no
pixel shows cannot be known by a visual method.  Run:  python goal_pixels.py [--sizes 112 168 224]
"""
import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import vggtdp.envs  # noqa: F401,E402  (headless GL before mujoco)
from vggtdp.config import load_params  # noqa: E402
from vggtdp.envs.metaworld_env import MetaWorldEnv  # noqa: E402
from vggtdp.evaluation.first_frames import marker_pixels  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", nargs="*", default=["reach-v3", "stick-pull-v3", "pick-out-of-hole-v3"])
    parser.add_argument("--sizes", nargs="*", type=int, default=[112, 168, 224])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default=str(Path(__file__).with_name("goal_pixels.json")))
    args = parser.parse_args()
    params = load_params(ROOT / "params.yaml")
    rows = []
    for task in args.tasks:
        for size in args.sizes:
            env = MetaWorldEnv(task, dataclasses.replace(params.env, image_size=size), depth=False)
            for site in ["goal"]:
                counts = []
                for seed in range(400000, 400000 + args.seeds):
                    env.reset(seed)
                    counts.append(marker_pixels(env, site))
                per_cam = {c: [n[c] for n in counts] for c in counts[0]}
                row = {"task": task, "site": site, "image_size": size, "seeds": f"400000..{400000 + args.seeds - 1}",
                       "pixels": {c: {"min": min(v), "median": float(np.median(v)), "max": max(v)} for c, v in per_cam.items()}}
                rows.append(row)
                print(json.dumps(row), flush=True)
            env.close()
    Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
