"""kill -9 at random points of the demos, tokens and training writers and of the eval stage, then rerun: the
outputs must equal an uninterrupted run's, every time. Each writer runs in a child process that prints "ready"
once its imports are done; it is killed at a random moment of its measured working time (seeded, so a failure
can be replayed), then the same job runs again to the end and its output is compared.

Marked `faults`: 8 kill points per writer (`VGGTDP_FAULT_KILLS=20 pytest -m faults` repeats the old run of 20)
and 20 for the eval stage (`VGGTDP_EVAL_FAULT_KILLS`), 8 minutes in all on a 2-core AVX2 EPYC (2026-12-23,
shared: demos 202 s, training 119, eval 116, tokens 50); `-m "not faults"` leaves them out. The eval stage's
runs are forks of one process that holds its imports, so a kill point costs its work, not 7 s of imports.
"""

import collections
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import PROJECT_ROOT

KILLS = int(os.environ.get("VGGTDP_FAULT_KILLS", "8"))  # kill points per writer (seeded)
EVAL_KILLS = int(os.environ.get("VGGTDP_EVAL_FAULT_KILLS", "20"))  # kill points of the eval stage (seeded)
pytestmark = pytest.mark.faults

DEMOS = """
import sys
import vggtdp.envs
from vggtdp.config import DemosConfig, EnvConfig, PointCloudConfig
from vggtdp.data.demos import generate_demos
print("ready", flush=True)
generate_demos("reach-v3", sys.argv[1], demos=DemosConfig(n_episodes=2, max_attempts=6, max_steps=200,
               stop_after_success=6, min_success_steps=3, chunk_steps=8, workers=2),
               env_cfg=EnvConfig(cameras=["corner2"], image_size=28),
               point_cloud=PointCloudConfig(cameras=["corner2"], num_points=32, presample=512), progress=False)
"""

TOKENS = """
import sys
from tests.conftest import TINY_AGGREGATOR
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.token_store import precompute_tokens
from vggtdp.encoders.tokens import build_frozen_encoder
encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
print("ready", flush=True)
precompute_tokens(encoder, open_demo_store(sys.argv[2]), ["corner2"], sys.argv[1], batch_size=2, progress=False)
"""

TRAIN = """
import sys, dataclasses, torch
from tests.training.test_trainer import _setup, _train
from pathlib import Path
torch.set_num_threads(1)
params, data = _setup((Path(sys.argv[2]), Path(sys.argv[3])))
cfg = dataclasses.replace(params.train, epochs=12, checkpoint_every=1)
print("ready", flush=True)
_train(params, data, Path(sys.argv[1]), cfg=cfg, snapshot_epochs=[4, 8, 12])
"""


def _start(code: str, *args) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT), "OMP_NUM_THREADS": "1"}
    child = subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=PROJECT_ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready", child.stderr.read()[-3000:]
    return child


def _run(code: str, *args) -> float:
    """Run to the end; returns the working time (after the imports)."""
    child = _start(code, *args)
    started = time.perf_counter()
    _, err = child.communicate(timeout=600)
    assert child.returncode == 0, err[-3000:]
    return time.perf_counter() - started


def _kill_then_rerun(code: str, out: Path, *inputs, working_s: float, rng: np.random.Generator) -> float:
    """Kill a run at a random moment of its working time, then run it again to the end; returns the moment."""
    moment = float(rng.uniform(0.0, working_s))
    child = _start(code, out, *inputs)
    time.sleep(moment)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    _run(code, out, *inputs)
    return moment


def _store_arrays(path: Path) -> dict[str, np.ndarray]:
    import zarr

    root = zarr.open_group(path, mode="r")
    out = {}

    def walk(group, prefix=""):
        for name, array in group.arrays():
            out[prefix + name] = array[:]
        for name, sub in group.groups():
            walk(sub, f"{prefix}{name}/")

    walk(root)
    return out


def _same_store(a: Path, b: Path) -> None:
    left, right = _store_arrays(a), _store_arrays(b)
    assert sorted(left) == sorted(right)
    for name in left:
        np.testing.assert_array_equal(left[name], right[name], err_msg=name)


def _no_leftovers(folder: Path) -> None:
    leftovers = [p.name for p in folder.iterdir() if ".partial" in p.name or ".tmp-" in p.name]
    assert not leftovers, leftovers


