"""Does the frozen encoder's output change where the goal is drawn? For each episode's first frame (reach,
seeds 400000..), the pipeline's tokens with the goal sphere drawn and hidden, and, for scale, with the puck
drawn and hidden: per view, the largest change of one token (L2) over the median token norm, and how many
tokens change by more than a tenth of the largest.  Run:  python goal_tokens.py [--seeds 20]
"""
import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import vggtdp.envs  # noqa: F401,E402  (headless GL before mujoco)
from vggtdp.config import load_params  # noqa: E402
from vggtdp.envs.metaworld_env import MetaWorldEnv  # noqa: E402
from vggtdp.evaluation.first_frames import changed_pixels, hidden  # noqa: E402
from vggtdp.evaluation.evaluate import closed_loop_encoder  # noqa: E402


def views(env, cameras):
    frames = env.rig.render(env.data, depth=False)
    return np.stack([frames[c].rgb for c in cameras])


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="reach-v3")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default=str(Path(__file__).with_name("goal_tokens.json")))
    args = parser.parse_args()
    params = load_params(ROOT / "params.yaml")
    e, cameras = params.encoder, params.encoder_cameras
    os.chdir(ROOT)  # params.yaml's paths are relative to the project root
    encoder = closed_loop_encoder(params, None)
    env = MetaWorldEnv(args.task, params.env, depth=False)
    markers = {"goal": env.model.site("goal").rgba, "puck": env.model.geom("objGeom").rgba}
    rows = {name: [] for name in markers}
    try:
        for seed in range(400000, 400000 + args.seeds):
            env.reset(seed)
            shown = views(env, cameras)
            for name, rgba in markers.items():
                with hidden(rgba):
                    without = views(env, cameras)
                with torch.no_grad():
                    t = encoder(torch.from_numpy(np.stack([shown, without]))).float()  # [2, V, T, D]
                change = (t[0] - t[1]).norm(dim=-1)  # [V, T]
                scale = t[0].norm(dim=-1).median()
                for v, camera in enumerate(cameras):
                    rows[name].append({"seed": seed, "camera": camera,
                                       "max_change": float(change[v].max() / scale),
                                       "tokens_changed": int((change[v] > 0.1 * change[v].max()).sum()),
                                       "pixels": changed_pixels(shown[v], without[v])})
    finally:
        env.close()
    summary = {name: {camera: {k: float(np.median([r[k] for r in rs if r["camera"] == camera]))
                               for k in ("max_change", "tokens_changed", "pixels")} for camera in cameras}
               for name, rs in rows.items()}
    out = {"task": args.task, "seeds": f"400000..{400000 + args.seeds - 1}", "encoder": e.checkpoint,
           "image_size": e.image_size, "median_over_seeds": summary, "rows": rows}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
