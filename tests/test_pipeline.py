"""One smoke run of the real pipeline (`dvc repro`) on tiny params, in a temporary git copy of the project."""

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from vggtdp.config import load_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.token_store import open_token_store
from vggtdp.encoders.vggt import file_sha256
from vggtdp.policies.diffusion import load_policy

ROOT = Path(__file__).resolve().parent.parent
CHECKPOINT = "models/pretrained/cpu-small-geometry.safetensors"
METHODS = ("vggt_dp", "dp", "dp3", "state")
TASKS = ["reach-v3", "button-press-topdown-v3"]
TINY = {
    "tasks": {task: {} for task in TASKS},
    "viewpoint": {"task": "reach-v3", "degrees": [0, 10], "offsets": [10], "n_episodes": 2},
    "env": {"cameras": ["corner2"], "image_size": 28},
    "point_cloud": {"num_points": 32, "presample": 512},
    "demos": {"n_episodes": 1, "max_attempts": 5, "max_steps": 200, "stop_after_success": 5, "min_success_steps": 3,
              "view_augment": {"copies": 1, "degrees": 10.0, "position": 0.05}},  # every method trains on the copies
    "encoder": {"image_size": 56, "batch_size": 16},
    "policy": {"horizon": 8, "n_obs_steps": 2, "n_action_steps": 4, "down_dims": [16, 32], "diffusion_step_embed_dim": 16},
    "methods": {"vggt_dp": {"width": 32, "layers": 1, "heads": 2, "condition_dim": 16, "proprio_dim": 16,
                            "goal_estimator": "frames"},  # fitted on the goal_frames stage's frames
                "dp": {"widths": [8, 16], "feature_dim": 16, "num_keypoints": 8},
                "dp3": {"out_dim": 16, "state_feature_dim": 16}, "state": {"feature_dim": 16}},
    "pipeline": {"token_methods": ["vggt_dp"], "demo_methods": ["dp", "dp3", "state"]},  # DP3 too, unlike the default
    "pretrain": {"tasks": ["reach-v3"], "cameras": ["corner", "corner2"], "views_per_scene": 2, "image_size": 56,
                 "episodes_per_task": 2, "heldout_episodes": 1, "frames_per_episode": 2, "max_episode_steps": 10,
                 "workers": 1, "steps": 4, "batch_size": 2, "warmup_steps": 1, "checkpoint_every": 2, "log_every": 2,
                 "baseline_steps": 2, "head_features": 8, "camera_hidden": 16,
                 "probe": {"cameras": ["corner2"], "train_episodes": 1, "test_episodes": 1, "max_steps": 8,
                           "frame_stride": 2}},
    "train": {"epochs": 1, "batch_size": 16, "warmup_steps": 1},
    "bench": {"n_obs_steps": [1, 2], "batch_sizes": [1, 2], "warmup": 0, "repeats": 1, "threads": 1},
    "eval": {"n_episodes": 2, "max_steps": 10, "every_epochs": 1, "n_envs": 2, "demo_episodes": 1, "check_episodes": 2,
             "video_episodes": 2},
    "diagnose": {"n_episodes": 8, "projector_steps": 2, "threads": 1},
    "goal_frames": {"episodes": 2, "frames_per_episode": 2, "random_steps": 3},
}


def _merged(base: dict, override: dict) -> dict:
    """The project's params with the tiny run's values on top (DVC templating needs every key)."""
    out = dict(base)
    for key, value in override.items():
        out[key] = _merged(base[key], value) if isinstance(value, dict) and isinstance(base.get(key), dict) else value
    return out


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
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["tasks"] = {}  # only the tiny run's tasks
    tiny = _merged(params, TINY)
    if os.environ.get("VGGTDP_SMOKE_DEVICE"):  # scripts/gpu_check.sh: the same run with every device on cuda
        for section in ("encoder", "train", "eval"):
            tiny[section]["device"] = os.environ["VGGTDP_SMOKE_DEVICE"]
    (copy / "params.yaml").write_text(yaml.safe_dump(tiny, sort_keys=False))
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