def _report(name: str, moments: list[float], working_s: float, **more) -> None:
    # the counts go to the log (and the note): kill points tried and how many ended equal
    print(json.dumps({"writer": name, "kill_points": len(moments), "equal_after_rerun": len(moments),
                      "working_s": round(working_s, 2),
                      "moments_s": [round(m, 2) for m in sorted(moments)], **more}))


def test_demos_killed_anywhere_then_rerun_equal_an_uninterrupted_run(tmp_path):
    reference = tmp_path / "reference" / "reach-v3.zarr"
    working_s = _run(DEMOS, reference)
    rng, moments = np.random.default_rng(0), []
    out = tmp_path / "killed" / "reach-v3.zarr"
    for _ in range(KILLS):
        moments.append(_kill_then_rerun(DEMOS, out, working_s=working_s, rng=rng))
        _same_store(reference, out)
        _no_leftovers(out.parent)
    _report("demos", moments, working_s)


def test_tokens_killed_anywhere_then_rerun_equal_an_uninterrupted_run(synthetic_task, tmp_path):
    demos, _ = synthetic_task
    reference = tmp_path / "reference" / "reach-v3.zarr"
    working_s = _run(TOKENS, reference, demos)
    rng, moments = np.random.default_rng(1), []
    out = tmp_path / "killed" / "reach-v3.zarr"
    for _ in range(KILLS):
        moments.append(_kill_then_rerun(TOKENS, out, demos, working_s=working_s, rng=rng))
        _same_store(reference, out)
        _no_leftovers(out.parent)
    _report("tokens", moments, working_s)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["state_dict"]


def test_training_killed_anywhere_then_rerun_equals_an_uninterrupted_run(synthetic_task, tmp_path):
    demos, tokens = synthetic_task
    reference = tmp_path / "reference"
    working_s = _run(TRAIN, reference, demos, tokens)
    rng, moments = np.random.default_rng(2), []
    out = tmp_path / "killed"
    for _ in range(KILLS):
        moments.append(_kill_then_rerun(TRAIN, out, demos, tokens, working_s=working_s, rng=rng))
        for name in ["policy.pt", "snapshots/epoch_00004.pt", "snapshots/epoch_00008.pt", "snapshots/epoch_00012.pt"]:
            want, have = _weights(reference / name), _weights(out / name)
            for key, value in want.items():
                torch.testing.assert_close(have[key], value, rtol=0, atol=0, msg=f"{name}: {key}")
        _no_leftovers(out)
        _no_leftovers(out / "snapshots")
        # the next kill starts from a finished run: clear it so every kill lands in a real training
        for file in sorted(out.rglob("*"), reverse=True):
            file.unlink() if file.is_file() else file.rmdir()
    _report("train", moments, working_s)




# The eval stage (stages/eval.py, its MLflow run included) on tiny params: a state policy of one snapshot, 2
# protocol episodes of 10 steps recorded as GIFs, 1 demo seed and 1 check seed, one env. One server process
# imports the stage once; each run is a fork of it, made before anything ran there (one thread, no env, no
# database connection), so a kill point costs the stage's work, not its 7 s of imports. The MLflow store is
# made first, by a child (the pipeline's store exists before any stage runs). Per line of stdin,
# [argv, log, kill_at]: a child runs the stage's main with argv, its output to log, and gets SIGKILL kill_at
# seconds after its start unless it ended first (the server reaps it: no pid is killed twice); the line back
# says how it ended and how long it ran.
EVAL = """
import json, os, signal, sys, threading, time
from pathlib import Path
from tests.conftest import PROJECT_ROOT, load_script
from vggtdp.config import load_params
from vggtdp.tracking import ensure_experiment
import mlflow, mlflow.tracking
SCRIPT = str(PROJECT_ROOT / "stages" / "eval.py")
stage = load_script(Path(SCRIPT))
# what the stage would import on its first use (MLflow's store and git, the GIF writer, MuJoCo's renderer):
# imports only, nothing opened
import git, imageio.plugins.pillow, mlflow.store.tracking.sqlalchemy_store, PIL.GifImagePlugin
if os.environ.get("MUJOCO_GL") == "egl":
    import mujoco.egl


def child(argv, log, work):
    pid = os.fork()
    if pid == 0:
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        sys.argv = [SCRIPT, *argv]
        code = 3
        try:
            code = work()
        except BaseException:
            import traceback
            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    return pid


def wait(pid, kill_at):
    started, killed = time.perf_counter(), False
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if kill_at is not None and time.perf_counter() - started >= kill_at:
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
            killed = True
            break
        time.sleep(0.002)
    return {"rc": os.waitstatus_to_exitcode(status), "killed": killed, "working_s": time.perf_counter() - started}


def make_store():
    ensure_experiment(load_params(params).tracking)
    return 0


params = sys.argv[1]
made = wait(child([], params + ".mlflow-log", make_store), None)
assert made["rc"] == 0, Path(params + ".mlflow-log").read_text()
assert threading.active_count() == 1, threading.enumerate()
print("ready", flush=True)
for line in iter(sys.stdin.readline, ""):
    argv, log, kill_at = json.loads(line)
    print(json.dumps(wait(child(argv, log, lambda: stage.run(stage.main)), kill_at)), flush=True)
"""

