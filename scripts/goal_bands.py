"""Where each check seed's goal lies against the demos' goals, for every task of a campaign profile: the facts
the ten-task table's goal-coverage section reads (results/ten-task/goal_bands.json).

    .venv/bin/python scripts/goal_bands.py results/ten-task/params.yaml results/ten-task/goal_bands.json

Per task: the demo seeds the demos stage keeps (the expert probed without rendering under the profile's keep
rule, as vggtdp/data/demos.py does: deterministic for a seed), each one's goal and each check seed's (the
state's last three entries after MetaWorld's reset at that seed), and each check goal's distance to the nearest
demo goal; the same for the object's starting position (on tasks whose goal is fixed, only the object moves). The bands cut that distance at the task's success radius (MetaWorld v3's `evaluate_state`), so a
policy that put the object exactly at its nearest demo's goal would succeed in the first two bands (the
"nearest-demo ceiling") and fail in the third.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.config import EnvConfig, load_params  # noqa: E402
from vggtdp.data.demos import run_episode  # noqa: E402
from vggtdp.envs.metaworld_env import MetaWorldEnv  # noqa: E402

# MetaWorld v3's success radius (cm) per task, from each env's evaluate_state: the object (reach: the hand) within
# it of the goal. stick-pull also needs the stick inserted; disassemble has none (the wrench lifted above a
# height), banded at 7 cm, the radius of most tasks.
SUCCESS_RADIUS_CM = {"reach-v3": 5.0, "pick-out-of-hole-v3": 7.0, "peg-unplug-side-v3": 7.0, "shelf-place-v3": 7.0,
                     "soccer-v3": 7.0, "pick-place-v3": 7.0, "hand-insert-v3": 5.0, "sweep-into-v3": 5.0,
                     "stick-pull-v3": 12.0, "disassemble-v3": 7.0}
RADIUS_NOTE = {"stick-pull-v3": "the handle within 12 cm of the goal, with the stick inserted",
               "disassemble-v3": "no success radius (the wrench lifted above a height): banded at 7 cm"}


GOAL, OBJECT = slice(36, 39), slice(4, 7)  # in MetaWorld's 39-d state: the goal, the (first) object's position


def kept_demo_seeds(env: MetaWorldEnv, demos) -> list[int]:
    """The seeds the demos stage keeps under `demos`' keep rule, in order."""
    kept, attempts = [], 0
    while len(kept) < demos.n_episodes and attempts < demos.max_attempts:
        seed = demos.seed + attempts
        attempts += 1
        if run_episode(env, seed, demos, render=False).success_steps >= demos.min_success_steps:
            kept.append(seed)
    return kept


def task_bands(task: str, demos, check_seeds: list[int]) -> dict:
    env = MetaWorldEnv(task, EnvConfig(image_size=28), render=False)
    try:
        demo_seeds = kept_demo_seeds(env, demos)
        states = {s: env.reset(s, render=False).state.astype(float) for s in demo_seeds + check_seeds}
    finally:
        env.close()

    def nearest(part: slice) -> dict[str, float]:
        demo = np.array([states[s][part] for s in demo_seeds])
        return {str(s): round(100 * float(np.linalg.norm(demo - states[s][part], axis=1).min()), 2) for s in check_seeds}

    return {"radius_cm": SUCCESS_RADIUS_CM[task], "radius_note": RADIUS_NOTE.get(task, "the object within it of the goal"),
            "demo_seeds": demo_seeds, "nearest_demo_cm": nearest(GOAL), "nearest_demo_object_cm": nearest(OBJECT)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("profile", type=Path, help="the campaign profile (its tasks, demos and check seeds)")
    parser.add_argument("out", type=Path, help="the JSON to write")
    args = parser.parse_args()
    params = load_params(args.profile)
    check = list(range(params.eval.check_seed, params.eval.check_seed + params.eval.check_episodes))
    result = {"profile": args.profile.as_posix(), "check_seeds": [check[0], check[-1]],
              "tasks": {task: task_bands(task, params.demos_for(task), check) for task in tqdm(params.tasks, desc="tasks")}}
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"{len(result['tasks'])} tasks -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
