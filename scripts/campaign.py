"""Run a campaign profile cell by cell through the pipeline's own stage scripts, keeping each finished cell.

A profile is a complete params file (e.g. results/ten-task/params.yaml); a cell is one (method, task) of
it. For each cell whose result is not yet under --out, the stages run in order with `--params PROFILE`
and their outputs under --work: demos and (for methods that read them) tokens once per task, then train
and eval. A finished cell's eval and train metrics, and its eval run's episode table (from MLflow), are
copied to --out/<method>/<task>.json and, with --commit, committed at once, so a stop loses at most the
cell in progress; a killed train stage resumes from its checkpoint when the same --work is used again.
Cells already under --out are never recomputed. With --parallel-seeds a cell's training seeds train as one
process each, side by side (one torch thread each, each its own log under <work>/logs/), before the train
stage collects their finished runs: two seeds on two cores take the time of one.

    .venv/bin/python scripts/campaign.py --params results/ten-task/budget-params.yaml \\
        --out results/ten-task/budget --work data/ten-task/budget --commit --hours 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp import machine  # noqa: E402
from vggtdp.config import load_params  # noqa: E402
from vggtdp.data.demo_store import DemoStoreError, open_demo_store  # noqa: E402
from vggtdp.data.token_store import TokenStoreError, open_token_store  # noqa: E402
from vggtdp import methods  # noqa: E402
from vggtdp.tracking import TableNotFound, load_rows, tracking_uri  # noqa: E402


def cells(params, only: list[str] | None) -> list[tuple[str, str]]:
    """(method, task) in the profile's order: task by task, so a batch finishes whole tasks."""
    every = [(m, t) for t in params.tasks for m in params.run_methods]
    if not only:
        return every
    wanted = {tuple(c.split(":")) for c in only}
    unknown = wanted - set(every)
    if unknown:
        sys.exit(f"campaign: cells {sorted(':'.join(c) for c in unknown)} are not in the profile "
                 f"(method:task; methods that run {params.run_methods}, tasks {sorted(params.tasks)})")
    return [c for c in every if c in wanted]


def run_stage(argv: list[str], log) -> None:
    print(f"campaign: {' '.join(argv)}", file=log, flush=True)
    started = time.time()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # this checkout's library, whatever is installed
    done = subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    if done.returncode:
        raise SystemExit(f"campaign: {argv[0]} failed (exit {done.returncode}); see the log")
    print(f"campaign: {argv[0]} done in {time.time() - started:.0f} s", file=log, flush=True)


def seed_profiles(profile: str, work: Path) -> list[tuple[int, Path]]:
    """One copy of the profile per training seed, each training that seed alone on one thread. The train stage's
    checkpoints are keyed by settings that leave seeds and threads out, so the profile's own train stage later
    finds each seed's run finished and only collects it."""
    params = yaml.safe_load((ROOT / profile).read_text())
    seeds = params["train"]["seeds"]
    folder = work / "profiles"
    folder.mkdir(parents=True, exist_ok=True)
    copies = []
    for seed in seeds:
        params["train"] = {**params["train"], "seeds": [seed], "threads": 1}
        copy = folder / f"{Path(profile).stem}.seed_{seed}.yaml"
        copy.write_text(f"# {profile} training seed {seed} alone (scripts/campaign.py --parallel-seeds)\n"
                        + yaml.safe_dump(params, sort_keys=False))
        copies.append((seed, copy))
    return copies


def train_seeds_side_by_side(argv: list[str], profile: str, work: Path, name: str, log) -> None:
    """The train stage once per seed profile, all at once, each process logging to its own file."""
    runs = []
    for seed, copy in seed_profiles(profile, work):
        seed_log = work / "logs" / f"{name}.seed_{seed}.log"
        seed_log.parent.mkdir(parents=True, exist_ok=True)
        records = ["--details", str(work / "details" / "train-seeds" / f"{name}.{copy.stem}.json"),
                   "--metrics", str(work / "metrics" / "train-seeds" / f"{name}.{copy.stem}.json")]
        command = list(argv)
        command[command.index("--params") + 1] = str(copy)
        command += records
        print(f"campaign: {' '.join(command)} > {seed_log}", file=log, flush=True)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        with open(seed_log, "a") as out:
            runs.append((seed_log, subprocess.Popen([sys.executable, *command], cwd=ROOT, env=env, stdout=out,
                                                    stderr=subprocess.STDOUT)))
    failed = [(path, run.wait()) for path, run in runs]
    failed = [f"{path} (exit {code})" for path, code in failed if code]
    if failed:
        raise SystemExit(f"campaign: training seeds failed; see {', '.join(failed)}")


def store_problem(store: Path, record: Path, demos: Path | None = None) -> str | None:
    """Why a store an earlier sitting left under --work cannot be reused, or None: the demo store, or with
    `demos` the token store encoded from it. A work folder copied to a new machine can keep a store's metadata
    without its chunk files; the stores' own checks (chunk counts and hashes) say so, and the cell rebuilds
    the store instead of failing on it in training."""
    if not record.exists():
        return f"its stage record {record} is missing"
    try:
        if demos is None:
            open_demo_store(store)
        else:
            open_token_store(store, demos=open_demo_store(demos))
    except (DemoStoreError, TokenStoreError) as err:
        return str(err)
    return None


