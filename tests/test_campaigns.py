"""A campaign is a DVC pipeline (vggtdp/campaigns.py): declared in one file, its stages are the main pipeline's
own for each cell, `dvc repro` runs it on one machine and Ray on a cluster (vggtdp/cluster.py), and a finished
cell is recomputed only when DVC says it is stale. The tiny campaign here: 2 tasks x 2 methods."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
import zarr

from tests.conftest import PROJECT_ROOT
from tests.test_pipeline import TINY, _merged
from vggtdp.campaigns import CampaignError, in_order, load_campaign, plan_from_status, stages
from vggtdp.records import VOLATILE, stable
from vggtdp.policies.diffusion import load_policy

TASKS = ["reach-v3", "button-press-topdown-v3"]
CAMPAIGN = "campaigns/tiny.yaml"
PROFILE = "campaigns/tiny-params.yaml"
RESULTS = "campaigns/tiny-results/{method}/{task}.json"
# one CPU a stage, so two 1-CPU nodes run two stages at once; trainings long enough to be interrupted
TINY_CAMPAIGN = {"pipeline": {"token_methods": ["vggt_dp"], "demo_methods": ["state"]},
                 "viewpoint": {"method": "state"}, "demos": {"workers": 1}, "encoder": {"threads": 1},
                 "diagnose": {"threads": 1}, "train": {"threads": 1, "epochs": 6, "checkpoint_every": 1},
                 "eval": {"diagnostics": False, "n_envs": 1, "video_episodes": 1}}


def _profile() -> dict:
    params = yaml.safe_load((PROJECT_ROOT / "params.yaml").read_text())
    params["tasks"] = {}
    return _merged(_merged(params, {**TINY, "tasks": {t: {} for t in TASKS}}), TINY_CAMPAIGN)


def _copy(root: Path) -> Path:
    """A git copy of the project with the tiny campaign declared, as a user's clone would be."""
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=PROJECT_ROOT,
                            capture_output=True, text=True, check=True).stdout.split()
    for name in listed:
        if (PROJECT_ROOT / name).is_file() and not name.startswith("results/"):
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(PROJECT_ROOT / name, root / name)
    (root / PROFILE).parent.mkdir(parents=True, exist_ok=True)
    (root / PROFILE).write_text(yaml.safe_dump(_profile(), sort_keys=False))
    (root / CAMPAIGN).write_text(yaml.safe_dump({"profiles": {"tiny": PROFILE}, "cells": [{"profile": "tiny"}],
                                                 "results": RESULTS}, sort_keys=False))
    for args in (["git", "init", "-q"], ["git", "add", "-A"],
                 ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tiny campaign"]):
        subprocess.run(args, cwd=root, check=True, capture_output=True)
    return root


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    env["OMP_NUM_THREADS"] = "1"
    return env


def _campaign(root: Path, *args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "scripts/campaign.py", *args], cwd=root, env=_env(), capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


def _records(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): json.loads(p.read_text())
            for p in sorted((root / "campaigns" / "tiny-results").rglob("*.json"))}


def _tensors(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): load_policy(p).state_dict()
            for p in sorted((root / "campaigns" / "tiny" / "run").rglob("policy.pt"))}


def _arrays(root: Path) -> dict:
    out = {}
    for store in sorted((root / "campaigns" / "tiny" / "run").rglob("*.zarr")):
        group = zarr.open_group(store, mode="r")
        for name, array in group.arrays():
            out[f"{store.relative_to(root)}/{name}"] = np.asarray(array[...])
        for sub_name, sub in group.groups():
            for name, array in sub.arrays():
                out[f"{store.relative_to(root)}/{sub_name}/{name}"] = np.asarray(array[...])
    return out


def _stale(root: Path) -> str:
    return _campaign(root, "status", CAMPAIGN).stdout


# ---- the declaration and its stages ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def declared(tmp_path_factory):
    return _copy(tmp_path_factory.mktemp("declared"))