def _leaves(data: dict) -> list:
    """The values `dvc metrics show` prints (it leaves lists out)."""
    return [v for value in data.values() for v in (_leaves(value) if isinstance(value, dict) else
                                                    [] if isinstance(value, list) else [value])]


def _ran(out: str) -> set[str]:
    return set(re.findall(r"Running stage '([^']+)'", out))


@pytest.mark.slow
def test_dvc_repro_runs_the_pipeline_and_reruns_only_what_changed(project):
    copy, env = project
    out = _run(["dvc", "repro"], copy, env)
    stages = {f"{stage}@{t}" for t in TASKS for stage in ("demos", "tokens", "probe", "goal_frames")}
    stages |= {f"{stage}@{m}-{t}" for t in TASKS for stage in ("train", "eval") for m in METHODS if m != "vggt_dp"}
    stages |= {f"{stage}_on_tokens@vggt_dp-{t}" for t in TASKS for stage in ("train", "eval")}
    stages |= {"pretrain", "bench", "viewpoint", "report"}
    assert _ran(out) == stages
    for task in TASKS:
        store = open_demo_store(copy / "data" / "demos" / f"{task}.zarr")
        assert store.n_episodes == 1
        tokens = open_token_store(copy / "data" / "tokens" / f"{task}.zarr", demos=store)
        assert tokens["tokens"].shape == (store.n_steps, 1, 1 + (56 // 14) ** 2, 384)
        assert store.view_copies == 1 and tokens["tokens_views"].shape == (store.n_steps, 1, 1, 1 + (56 // 14) ** 2, 384)
        assert tokens.attrs["weights"] == "sha256:" + file_sha256(copy / CHECKPOINT)  # the pretrain stage's
        policy = load_policy(copy / "models" / "vggt_dp" / task / "seed_0" / "policy.pt")
        assert policy.hparams["obs_encoder"]["kwargs"]["n_patch_tokens"] == (56 // 14) ** 2
        for method in METHODS:
            evaluation = json.loads((copy / "details" / "eval" / method / f"{task}.json").read_text())
            assert 0 <= evaluation["success_mean"] <= 1 and evaluation["per_seed"]["0"]["k"] == 1
            assert evaluation["episodes"] == 2 and 0 <= evaluation["ci95"][0] <= evaluation["ci95"][1] <= 1
            assert evaluation["demo_seeds"]["episodes"] == 1 and evaluation["check_seeds"]["episodes"] == 2
            assert set(evaluation["diagnostics"]) == {"open_loop", "condition_probe"}
        # VGGT-DP's goal estimator: fitted on frames of episodes no demo, evaluation or diagnosis used
        goal_frames = json.loads((copy / "details" / "goal_frames" / f"{task}.json").read_text())
        assert goal_frames["frames"] == 4 and len(goal_frames["seeds"]) == 2
        tiny = load_params(copy / "params.yaml")
        evaluated = set(store["meta/episode_seeds"][:].tolist()) | set(tiny.eval.protocol_seeds) | set(
            range(tiny.eval.check_seed, tiny.eval.check_seed + tiny.eval.check_episodes)) | set(tiny.diagnose.seeds)
        assert not set(goal_frames["seeds"]) & evaluated
        goal_error = json.loads((copy / "details" / "eval" / "vggt_dp" / f"{task}.json").read_text())["goal_estimate_error"]
        assert goal_error["frames"] == 8 and goal_error["median_cm"] >= 0
        probe = json.loads((copy / "details" / "probe" / f"{task}.json").read_text())
        assert set(probe["ridge"]) == {"tokens", "random_tokens", "pixels"}
        assert set(probe["projector"]) == {"tokens_none", "tokens_center"}
    geometry = json.loads((copy / "details" / "pretrain.json").read_text())
    assert geometry["training"]["steps"] == 4 and geometry["data"]["scenes_heldout"] == 2
    for section in ("pretrained", "mean_baseline", "random_weights_trained_heads"):
        assert 0 <= geometry[section]["depth_delta1"] <= 1
    assert set(geometry["probe"]) >= {"pretrained", "random_weights", "raw_pixels"}
    assert (copy / "plots" / "pretrain_depth.png").stat().st_size > 0
    bench = json.loads((copy / "bench" / "latency.json").read_text())
    assert {(r["n_obs_steps"], r["batch_size"]) for r in bench["records"]} == {(1, 1), (1, 2), (2, 1), (2, 2)}
    viewpoint = json.loads((copy / "details" / "viewpoint.json").read_text())
    assert [(c["mode"], c["degrees"]) for c in viewpoint["curve"]] == [("noise", 0), ("noise", 10), ("offset", 10)]
    assert all(c["episodes"] == 2 and 0 <= c["successes"] <= 2 for c in viewpoint["curve"])
    report = (copy / "report" / "results.md").read_text()
    assert "reach-v3" in report and "42.0 ± 8.0" in report  # ours beside the paper's number
    assert "| DP (ours) | DP (paper) | DP3 (ours) | DP3 (paper) |" in report  # all three columns
    assert f"VGGT-DP [cpu-small, {Path(CHECKPOINT).name} (sha256:" in report  # the weights it used
    assert "Encoder geometry" in report and "Where the episode's information goes" in report
    assert "How far the failures got" in report and "../videos/vggt_dp/reach-v3/" in report  # videos linked
    gifs = sorted((copy / "videos" / "vggt_dp" / "reach-v3").glob("*.gif"))
    assert len(gifs) == 2 and all(g.stat().st_size > 0 for g in gifs)  # eval.video_episodes of the one snapshot
    phases = json.loads((copy / "details" / "eval" / "vggt_dp" / "reach-v3.json").read_text())["phases"]
    assert phases["best"]["all"]["episodes"] == 2 and "final_to_goal_cm" in phases["best"]["all"]
    assert "(n=2)" in report and "its demo seeds" in report  # every rate with its episodes
    eval_runs = re.findall(r"\]\(http://127\.0\.0\.1:5000/#/experiments/\d+/runs/([0-9a-f]{32})\?", report)
    assert len(eval_runs) == len(TASKS) * len(METHODS)  # each cell links its eval run
    assert json.loads((copy / "plots" / "learning_curves.json").read_text())[0]["step"] > 0
    for figure in ("success.png", "learning_curves.png", "viewpoint.png", "latency.png"):
        assert (copy / "report" / figure).stat().st_size > 0

    runs = _mlflow_runs(copy)
    assert {r.info.run_name for r in runs} == stages
    for run in runs:
        assert run.info.status == "FINISHED"
        assert len(run.data.tags["git_commit"]) >= 40
        assert any(tag.startswith("input_hash.") for tag in run.data.tags)
    demo_run = next(r for r in runs if r.info.run_name == "demos@reach-v3")
    assert demo_run.data.metrics["episodes_kept"] == 1 and demo_run.data.params["demos.n_episodes"] == "1"
    token_run = next(r for r in runs if r.info.run_name == "tokens@reach-v3")
    assert token_run.data.metrics["frames_per_s"] > 0 and token_run.data.tags["encoder_weights"].startswith("sha256:")
    import mlflow

    eval_run = next(r for r in runs if r.info.run_name == "eval_on_tokens@vggt_dp-reach-v3")
    assert eval_run.info.run_id in eval_runs
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{copy / 'mlflow.db'}")
    assert len(client.list_artifacts(eval_run.info.run_id, "videos")) == 2  # the rollout GIFs
    # a train run holds its policy and snapshots: one call loads the policy from the run
    train_run = next(r for r in runs if r.info.run_name == "train_on_tokens@vggt_dp-reach-v3")
    assert [a.path for a in client.list_artifacts(train_run.info.run_id, "seed0/snapshots")] == [
        "seed0/snapshots/epoch_00001.pt"]
    from_run = load_policy(f"runs:/{train_run.info.run_id}/seed0/policy.pt",
                           tracking_uri=f"sqlite:///{copy / 'mlflow.db'}")
    on_disk = load_policy(copy / "models" / "vggt_dp" / "reach-v3" / "seed_0" / "policy.pt")
    for key, value in on_disk.state_dict().items():
        assert torch.equal(from_run.state_dict()[key], value), key
    pretrain_run = next(r for r in runs if r.info.run_name == "pretrain")
    assert "pretrain/camera" in pretrain_run.data.metrics and "probe.pretrained.mean_r2" in pretrain_run.data.metrics
    assert "up to date" in _run(["dvc", "status"], copy, env).lower()
    # `dvc metrics show` is a table a person reads: the headline figures only (the default has these stages too)
    shown = json.loads(subprocess.run(["dvc", "metrics", "show", "--json"], cwd=copy, env=env, capture_output=True,
                                      text=True, check=True).stdout)
    values = [v for files in shown[""]["data"].values() for v in _leaves(files["data"])]
    assert len(values) <= 60, f"{len(values)} metrics values"

    # the pruning ratio is not an encoder setting: training reruns, tokens and demos do not
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["methods"]["vggt_dp"]["prune_ratio"] = 0.25
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    ran = _ran(_run(["dvc", "repro"], copy, env))
    assert {f"train_on_tokens@vggt_dp-{t}" for t in TASKS} <= ran
    assert not any(s.startswith(("tokens@", "demos@", "train@")) for s in ran)  # nor the other methods
    # nor are the horizons
    params["policy"]["horizon"] = 16
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert not re.search(r"^(tokens|demos)@", status, re.M) and re.search(r"^train(_on_tokens)?@", status, re.M)
    params["policy"]["horizon"] = 8
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    assert "up to date" in _run(["dvc", "status"], copy, env).lower()

    # one task's params are deps of that task's stages only: `dvc status` names the stages whose deps changed
    # (rerunning them would cost half the first `dvc repro`; that a rerun reaches the stages after them is
    # checked by the prune ratio's rerun above)
    _run(["git", "add", "-A"], copy, env)
    _run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first run"], copy, env)
    params["tasks"]["reach-v3"] = {"stop_after_success": 7}
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    assert "tasks.reach-v3" in _run(["dvc", "params", "diff"], copy, env)
    status = _run(["dvc", "status"], copy, env)
    for stage in ("demos@reach-v3", "train_on_tokens@vggt_dp-reach-v3", "train@dp-reach-v3", "train@state-reach-v3"):
        assert re.search(rf"^{re.escape(stage)}:", status, re.M), (stage, status)
    assert "button-press" not in status, status
    params["tasks"]["reach-v3"] = {}
    (copy / "params.yaml").write_text(yaml.safe_dump(params))

    # a different encoder setting always recomputes the tokens, and retrains only the methods that read them
    layer, params["encoder"]["layer"] = params["encoder"]["layer"], 0
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert re.search(r"^tokens@reach-v3", status, re.M) and "train_on_tokens@vggt_dp-reach-v3" in status
    assert not re.search(r"^demos@", status, re.M)
    assert not re.search(r"^(train|eval)@", status, re.M), status  # DP, DP3 and state stay up to date
    params["encoder"]["layer"] = layer

    # the viewpoint augmentation is the demos' (the rerun reaches tokens and training through their data deps);
    # how training draws the copies is training's alone
    params["demos"]["view_augment"]["degrees"] = 5.0
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert all(re.search(rf"^demos@{t}:", status, re.M) for t in TASKS), status
    assert not re.search(r"^(pretrain|bench|tokens@)", status, re.M), status
    params["demos"]["view_augment"]["degrees"] = 10.0
    params["train"]["view_draw"] = "frame"
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert re.search(r"^train@dp-reach-v3:", status, re.M) and not re.search(r"^(demos|tokens)@", status, re.M)
    params["train"]["view_draw"] = "window"
    (copy / "params.yaml").write_text(yaml.safe_dump(params))

    # the goal frames are the goal estimator's: the token methods' training reads them, nothing else does
    params["goal_frames"]["random_steps"] = 4
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    status = _run(["dvc", "status"], copy, env)
    assert all(re.search(rf"^goal_frames@{t}:", status, re.M) for t in TASKS), status
    assert not re.search(r"^(pretrain|bench|demos@|tokens@|probe@|train@)", status, re.M), status
    params["goal_frames"]["random_steps"] = 3
    (copy / "params.yaml").write_text(yaml.safe_dump(params))


@pytest.mark.slow
def test_outputs_pushed_to_a_remote_come_back_in_a_fresh_clone_with_nothing_to_rerun(project, tmp_path):
    """README "Sharing data and models": `dvc push` to a shared folder, then a new clone pulls the stores
    and models instead of recomputing them."""
    copy, env = project
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["encoder"]["layer"] = -1  # back to what the last `dvc repro` ran
    (copy / "params.yaml").write_text(yaml.safe_dump(params))
    assert "up to date" in _run(["dvc", "status"], copy, env).lower()
    remote = tmp_path / "remote"
    _run(["dvc", "remote", "add", "-d", "shared", str(remote)], copy, env)
    _run(["git", "add", "-A"], copy, env)
    _run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "results and remote"], copy, env)
    _run(["dvc", "push"], copy, env)
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(copy), str(clone)], tmp_path, env)
    _run(["dvc", "pull"], clone, env)
    assert (clone / "data" / "demos" / "reach-v3.zarr" / "zarr.json").exists()
    assert (clone / "models" / "vggt_dp" / "reach-v3" / "seed_0" / "policy.pt").exists()
    status = _run(["dvc", "status"], clone, env)
    assert "up to date" in status.lower(), status


def test_the_shipped_encoder_weights_are_what_the_pretrain_stage_would_make():
    """dvc.lock records the pretrain stage's code, params and output: if they still match, a fresh
    `dvc repro` starts from the weights in git instead of pretraining for 20 minutes. A change to the
    pretraining code or params fails here: rerun `dvc repro pretrain` (or, for a change that cannot
    alter the weights, `dvc commit pretrain`) and commit dvc.lock with the new outputs."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    out = _run(["dvc", "status", "pretrain"], ROOT, env)
    assert "up to date" in out.lower(), out


@pytest.mark.slow
def test_a_sweep_runs_as_queued_dvc_experiments_tracked_in_mlflow(project):
    """Two prune ratios as DVC's experiment queue, for one task's VGGT-DP cell (a stage as the target, as a
    user sweeping one cell would): both finish, `dvc exp show` has their metrics, and every stage they ran is
    an MLflow run in the project's store tagged with the experiment's name."""
    copy, env = project
    _run(["git", "checkout", "--", "params.yaml"], copy, env)  # the committed params of the first run
    for ratio in (0.1, 0.3):
        _run(["dvc", "exp", "run", "--queue", "-n", f"prune-{ratio}", "-S", f"methods.vggt_dp.prune_ratio={ratio}",
              "eval_on_tokens@vggt_dp-reach-v3"], copy, env)
    _run(["dvc", "queue", "start", "-j", "1"], copy, env)
    try:
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline:
            status = _run(["dvc", "queue", "status"], copy, env)
            if "Queued" not in status and "Running" not in status:
                break
            time.sleep(5)
    finally:  # a test stopped or timed out mid-sweep must not leave the queue's worker training in the background
        subprocess.run(["dvc", "queue", "stop", "--kill"], cwd=copy, env=env, capture_output=True, timeout=120)
    assert status.count("Success") == 2, status
    shown = subprocess.run(["dvc", "exp", "show", "--json"], cwd=copy, env=env, capture_output=True, text=True,
                           check=True).stdout
    experiments = {rev["name"]: rev for baseline in json.loads(shown) for exp in baseline.get("experiments") or []
                   for rev in exp["revs"] if rev.get("name")}
    assert set(experiments) == {"prune-0.1", "prune-0.3"}
    for name, exp in experiments.items():
        metrics = exp["data"]["metrics"]["metrics/eval/vggt_dp/reach-v3.json"]["data"]
        assert 0 <= metrics["success"] <= 1 and metrics["ci95"].endswith(" of 2")
        assert exp["data"]["params"]["params.yaml"]["data"]["methods"]["vggt_dp"]["prune_ratio"] == float(name[6:])
    tagged = {r.data.tags.get("dvc_experiment") for r in _mlflow_runs(copy) if r.data.tags.get("dvc_experiment")}
    assert tagged == {"prune-0.1", "prune-0.3"}