def run_cell(method: str, task: str, profile: str, work: Path, log, parallel_seeds: bool = False) -> dict:
    """The stages of one cell, laid out under `work` as dvc.yaml lays them out under the project; returns
    the eval record with the training record beside it."""
    demos, tokens, models = work / "demos" / f"{task}.zarr", work / "tokens" / f"{task}.zarr", work / "models" / method / task
    records = {stage: (work / "details" / stage, work / "metrics" / stage) for stage in ("demos", "tokens", "train", "eval")}

    def outputs(stage: str, name: str) -> list[str]:
        details, metrics = records[stage]
        return ["--details", str(details / f"{name}.json"), "--metrics", str(metrics / f"{name}.json")]

    common = ["--params", profile, "--task", task]
    demos_problem = store_problem(demos, records["demos"][1] / f"{task}.json")
    if demos_problem:
        print(f"campaign: recording {demos}: {demos_problem}", file=log, flush=True)
        run_stage(["stages/demos.py", *common, "--store", str(demos), *outputs("demos", task)], log)
    reads_tokens = methods.get(method).reads_tokens
    tokens_problem = reads_tokens and (
        "its demos were recorded again" if demos_problem else
        store_problem(tokens, records["tokens"][1] / f"{task}.json", demos))
    if tokens_problem:
        print(f"campaign: encoding {tokens}: {tokens_problem}", file=log, flush=True)
        run_stage(["stages/tokens.py", *common, "--demos", str(demos), "--store", str(tokens), *outputs("tokens", task)],
                  log)
    token_args = ["--tokens", str(tokens)] if reads_tokens else []
    started = time.time()
    train = ["stages/train.py", *common, "--method", method, "--demos", str(demos), *token_args, "--models", str(models)]
    if parallel_seeds:
        train_seeds_side_by_side(train, profile, work, f"{method}-{task}", log)
    run_stage([*train, *outputs("train", f"{method}/{task}")], log)
    train_s = time.time() - started
    run_stage(["stages/eval.py", *common, "--method", method, "--demos", str(demos), *token_args, "--models", str(models),
               "--videos", str(work / "videos" / method / task), *outputs("eval", f"{method}/{task}")], log)
    result = json.loads((records["eval"][0] / method / f"{task}.json").read_text())
    result["train"] = json.loads((records["train"][0] / method / f"{task}.json").read_text())
    result["train_stage_wall_s"] = train_s
    result["cell_wall_s"] = time.time() - started
    result["machine"] = machine.describe()
    result["parallel_seeds"] = parallel_seeds
    return result


def commit(paths: list[Path], message: str) -> None:
    for attempt in range(30):  # another git command may hold the index lock for a moment
        added = subprocess.run(["git", "add", "--", *map(str, paths)], cwd=ROOT, capture_output=True, text=True)
        done = added.returncode == 0 and subprocess.run(
            ["git", "commit", "-q", "-m", message, "--", *map(str, paths)], cwd=ROOT,
            capture_output=True, text=True).returncode == 0
        if done:
            return
        time.sleep(2)
    print(f"campaign: could not commit {paths}; they stay in the work tree", file=sys.stderr)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", required=True, help="the campaign profile (a complete params file)")
    parser.add_argument("--out", required=True, type=Path, help="where finished cells are kept (committed)")
    parser.add_argument("--work", required=True, type=Path, help="stores, models and stage metrics (not committed)")
    parser.add_argument("--cells", nargs="*", help="method:task cells to run (default: every cell of the profile)")
    parser.add_argument("--hours", type=float, default=None, help="start no new cell after this many hours")
    parser.add_argument("--commit", action="store_true", help="commit each finished cell")
    parser.add_argument("--parallel-seeds", action="store_true",
                        help="train each cell's seeds as one process each, side by side, one thread each")
    parser.add_argument("--log", type=Path, default=None, help="stage output (default: <work>/campaign.log)")
    args = parser.parse_args()

    params = load_params(ROOT / args.params)
    if params.eval.diagnostics:
        sys.exit(f"campaign: {args.params} sets eval.diagnostics, which probes the policy on the probe stage's first "
                 "frames; a campaign runs no probe stage: set eval.diagnostics: false in the profile")
    args.work.mkdir(parents=True, exist_ok=True)
    started = time.time()
    with open(args.log or args.work / "campaign.log", "a") as log:
        for method, task in cells(params, args.cells):
            out = args.out / method / f"{task}.json"
            if out.exists():
                continue
            if args.hours is not None and time.time() - started > args.hours * 3600:
                print(f"campaign: {args.hours} h spent; stopping before {method}:{task}")
                break
            print(f"campaign: {method}:{task} ...", flush=True)
            result = run_cell(method, task, str(args.params), args.work, log, args.parallel_seeds)
            result["profile"] = str(args.params)
            try:  # every episode's seed, outcome and phases, kept with the cell: the MLflow store stays here
                result["episode_table"] = load_rows(result["mlflow_run"]["run_id"], "episodes.json",
                                                    tracking_uri(params.tracking, ROOT))
            except TableNotFound as error:  # the cell's scores stand without it
                print(f"campaign: {method}:{task} kept without its episode table: {error}", file=sys.stderr, flush=True)
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(result, indent=2) + "\n")
            os.replace(tmp, out)
            print(f"campaign: {method}:{task} done in {result['cell_wall_s'] / 60:.1f} min: "
                  f"{result['successes']}/{result['episodes']} (protocol mean {result['success_mean']:.2f})", flush=True)
            if args.commit:
                commit([out], f"{args.out.as_posix()}: {method} on {task} ({result['cell_wall_s'] / 60:.0f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