def test_a_cell_is_the_main_pipelines_stages_with_the_profile_and_its_own_work_folder(declared):
    campaign = load_campaign(CAMPAIGN, declared)
    assert len(campaign.cells) == 4  # 2 tasks x 2 methods
    made = stages(campaign)
    train = made["train.tiny.vggt_dp.reach-v3"]
    assert train["cmd"].startswith(f"scripts/stage.sh python stages/train.py --params {PROFILE} --method vggt_dp")
    assert "--tokens campaigns/tiny/run/tiny/data/tokens/reach-v3.zarr" in train["cmd"]
    assert "vggtdp/methods/vggt_dp" in train["deps"] and "models/pretrained/cpu-small-geometry.safetensors" in train["deps"]
    assert train["params"] == [{PROFILE: ["policy", "train", "methods.vggt_dp", "tasks.reach-v3", "eval.every_epochs",
                                          "eval.snapshots", "encoder", "augment"]}]
    evaluation = made["eval.tiny.state.reach-v3"]
    assert "--probe" not in evaluation["cmd"] and not any("data/probe" in d for d in evaluation["deps"])  # no diagnostics
    # the demos and tokens of a task are made once, whatever number of cells read them
    assert sorted(n for n in made if n.startswith(("demos.", "tokens."))) == [
        "demos.tiny.button-press-topdown-v3", "demos.tiny.reach-v3",
        "tokens.tiny.button-press-topdown-v3", "tokens.tiny.reach-v3"]
    assert made["cell.tiny.state.reach-v3"]["outs"] == [{"campaigns/tiny-results/state/reach-v3.json": {"cache": False}}]


def test_a_campaign_naming_what_is_not_there_is_refused(declared):
    bad = declared / "campaigns" / "bad.yaml"
    for cells, message in (([{"profile": "nope"}], r"cells\[0\].profile 'nope' is not under profiles \['tiny'\]"),
                           ([{"profile": "tiny", "tasks": ["soccer-v3"]}], r"task soccer-v3 is not under"),
                           ([{"profile": "tiny", "methods": ["dp"]}], r"method dp does not run in")):
        bad.write_text(yaml.safe_dump({"profiles": {"tiny": PROFILE}, "cells": cells, "results": RESULTS}))
        with pytest.raises(CampaignError, match=message):
            load_campaign(bad, declared)
    bad.write_text(f"profiles: {{off: {PROFILE}}}\ncells: [{{profile: off}}]\nresults: {RESULTS}\n")
    with pytest.raises(CampaignError, match=r"profile names \[False\] are not names: YAML reads off"):
        load_campaign(bad, declared)


def test_an_evaluation_of_another_profiles_policies_trains_nothing(declared):
    profile = yaml.safe_load((declared / PROFILE).read_text())
    profile["eval"]["n_action_steps"] = 2
    (declared / "campaigns" / "replan.yaml").write_text(yaml.safe_dump(profile, sort_keys=False))
    spec = declared / "campaigns" / "two.yaml"
    spec.write_text(yaml.safe_dump({"profiles": {"tiny": PROFILE, "replan": "campaigns/replan.yaml"},
                                    "cells": [{"profile": "tiny", "methods": ["state"]},
                                              {"profile": "replan", "methods": ["state"], "models_from": "tiny"}],
                                    "results": "campaigns/two/{profile}/{method}/{task}.json"}))
    made = stages(load_campaign(spec, declared))
    assert not any(n.startswith("train.replan") or n.startswith("demos.replan") for n in made)
    assert "--models campaigns/two/run/tiny/models/state/reach-v3" in made["eval.replan.state.reach-v3"]["cmd"]


