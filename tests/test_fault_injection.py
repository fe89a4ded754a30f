"""kill -9 at random points of the demos, tokens and training writers, then rerun: the outputs must equal
an uninterrupted run's, every time. Each writer runs in a child process that prints "ready" once its
imports are done; it is killed at a random moment of its measured working time (seeded, so a failure
can be replayed), then the same job runs again to the end and its output is compared.

Marked `faults`: 8 kill points per writer, about 8 minutes in all on a 2-core AVX2 EPYC (24 with the 20 it
once had, a quarter of CI's time); `VGGTDP_FAULT_KILLS=20 pytest -m faults` repeats the old run, `-m "not faults"`
leaves it out.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import PROJECT_ROOT

KILLS = int(os.environ.get("VGGTDP_FAULT_KILLS", "8"))  # kill points per writer (seeded)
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


def _report(name: str, moments: list[float], working_s: float) -> None:
    # the counts go to the log (and the note): kill points tried and how many ended equal
    print(json.dumps({"writer": name, "kill_points": len(moments), "equal_after_rerun": len(moments),
                      "working_s": round(working_s, 2),
                      "moments_s": [round(m, 2) for m in sorted(moments)]}))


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
