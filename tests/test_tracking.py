"""MLflow runs end with the stage: FINISHED, FAILED, or KILLED when the stage was stopped or died."""

import os
import signal
import subprocess
import sys

import mlflow

from vggtdp.config import TrackingConfig
from vggtdp.tracking import stage_run

STAGE = ("import sys, time\nfrom vggtdp.config import TrackingConfig\nfrom vggtdp.tracking import stage_run\n"
         "with stage_run('train@x', TrackingConfig(uri=sys.argv[1]), params={}, inputs=[]):\n"
         "    print('running', flush=True)\n    time.sleep(60)\n")


def _env():
    # mlflow.set_tracking_uri exports MLFLOW_TRACKING_URI, which would point the child at another test's store
    return {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}


def _statuses(uri):
    client = mlflow.tracking.MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("vggtdp")
    return [r.info.status for r in client.search_runs([experiment.experiment_id])]


def _start(uri, tmp_path):
    process = subprocess.Popen([sys.executable, "-c", STAGE, uri], cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                               text=True)
    assert process.stdout.readline().strip() == "running"
    return process


def test_a_terminated_stage_ends_its_run_as_killed(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    process = _start(uri, tmp_path)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) != 0
    assert _statuses(uri) == ["KILLED"]


def test_a_run_whose_process_died_is_ended_by_the_next_run_of_its_stage(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # an earlier test's store, exported by MLflow
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    process = _start(uri, tmp_path)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert _statuses(uri) == ["RUNNING"]
    with stage_run("train@x", TrackingConfig(uri=uri), params={}, inputs=[], root=tmp_path):
        pass
    assert sorted(_statuses(uri)) == ["FINISHED", "KILLED"]


def test_two_stages_starting_on_a_new_store_both_run(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    code = ("import sys\nfrom vggtdp.config import TrackingConfig\nfrom vggtdp.tracking import stage_run\n"
            "with stage_run(sys.argv[2], TrackingConfig(uri=sys.argv[1]), params={}, inputs=[]):\n    pass\n")
    processes = [subprocess.Popen([sys.executable, "-c", code, uri, f"stage{i}"], cwd=tmp_path, env=_env(),
                                  stderr=subprocess.PIPE, text=True) for i in range(2)]
    errors = [p.communicate(timeout=300)[1] for p in processes]
    assert [p.returncode for p in processes] == [0, 0], errors
    assert _statuses(uri) == ["FINISHED", "FINISHED"]