def test_a_viewpoint_cell_scores_its_own_method_and_task_under_camera_changes(declared):
    spec = declared / "campaigns" / "views.yaml"
    spec.write_text(yaml.safe_dump({"profiles": {"tiny": PROFILE},
                                    "cells": [{"profile": "tiny", "methods": ["state"], "viewpoint": True},
                                              {"profile": "tiny", "methods": ["vggt_dp"]}],
                                    "results": "campaigns/views/{profile}/{method}/{task}.json"}))
    made = stages(load_campaign(spec, declared))
    assert sorted(n for n in made if n.startswith("viewpoint.")) == [
        "viewpoint.tiny.state.button-press-topdown-v3", "viewpoint.tiny.state.reach-v3"]
    view = made["viewpoint.tiny.state.reach-v3"]
    work = "campaigns/views/run/tiny"
    assert f"--params {PROFILE} --method state --task reach-v3" in view["cmd"]
    assert f"--evaluation {work}/details/eval/state/reach-v3.json" in view["cmd"]
    assert f"--details {work}/details/viewpoint/state/reach-v3.json" in view["cmd"]  # one curve per cell
    assert "vggtdp/methods/state" in view["deps"] and f"{work}/models/state/reach-v3" in view["deps"]
    record = made["cell.tiny.state.reach-v3"]
    assert f"--viewpoint {work}/details/viewpoint/state/reach-v3.json" in record["cmd"]
    assert f"{work}/details/viewpoint/state/reach-v3.json" in record["deps"]
    assert "--viewpoint" not in made["cell.tiny.vggt_dp.reach-v3"]["cmd"]


# ---- what runs ------------------------------------------------------------------------------------------------

# demos -> tokens -> VGGT-DP's train -> eval -> cell; demos -> the state policy's train -> eval -> cell
GRAPH = {"demos": set(), "tokens": {"demos"}, "train.vggt_dp": {"demos", "tokens"}, "eval.vggt_dp": {"train.vggt_dp"},
         "cell.vggt_dp": {"eval.vggt_dp"}, "train.state": {"demos"}, "eval.state": {"train.state"},
         "cell.state": {"eval.state"}}
ABSENT = {"changed outs": {"run/out": "not in cache"}}


def test_a_clone_without_the_dvc_cache_has_nothing_to_run():
    report = {f"dvc.yaml:{name}": [ABSENT] for name in GRAPH if not name.startswith("cell")}
    report.update({f"dvc.yaml:{name}": [{"changed deps": {"run/details.json": "deleted"}}] for name in GRAPH
                   if name.startswith("cell")})
    assert plan_from_status(report, GRAPH) == (set(), set())


def test_a_changed_stage_runs_with_what_follows_and_brings_back_the_absent_outputs_it_reads_and_nothing_else():
    report = {f"dvc.yaml:{name}": [ABSENT] for name in GRAPH}
    report["dvc.yaml:train.vggt_dp"] = [{"changed deps": {"params.yaml": {"methods.vggt_dp.prune_ratio": 0.25}}},
                                        ABSENT]
    runs, restore = plan_from_status(report, GRAPH)
    assert runs == {"train.vggt_dp", "eval.vggt_dp", "cell.vggt_dp"}
    assert restore == {"demos", "tokens"}  # the state policy's stages read the restored demos and stay done


def test_stages_are_brought_back_after_the_stages_whose_outputs_they_read():
    order = in_order(GRAPH, {"train.vggt_dp", "tokens", "demos", "train.state"})
    assert sorted(order) == ["demos", "tokens", "train.state", "train.vggt_dp"]
    assert order.index("demos") < order.index("tokens") < order.index("train.vggt_dp")
    assert order.index("demos") < order.index("train.state")


# ---- running it -----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The campaign by `dvc repro` on this machine, and how long it took."""
    root = _copy(tmp_path_factory.mktemp("serial"))
    started = time.monotonic()
    _campaign(root, "run", CAMPAIGN)
    return root, time.monotonic() - started


@pytest.mark.slow
def test_dvc_repro_runs_every_cell_and_a_rerun_recomputes_nothing(serial):
    root, _ = serial
    records = _records(root)
    assert sorted(records) == sorted(f"campaigns/tiny-results/{m}/{t}.json" for m in ("state", "vggt_dp") for t in TASKS)
    assert all(r["episodes"] == 2 and r["profile"] == PROFILE for r in records.values())
    assert "stale" not in _stale(root)
    again = _campaign(root, "run", CAMPAIGN)
    assert "Running stage" not in again.stdout + again.stderr


