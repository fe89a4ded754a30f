"""One smoke run of the real pipeline (`dvc repro`) on tiny params, in a temporary git copy of the project."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.token_store import open_token_store
from vggtdp.policies.diffusion import load_policy

ROOT = Path(__file__).resolve().parent.parent
TASKS = ["reach-v3", "button-press-topdown-v3"]
TINY = {
    "tasks": {task: {} for task in TASKS},
    "viewpoint": {"task": "reach-v3"},
    "env": {"cameras": ["corner2"], "image_size": 28},
    "point_cloud": {"num_points": 32, "presample": 512},
    "demos": {"n_episodes": 1, "max_attempts": 5, "max_steps": 200, "stop_after_success": 5, "min_success_steps": 3},
    "encoder": {"image_size": 56, "batch_size": 16},
    "policy": {"horizon": 8, "n_obs_steps": 2, "n_action_steps": 4, "down_dims": [16, 32], "diffusion_step_embed_dim": 16},
    "methods": {"vggt_dp": {"width": 32, "layers": 1, "heads": 2, "condition_dim": 16, "proprio_dim": 16}},
    "train": {"epochs": 1, "batch_size": 16, "warmup_steps": 1},
    "bench": {"n_obs_steps": [1, 2], "batch_sizes": [1, 2], "warmup": 0, "repeats": 1, "threads": 1},
}


def _run(args, cwd, env):
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout + result.stderr


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A git + DVC copy of the project with tiny params, as a user's clone would be."""
    copy = tmp_path_factory.mktemp("pipeline") / "vggtdp"
    tracked = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    for name in tracked:
        if (ROOT / name).is_file():
            (copy / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, copy / name)
    (copy / "params.yaml").write_text(yaml.safe_dump(TINY))
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    for args in (["git", "init", "-q"], ["git", "add", "-A"],
                 ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tiny"]):
        _run(args, copy, env)
    return copy, env


def _mlflow_runs(copy: Path):
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{copy / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("vggtdp")
    return client.search_runs([experiment.experiment_id])


@pytest.mark.slow
def test_dvc_repro_writes_valid_stores_and_reruns_only_what_changed(project):
    copy, env = project
    out = _run(["dvc", "repro"], copy, env)
    for task in TASKS:
        assert f"demos@{task}" in out
        store = open_demo_store(copy / "data" / "demos" / f"{task}.zarr")
        assert store.n_episodes == 1
        tokens = open_token_store(copy / "data" / "tokens" / f"{task}.zarr", demos=store)
        assert tokens["tokens"].shape == (store.n_steps, 1, 1 + (56 // 14) ** 2, 768)
        assert tokens.attrs["weights"] == "random-seed-0"
    bench = json.loads((copy / "bench" / "latency.json").read_text())
    assert {(r["n_obs_steps"], r["batch_size"]) for r in bench["records"]} == {(1, 1), (1, 2), (2, 1), (2, 2)}
    assert (copy / "bench" / "latency.png").stat().st_size > 0
    for task in TASKS:
        policy = load_policy(copy / "models" / "vggt_dp" / task / "seed_0" / "policy.pt")
        assert policy.hparams["obs_encoder"]["kwargs"]["n_patch_tokens"] == (56 // 14) ** 2

    runs = _mlflow_runs(copy)
    stages = [f"{stage}@{t}" for t in TASKS for stage in ("demos", "tokens")] + ["bench"]
    stages += [f"train@vggt_dp-{t}" for t in TASKS]
    assert sorted(r.info.run_name for r in runs) == sorted(stages)
    for run in runs:
        assert run.info.status == "FINISHED"
        assert len(run.data.tags["git_commit"]) >= 40
        assert any(tag.startswith("input_hash.") for tag in run.data.tags)
    demo_run = next(r for r in runs if r.info.run_name == "demos@reach-v3")
    assert demo_run.data.metrics["episodes_kept"] == 1
    assert demo_run.data.params["demos.n_episodes"] == "1"
    token_run = next(r for r in runs if r.info.run_name == "tokens@reach-v3")
    assert token_run.data.metrics["frames_per_s"] > 0
    assert token_run.data.tags["encoder_weights"] == "random-seed-0"
    assert "up to date" in _run(["dvc", "status"], copy, env).lower()

    # the pruning ratio and the horizons are not encoder settings: training reruns, tokens and demos stay
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["methods"]["vggt_dp"]["prune_ratio"] = 0.25
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert "tokens@" not in status and "demos@" not in status and "train@vggt_dp-reach-v3" in status
    out = _run(["dvc", "repro"], copy, env)
    assert "Running stage 'train@vggt_dp-reach-v3'" in out
    assert "Stage 'tokens@reach-v3' didn't change, skipping" in out
    runs_so_far = len(stages) + len(TASKS)
    params["policy"]["horizon"] = 16
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert "tokens@" not in status and "demos@" not in status and "train@" in status
    params["policy"]["horizon"] = 8
    (copy / "params.yaml").write_text(yaml.safe_dump(params))

    _run(["git", "add", "-A"], copy, env)
    _run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first run"], copy, env)
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["tasks"]["reach-v3"] = {"stop_after_success": 7}
    (copy / "params.yaml").write_text(yaml.safe_dump(params))

    status = _run(["dvc", "status"], copy, env)
    assert "demos@reach-v3" in status and "demos@button-press-topdown-v3" not in status
    assert "tasks.reach-v3" in _run(["dvc", "params", "diff"], copy, env)
    out = _run(["dvc", "repro"], copy, env)
    assert "Stage 'demos@button-press-topdown-v3' didn't change, skipping" in out
    assert "Stage 'tokens@button-press-topdown-v3' didn't change, skipping" in out
    assert "Running stage 'demos@reach-v3'" in out and "Running stage 'tokens@reach-v3'" in out
    assert "Running stage 'train@vggt_dp-reach-v3'" in out
    assert "Stage 'train@vggt_dp-button-press-topdown-v3' didn't change, skipping" in out
    assert len(_mlflow_runs(copy)) == runs_so_far + 3

    # a different encoder setting always recomputes the tokens, and only them
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["encoder"]["layer"] = 0
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert "tokens@reach-v3" in status and "demos@" not in status
