"""Learning curves: success against training step for every method on reach, stick-pull and
pick-out-of-hole, through the project's own trainer and evaluator, at the default params except
the step budget (and one thread per process, so two workers share the two cores).

Each (task, method) trains to --steps steps; an EMA snapshot every quarter is rolled out on the
20 curve seeds 400000.. (neither the eval seeds 100000.. the protocol chooses on nor the check seeds
200000..: the budget picked from these curves is not tuned on the episodes the report scores); the last snapshot also replays the 10 demo seeds.
Every evaluation is appended as one JSON line to curves.jsonl (so a stop loses at most one job);
`plot.py` draws them.  Run:  python curves.py --worker 0 & python curves.py --worker 1
"""
import argparse
import dataclasses
import fcntl
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import vggtdp.envs  # noqa: F401,E402  (headless GL before mujoco)
from vggtdp.config import load_params  # noqa: E402
from vggtdp.data.demo_store import open_demo_store  # noqa: E402
from vggtdp.data.demos import generate_demos  # noqa: E402
from vggtdp.data.sequence import WindowDataset  # noqa: E402
from vggtdp.data.token_store import precompute_tokens  # noqa: E402
from vggtdp.encoders.tokens import build_frozen_encoder  # noqa: E402
from vggtdp.evaluation.diagnostics import first_frames, policy_diagnostics  # noqa: E402
from vggtdp.evaluation.evaluate import Evaluator, closed_loop_encoder  # noqa: E402
from vggtdp.evaluation.protocol import rate_summary  # noqa: E402
from vggtdp.policies.diffusion import load_policy  # noqa: E402
from vggtdp.policies.methods import METHODS, build_policy  # noqa: E402
from vggtdp.training.trainer import SNAPSHOTS, train_policy  # noqa: E402

HERE = Path(__file__).resolve().parent
TASKS = ["reach-v3", "stick-pull-v3", "pick-out-of-hole-v3"]
METHOD_ORDER = ["state", "vggt_dp", "dp", "dp3"]
CURVE_SEED = 400000