@pytest.mark.slow
def test_a_viewpoint_cell_runs_and_its_record_keeps_both_curves(serial):
    root, _ = serial
    (root / "campaigns" / "views.yaml").write_text(yaml.safe_dump(
        {"profiles": {"tiny": PROFILE}, "cells": [{"profile": "tiny", "methods": ["state"], "tasks": ["reach-v3"],
                                                   "viewpoint": True}],
         "results": "campaigns/views-results/{method}/{task}.json"}))
    _campaign(root, "run", "campaigns/views.yaml")
    record = json.loads((root / "campaigns" / "views-results" / "state" / "reach-v3.json").read_text())
    assert record["viewpoint"]["method"] == "state" and record["viewpoint"]["task"] == "reach-v3"
    assert [(c["mode"], c["degrees"]) for c in record["viewpoint"]["curve"]] == [("noise", 0), ("noise", 10),
                                                                                ("offset", 10)]


@pytest.mark.slow
def test_a_params_change_makes_exactly_the_cells_it_reaches_stale(serial, tmp_path):
    root, _ = serial
    profile = yaml.safe_load((root / PROFILE).read_text())
    before = (root / PROFILE).read_text()
    profile["methods"]["vggt_dp"]["prune_ratio"] = 0.25
    (root / PROFILE).write_text(yaml.safe_dump(profile, sort_keys=False))
    try:
        status = _stale(root)
    finally:
        (root / PROFILE).write_text(before)
    lines = [line.split() for line in status.splitlines() if line.startswith(("stale", "done"))]
    assert {(m, t) for state, _, m, t, _ in lines if state == "stale"} == {("vggt_dp", t) for t in TASKS}


@pytest.mark.slow
def test_in_a_clone_without_the_dvc_cache_a_params_change_reruns_its_cells_and_brings_back_what_they_read(
        serial, tmp_path):
    """Another machine's clone: the lock and the records, none of the stores or models. A VGGT-DP param changes;
    its cell runs after its demos and tokens come back, and the state policy's cells, which read the same demos,
    stay done (the demos come back bit for bit, so DVC agrees)."""
    serial_root, _ = serial
    root = tmp_path / "clone"
    shutil.copytree(serial_root, root, ignore=lambda folder, names: [
        n for n in names if (Path(folder) / n) in (serial_root / "campaigns/tiny/run", serial_root / ".dvc/cache")])
    profile = yaml.safe_load((root / PROFILE).read_text())
    profile["methods"]["vggt_dp"]["prune_ratio"] = 0.25
    (root / PROFILE).write_text(yaml.safe_dump(profile, sort_keys=False))

    def stale_cells() -> set:
        return {tuple(line.split()[2:4]) for line in _stale(root).splitlines() if line.startswith("stale")}

    assert stale_cells() == {("vggt_dp", t) for t in TASKS}
    ran = _campaign(root, "run", CAMPAIGN, "--cells", "tiny:vggt_dp:reach-v3")
    out = ran.stdout + ran.stderr
    assert "restoring demos.tiny.reach-v3" in out and "restoring tokens.tiny.reach-v3" in out
    assert "Running stage 'campaigns/tiny/dvc.yaml:train.tiny.vggt_dp.reach-v3'" in out
    assert stale_cells() == {("vggt_dp", "button-press-topdown-v3")}