TINY_EVAL = {"methods": {"state": {"feature_dim": 16}}, "viewpoint": {"task": "reach-v3", "method": "state"},
             "env": {"cameras": ["corner2"], "image_size": 28},
             "eval": {"n_episodes": 2, "max_steps": 10, "n_envs": 1, "demo_episodes": 1, "check_episodes": 1,
                      "diagnostics": False, "video_episodes": 2, "top_k": 1, "device": "cpu", "threads": 1}}
# what differs between two runs of the same evaluation: timings, the MLflow run, the code's commit
VOLATILE = {"env_steps_per_s", "rollout_wall_s", "mlflow_run", "commit"}


def _tiny_evaluation(root: Path) -> tuple[Path, Path, Path]:
    """(params file, demo store, models folder) of a 1-epoch state policy with one EMA snapshot, on tiny params."""
    import yaml

    from tests.conftest import write_synthetic_demos
    from tests.training.test_trainer import SMALL, _params
    from vggtdp import methods
    from vggtdp.config import to_dict
    from vggtdp.data.demo_store import open_demo_store
    from vggtdp.data.sequence import WindowDataset
    from vggtdp.policies.factory import build_policy
    from vggtdp.training.trainer import train_policy

    params = _params({**SMALL, **TINY_EVAL, "train": {**SMALL["train"], "epochs": 1, "seeds": [0]},
                      "tracking": {"uri": f"sqlite:///{root / 'mlflow.db'}"}})
    params_file = root / "params.yaml"
    params_file.write_text(yaml.safe_dump(to_dict(params)))
    demos = write_synthetic_demos(root / "demos" / "reach-v3.zarr")
    p = params.policy
    data = WindowDataset(open_demo_store(demos), methods.get("state").obs_keys, horizon=p.horizon,
                         n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps)
    torch.manual_seed(0)
    train_policy(build_policy("state", params, data), data, params.train, root / "models" / "seed_0", progress=False,
                 snapshot_epochs=[1], data_identity={"task": "reach-v3", "method": "state"})
    return params_file, demos, root / "models"