def ensure_data(params, task, data_dir):
    """The pipeline's demos and tokens where they exist (data/) and the demos, renders and encoder are the
    default's, else made here the same way (under a folder named by the changed settings)."""
    demos_path, tokens_path = ROOT / "data/demos" / f"{task}.zarr", ROOT / "data/tokens" / f"{task}.zarr"
    if not DATA_VARIANT and demos_path.exists() and tokens_path.exists():
        return demos_path, tokens_path
    data_dir = data_dir / "".join(f"{k}={v}" for k, v in DATA_VARIANT.items()) if DATA_VARIANT else data_dir
    (data_dir / "demos").mkdir(parents=True, exist_ok=True)
    (data_dir / "tokens").mkdir(parents=True, exist_ok=True)
    demos_path, tokens_path = data_dir / "demos" / f"{task}.zarr", data_dir / "tokens" / f"{task}.zarr"
    with open(data_dir / f"{task}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the other worker waits while one makes them
        if not (tokens_path / "zarr.json").exists():
            demos_cfg = dataclasses.replace(params.demos, workers=1)
            generate_demos(task, demos_path, demos=demos_cfg, env_cfg=params.env, point_cloud=params.point_cloud,
                           progress=False)
            e = params.encoder
            encoder = build_frozen_encoder(e.arch, str(ROOT / e.checkpoint), e.seed, layer=e.layer,
                                           keep_register_tokens=e.keep_register_tokens, view_mode=e.view_mode,
                                           image_size=e.image_size, dtype=e.dtype)
            precompute_tokens(encoder, open_demo_store(demos_path), params.encoder_cameras, tokens_path,
                              batch_size=e.batch_size, progress=False)
    return demos_path, tokens_path


VARIANT = {}  # --set: settings changed from the default (rows and output names carry them)
TRAIN_SEED = 0  # --seed: the training seed (noise, diffusion steps, pruning, batch order); 0 for the earlier rows
DATA_VARIANT = {}  # those of them (env.*, encoder.*, demos.*) that change the demos or their tokens


def series_name(params, method):
    name = method if params.train.precision == "fp32" else f"{method}-{params.train.precision}"
    return name + "".join(f"-{k}={v}" for k, v in VARIANT.items()) + (f"-seed{TRAIN_SEED}" if TRAIN_SEED else "")


def job_data(params, task, method, data_dir):
    demos_path, tokens_path = ensure_data(params, task, data_dir)
    P, m = params.policy, METHODS[method]
    demos = open_demo_store(demos_path)
    data = WindowDataset(demos, m.obs_keys, horizon=P.horizon, n_obs_steps=P.n_obs_steps,
                         n_action_steps=P.n_action_steps, tokens_path=tokens_path if "tokens" in m.obs_keys else None,
                         cameras=m.cameras(params))
    return demos_path, tokens_path, demos, data


def diagnose_existing(params, task, method, out_root, data_dir, log):
    """diagnose() for a job that ran before curves.py had it: its last snapshot under --out."""
    _, tokens_path, demos, data = job_data(params, task, method, data_dir)
    snapshot = sorted((out_root / task / series_name(params, method) / SNAPSHOTS).glob("epoch_*.pt"))[-1]
    encoder = closed_loop_encoder(params, tokens_path) if "tokens" in METHODS[method].obs_keys else None
    log({"task": task, "method": method, "precision": params.train.precision, "variant": VARIANT,
         "epoch": int(snapshot.stem.split("_")[1]), "diagnostics": diagnose(params, task, method, snapshot, data,
                                                                             demos, encoder)})


def diagnose(params, task, method, snapshot, data, demos, encoder):
    """The eval stage's diagnostics for the snapshot: its condition probed on the first frames of the
    probe stage's episodes (diagnose.seed ..; object and goal R^2) and the open loop on its demos."""
    frames = first_frames(task, params.env, params.diagnose.seeds, params.point_cloud, progress=False)
    out = policy_diagnostics(load_policy(snapshot), METHODS[method].obs_keys, data, demos.episode_ends, frames,
                             params.diagnose.n_train, env_cameras=params.env.cameras,
                             cameras=METHODS[method].cameras(params), encoder=encoder)
    out["open_loop"].pop("first_actions")
    return out


def run_job(params, task, method, steps, out_root, data_dir, log):
    """Train (task, method) to about `steps` steps, then roll out its four snapshots (and the demo seeds)."""
    demos_path, tokens_path, demos, data = job_data(params, task, method, data_dir)
    m = METHODS[method]
    steps_per_epoch = math.ceil(len(data) / params.train.batch_size)
    every = max(1, math.ceil(steps / steps_per_epoch / 4))
    train = dataclasses.replace(params.train, epochs=4 * every, threads=1)
    torch.manual_seed(TRAIN_SEED)
    policy = build_policy(method, params, data)
    out = out_root / task / series_name(params, method)
    started = time.time()
    result = train_policy(policy, data, train, out, data_identity={"demos": str(demos_path)}, seed=TRAIN_SEED,
                          snapshot_epochs=[every * i for i in range(1, 5)], progress=False)
    train_s = time.time() - started
    evaluator = Evaluator(params, method, task, tokens_path=tokens_path if "tokens" in m.obs_keys else None)
    check = list(range(CURVE_SEED, CURVE_SEED + params.eval.n_episodes))
    try:
        snapshots = sorted((out / SNAPSHOTS).glob("epoch_*.pt"))
        for i, snapshot in enumerate(snapshots):
            epoch = int(snapshot.stem.split("_")[1])
            t0 = time.time()
            summary = evaluator.evaluate(snapshot, check)
            row = {"task": task, "method": method, "precision": params.train.precision, "variant": VARIANT, "train_seed": TRAIN_SEED, "epoch": epoch, "step": epoch * steps_per_epoch,
                   "seeds": f"{CURVE_SEED}+", **rate_summary(sum(e.success for e in summary.episodes), len(check)),
                   "eval_s": round(time.time() - t0, 1)}
            if i == len(snapshots) - 1:
                row.update(train_s=round(train_s), samples_per_s=round(result.samples_per_s, 1),
                           final_losses=result.final_losses)
                seeds = demos["meta/episode_seeds"][:].tolist()[:params.eval.demo_episodes]
                replay = evaluator.evaluate(snapshot, seeds)
                row["demo_seeds"] = rate_summary(sum(e.success for e in replay.episodes), len(seeds))
                row["diagnostics"] = diagnose(params, task, method, snapshot, data, demos, evaluator.encoder)
            log(row)
    finally:
        evaluator.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--worker", type=int, required=True)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--out", default="/tmp/vggtdp-curves")
    parser.add_argument("--log", default=str(HERE / "curves.jsonl"))
    parser.add_argument("--tasks", nargs="*", default=TASKS)
    parser.add_argument("--methods", nargs="*", default=METHOD_ORDER)
    parser.add_argument("--seed", type=int, default=0, help="training seed (a second seed for the same settings)")
    parser.add_argument("--precision", default="fp32", help="train.precision (the bf16 quality guard)")
    parser.add_argument("--diagnose-existing", action="store_true",
                        help="only the diagnostics of jobs that ran before (their last snapshot under --out)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=JSON",
                        help="settings, e.g. token_norm='\"center\"' (a method's) or env.image_size=168 (demos and tokens remade)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    global TRAIN_SEED
    TRAIN_SEED = args.seed
    params = load_params(ROOT / "params.yaml")
    params.eval = dataclasses.replace(params.eval, n_envs=1, threads=1)
    params.train = dataclasses.replace(params.train, precision=args.precision)
    for item in args.set:  # KEY: a method setting, or section.key of env / encoder
        key, value = item.split("=", 1)
        VARIANT[key] = json.loads(value)
        if "." in key:
            section, name = key.split(".", 1)
            if section not in ("env", "encoder", "demos"):
                parser.error(f"--set {key}: only env.*, encoder.* and demos.* sections (or method settings)")
            setattr(params, section, dataclasses.replace(getattr(params, section), **{name: VARIANT[key]}))
            DATA_VARIANT[key] = VARIANT[key]
        else:
            for method in args.methods:
                params.methods[method] = dataclasses.replace(params.methods[method], **{key: VARIANT[key]})
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out_root, data_dir = Path(args.out), Path(args.out) / "data"
    (data_dir / "demos").mkdir(parents=True, exist_ok=True)
    (data_dir / "tokens").mkdir(parents=True, exist_ok=True)
    jobs = [(t, m) for t in args.tasks for m in args.methods]
    claims = out_root / "claims"
    claims.mkdir(exist_ok=True)

    def log(row):
        row |= {"commit": commit, "params": "params.yaml of the commit; train.epochs set per job, threads 1, eval.n_envs 1"}
        with open(args.log, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)

    if args.diagnose_existing:
        for task, method in jobs[args.worker::args.workers]:
            diagnose_existing(params, task, method, out_root, data_dir, log)
        return
    for task, method in jobs:
        try:  # a job is claimed once: the first worker to create its file runs it
            (claims / f"{task}.{series_name(params, method)}").open("x").close()
        except FileExistsError:
            continue
        t0 = time.time()
        run_job(params, task, method, args.steps, out_root, data_dir, log)
        print(f"worker {args.worker}: {task} {method} done in {time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
