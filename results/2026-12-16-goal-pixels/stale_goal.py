"""Is the goal drawn where the episode puts it in the first frame after MetaWorldEnv.reset?

MetaWorld's reset_model sets the goal site's position (model.site_pos) after its last forward pass, so
data.site_xpos, which the renderer draws, keeps an older position until the first env step. For each seed:
the goal in the state (state[36:39]), the drawn site position, and the pixels that change per view when
the kinematics are forwarded (mujoco.mj_forward) once more before rendering.  Run:  python stale_goal.py
stale_goal_32143eb.json is the run before the fix (32143eb: 5.7-24.5 cm off on reach); stale_goal.json the
run after it (MetaWorldEnv.reset forwards the kinematics itself), which must show 0 cm and 0 pixels.
"""
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import vggtdp.envs  # noqa: F401,E402  (headless GL before mujoco)
from vggtdp.config import load_params  # noqa: E402
from vggtdp.envs.metaworld_env import MetaWorldEnv  # noqa: E402
from vggtdp.evaluation.diagnostics import changed_pixels  # noqa: E402
import mujoco  # noqa: E402


def main() -> None:
    params = load_params(ROOT / "params.yaml")
    rows = []
    for task in ["reach-v3", "stick-pull-v3", "pick-out-of-hole-v3"]:
        env = MetaWorldEnv(task, params.env, depth=False)
        for seed in range(400000, 400010):
            obs = env.reset(seed)
            drawn = env.data.site("goal").xpos.copy()
            before = env.rig.render(env.data, depth=False)
            mujoco.mj_forward(env.model, env.data)
            after = env.rig.render(env.data, depth=False)
            rows.append({"task": task, "seed": seed, "goal": np.round(obs.state[36:39], 4).tolist(),
                         "drawn": np.round(drawn, 4).tolist(), "offset_cm": round(100 * float(np.linalg.norm(drawn - obs.state[36:39])), 1),
                         "pixels_changed": {c: changed_pixels(before[c].rgb, after[c].rgb) for c in before}})
            print(json.dumps(rows[-1]), flush=True)
        env.close()
    Path(__file__).with_name("stale_goal.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