@pytest.mark.slow
def test_on_a_ray_cluster_with_a_node_lost_and_the_driver_killed_the_results_equal_the_serial_run(serial,
                                                                                               tmp_path_factory):
    """Two 1-CPU nodes (and a head with none): the node that runs the first training is removed after its first
    checkpoint; Ray runs that training again on the other node, which resumes from the checkpoint. The driver
    is SIGKILLed once a cell has landed; rerun, it recomputes nothing that finished. The records, policy
    tensors and stores equal the serial run's."""
    from ray.cluster_utils import Cluster

    serial_root, serial_s = serial
    root = _copy(tmp_path_factory.mktemp("ray"))
    # a raylet starved of CPU (the suite runs on every core) answers its health checks late, not never: wait
    # for it longer than Ray's default; a removed node's refused connection still fails at once
    health = {"health_check_timeout_ms": 60_000, "health_check_failure_threshold": 10}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False,
                                                           "node_ip_address": "127.0.0.1", "_system_config": health})
    nodes = [cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1") for _ in range(2)]
    cluster.wait_for_nodes()
    attempts = root / "campaigns" / "tiny" / ".ray-attempts"
    # the driver on loopback too (Ray would otherwise turn 127.0.0.1 into this machine's network address)
    env = {**_env(), "RAY_ADDRESS": cluster.address, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    driver_log = root / "driver.log"
    try:
        started = time.monotonic()
        driver = subprocess.Popen([sys.executable, "scripts/campaign.py", "run", CAMPAIGN, "--ray"], cwd=root,
                                  env=env, stdout=driver_log.open("w"), stderr=subprocess.STDOUT)
        # the first training's node goes once that training has written a checkpoint
        lost_stage = None
        deadline = time.monotonic() + 600
        while lost_stage is None and time.monotonic() < deadline and driver.poll() is None:
            for log in sorted(attempts.glob("train.*.log")) if attempts.is_dir() else []:
                _, method, task = log.stem.split(".")[1:]
                seed_dir = root / "campaigns/tiny/run/tiny/models" / method / task / "seed_0"
                if (seed_dir / "checkpoint.pt").exists() and not (seed_dir / "policy.pt").exists():
                    node_id = log.read_text().split()[0]
                    lost = next(n for n in nodes if n.node_id == node_id)
                    cluster.remove_node(lost)
                    nodes.remove(lost)
                    lost_stage = log.stem
                    break
            time.sleep(0.05)
        assert lost_stage is not None, ("no training was caught between its first checkpoint and its end:\n"
                                        + driver_log.read_text()[-3000:])
        # the driver is killed once a cell has landed and been recorded, then run again to the end
        def recorded() -> set:
            return {tuple(line.split()[2].split(".")[2:]) for line in driver_log.read_text().splitlines()
                    if line.startswith("campaign tiny: cell.") and " done on " in line}

        while driver.poll() is None and not recorded():
            time.sleep(0.1)
        driver.kill()
        driver.wait()
        landed = recorded()
        assert landed, "the driver ended before any cell landed:\n" + driver_log.read_text()[-3000:]
        first = subprocess.run([sys.executable, "scripts/campaign.py", "run", CAMPAIGN, "--ray"], cwd=root, env=env,
                               capture_output=True, text=True, timeout=900)
        assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
        ray_s = time.monotonic() - started
    finally:
        cluster.shutdown()
    rerun = {line.split()[2] for line in first.stdout.splitlines() if " done on " in line}
    assert not {f"{kind}.tiny.{m}.{t}" for m, t in landed for kind in ("train", "eval", "cell")} & rerun, rerun
    starts = (attempts / f"{lost_stage}.log").read_text().splitlines()
    assert len(starts) == 2, starts  # exactly one retry, on the other node
    method, task = lost_stage.split(".")[2:]
    train = _records(root)[f"campaigns/tiny-results/{method}/{task}.json"]["train"]
    assert train["seeds"]["0"]["resumed_from_epoch"] > 0
    serial_records, ray_records = _records(serial_root), _records(root)
    drop = ("resumed_from_epoch",)  # the one thing a resumed run reports differently
    assert {k: stable(v, VOLATILE + drop) for k, v in ray_records.items()} == {
        k: stable(v, VOLATILE + drop) for k, v in serial_records.items()}
    serial_tensors, ray_tensors = _tensors(serial_root), _tensors(root)
    assert serial_tensors.keys() == ray_tensors.keys()
    for name, tensors in ray_tensors.items():
        assert all(torch.equal(tensors[k], serial_tensors[name][k]) for k in tensors), name
    serial_arrays, ray_arrays = _arrays(serial_root), _arrays(root)
    assert serial_arrays.keys() == ray_arrays.keys()
    assert all(np.array_equal(ray_arrays[k], serial_arrays[k]) for k in ray_arrays)
    assert "stale" not in _stale(root)
    print(f"tiny campaign: serial dvc repro {serial_s:.0f} s; Ray on two 1-CPU nodes, one lost, driver killed once "
          f"{ray_s:.0f} s")

