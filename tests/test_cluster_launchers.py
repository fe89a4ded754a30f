"""The cluster launchers are real: the Slurm script's body runs here with the SLURM_* variables a one-node job
would have (its per-node `srun` replaced by running the command here), starting a Ray head, a worker, an MLflow
server and the campaign's driver; the KubeRay manifest runs the project's campaign command on its image."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.conftest import PROJECT_ROOT
from tests.test_campaigns import PROFILE, _copy, _env


def _host_ip() -> str:
    """This machine's address on its network (Ray turns a loopback bootstrap address into it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect(("192.0.2.1", 9))  # no packet is sent: this picks the interface a route would use
        return s.getsockname()[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_the_slurm_script_runs_a_campaign_on_the_ray_cluster_it_starts(tmp_path):
    root = _copy(tmp_path / "project")
    (root / "campaigns" / "one.yaml").write_text(yaml.safe_dump({
        "profiles": {"tiny": PROFILE}, "cells": [{"profile": "tiny", "methods": ["state"], "tasks": ["reach-v3"]}],
        "results": "campaigns/one-results/{method}/{task}.json"}))
    env = {**_env(), "SLURM_JOB_NODELIST": "localhost", "SLURM_JOB_NUM_NODES": "1", "SLURM_CPUS_PER_TASK": "2",
           "SLURM_SUBMIT_DIR": str(root), "VGGTDP_SRUN": "env", "VGGTDP_SRUN_ARGS": " ", "VGGTDP_HEAD_IP": _host_ip(),
           "VGGTDP_VENV": str(Path(sys.executable).parent.parent), "VGGTDP_RAY_PORT": str(_free_port()),
           "VGGTDP_MLFLOW_PORT": str(_free_port())}
    done = subprocess.run(["bash", "scripts/cluster/slurm.sbatch", "campaigns/one.yaml"], cwd=root, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert f"head localhost ({env['VGGTDP_HEAD_IP']}), 1 nodes of 2 CPUs and 0 GPUs" in done.stdout
    record = json.loads((root / "campaigns" / "one-results" / "state" / "reach-v3.json").read_text())
    assert record["episodes"] == 2
    assert record["episode_table"], "the eval run's table, read back from the MLflow server the script started"
    done_stages = [line for line in done.stdout.splitlines() if " done on " in line]
    assert {line.split()[2] for line in done_stages} == {"demos.tiny.reach-v3", "train.tiny.state.reach-v3",
                                                         "eval.tiny.state.reach-v3", "cell.tiny.state.reach-v3"}


def test_the_kuberay_job_runs_the_campaign_command_on_the_projects_image():
    job = yaml.safe_load((PROJECT_ROOT / "scripts" / "cluster" / "rayjob.yaml").read_text())
    assert job["apiVersion"] == "ray.io/v1" and job["kind"] == "RayJob"
    assert job["spec"]["entrypoint"].startswith("python scripts/campaign.py run campaigns/")
    spec = job["spec"]["rayClusterSpec"]
    assert spec["rayVersion"] == subprocess.run([sys.executable, "-c", "import ray; print(ray.__version__)"],
                                                capture_output=True, text=True, check=True).stdout.strip()
    assert spec["headGroupSpec"]["rayStartParams"]["num-cpus"] == "0"  # the head runs the driver only
    pods = [spec["headGroupSpec"]["template"]["spec"]] + [g["template"]["spec"] for g in spec["workerGroupSpecs"]]
    folders = {c["workingDir"] for pod in pods for c in pod["containers"]}
    mounts = {m["mountPath"] for pod in pods for c in pod["containers"] for m in c["volumeMounts"]}
    assert len(folders) == 1 and folders == mounts  # every pod sees the project at the same path
    assert any(g["rayStartParams"].get("num-gpus") == "1" for g in spec["workerGroupSpecs"])