class _EvalServer:
    def __init__(self, root: Path, params: Path, demos: Path, models: Path):
        self.root, self.runs = root, 0
        self.inputs = ["--method", "state", "--task", "reach-v3", "--params", str(params), "--demos", str(demos),
                       "--models", str(models)]
        env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT), "OMP_NUM_THREADS": "1"}
        self.process = subprocess.Popen([sys.executable, "-c", EVAL, str(params)], cwd=root, env=env, text=True,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        ready = self.process.stdout.readline().strip()
        assert ready == "ready", ready + self.process.stderr.read()[-3000:]

    def run(self, out: Path, kill_at: float | None = None) -> dict:
        """The stage into `out` (details.json, metrics.json, videos/), killed after kill_at s if it runs so long."""
        self.runs += 1
        log = self.root / f"run_{self.runs:03d}.log"
        argv = [*self.inputs, "--details", str(out / "details.json"), "--metrics", str(out / "metrics.json"),
                "--videos", str(out / "videos")]
        self.process.stdin.write(json.dumps([argv, str(log), kill_at]) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        assert line, self.process.stderr.read()[-3000:]
        ended = {**json.loads(line), "log": log}
        if not ended["killed"]:
            assert ended["rc"] == 0, log.read_text()[-3000:]
        return ended

    def close(self) -> None:
        self.process.stdin.close()
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()
            raise


def _stable(record):
    """The record less what differs between two runs of the same evaluation (VOLATILE, at any depth)."""
    if isinstance(record, dict):
        return {k: _stable(v) for k, v in record.items() if k not in VOLATILE}
    if isinstance(record, list):
        return [_stable(v) for v in record]
    return record


def _evaluation(out: Path) -> tuple[dict, dict, dict[str, bytes]]:
    """(record less VOLATILE, headline figures, GIF name -> bytes) of an eval run's outputs."""
    return (_stable(json.loads((out / "details.json").read_text())), json.loads((out / "metrics.json").read_text()),
            {p.name: p.read_bytes() for p in sorted((out / "videos").iterdir())})


def _statuses(root: Path) -> list[str]:
    """The MLflow status of every run in the store, oldest first (a run killed before it started has none)."""
    with sqlite3.connect(root / "mlflow.db") as db:
        return [status for (status,) in db.execute("SELECT status FROM runs ORDER BY start_time, rowid")]


def _no_scratch(root: Path) -> None:
    """No half-written file, and no kept rollout once a run has written its outputs."""
    leftovers = [str(p.relative_to(root)) for p in root.rglob("*") if ".tmp-" in p.name or ".partial" in p.name]
    assert not leftovers, leftovers
    kept = [p.name for p in (root / ".cache" / "rollouts").glob("*")]
    assert not kept, f"rollouts left in the cache after a finished run: {kept}"


def test_evaluation_killed_anywhere_then_rerun_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # an earlier test's store, exported by MLflow
    params, demos, models = _tiny_evaluation(tmp_path)
    server = _EvalServer(tmp_path, params, demos, models)
    try:
        reference = tmp_path / "reference"
        working = [server.run(reference)["working_s"]]
        record, headline, gifs = _evaluation(reference)
        assert record["episodes"] == 2 and len(gifs) == 2, (record, sorted(gifs))
        rng, moments, missed, left = np.random.default_rng(3), [], 0, collections.Counter()
        finished_late = 0  # kills that landed after the stage's MLflow run had ended
        resumed = 0  # rollouts a rerun read from the cache instead of rolling them out again
        out = tmp_path / "killed"
        while len(moments) < EVAL_KILLS:
            moment = float(rng.uniform(0.0, working[-1]))  # within the latest whole run's working time
            point = f"kill point {len(moments) + missed} (seed 3) at {moment:.3f} s"
            before = _statuses(tmp_path)
            if not server.run(out, kill_at=moment)["killed"]:  # this run ended first: not a kill point
                missed += 1
                assert missed <= EVAL_KILLS, f"{missed} runs ended before their kill (working times {working})"
            else:
                moments.append(moment)
                left[len(list((out / "videos").glob("*.gif"))) if (out / "videos").is_dir() else "no folder"] += 1
                if _statuses(tmp_path)[len(before):] == ["FINISHED"]:  # killed after its MLflow run ended: only the exit was left
                    finished_late += 1
                    assert _evaluation(out) == (record, headline, gifs), f"{point}: FINISHED in MLflow, outputs incomplete"
            rerun = server.run(out)
            working.append(rerun["working_s"])
            resumed += rerun["log"].read_text().count(": resumed from ")
            have_record, have_headline, have_gifs = _evaluation(out)
            assert have_record == record, f"the rerun after {point}: the record differs"
            assert have_headline == headline, f"the rerun after {point}: the headline figures differ"
            assert sorted(have_gifs) == sorted(gifs), f"the rerun after {point}: other GIFs"
            assert have_gifs == gifs, f"the rerun after {point}: a GIF's frames differ"
            _no_scratch(tmp_path)
    finally:
        server.close()
    # every run that ended is FINISHED in MLflow; a killed one is KILLED (marked by the next run) or RUNNING
    statuses = sorted(_statuses(tmp_path))
    # the reference, each rerun, the runs that ended before their kill, the kills after a run had ended
    finished = 1 + (len(moments) + missed) + missed + finished_late
    assert statuses.count("FINISHED") == finished, statuses
    assert set(statuses) <= {"FINISHED", "KILLED", "RUNNING"}, statuses  # a run killed before it started has none
    _report("eval", moments, working[0], ended_before_kill=missed, killed_after_the_run_ended=finished_late,
            rollouts_resumed=resumed,
            whole_runs_s=[round(min(working), 2), round(max(working), 2)],
            gifs_left_by_the_kills={str(k): v for k, v in sorted(left.items(), key=str)})
