"""MLflow runs end with the stage: FINISHED, FAILED, or KILLED when the stage was stopped or died; the experiment
is of the model-training kind; eval runs log their episodes as a table."""

import os
import signal
import subprocess
import sys

import mlflow
import pytest

from vggtdp.config import TrackingConfig
from vggtdp.evaluation.evaluate import episode_rows
from vggtdp.evaluation.rollout import EpisodeResult, RolloutSummary
from vggtdp.tracking import (EXPERIMENT_KIND, TableNotFound, ensure_experiment, git_commit, load_rows, log_rows,
                             stage_run)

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


def test_the_experiment_is_of_the_model_training_kind_also_one_made_before(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = mlflow.MlflowClient(uri)
    client.create_experiment("made-before")  # a store from before vggtdp set the kind
    for name in ("vggtdp", "made-before"):
        experiment_id = ensure_experiment(TrackingConfig(uri=uri, experiment=name), tmp_path)
        assert client.get_experiment(experiment_id).tags[EXPERIMENT_KIND[0]] == "custom_model_development"


def test_an_eval_runs_episodes_are_a_table_in_its_run(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)  # the experiment's artifacts go to ./mlruns
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    episodes = [EpisodeResult(1000, True, 40, 41, {"near_object": 1.0}), EpisodeResult(1001, False, None, 100)]
    summary = RolloutSummary(episodes, 0.5, 141, 1.0, 141.0, 20, 0)
    with stage_run("eval@x", TrackingConfig(uri=uri), params={}, inputs=[], root=tmp_path) as run:
        log_rows(episode_rows(summary, train_seed=0, epoch=10, seeds="protocol"), "episodes.json")
    table = mlflow.MlflowClient(uri).load_table(run.info.experiment_id, "episodes.json", run_ids=[run.info.run_id])
    assert list(table.columns) == ["train_seed", "epoch", "seeds", "seed", "success", "success_step", "length",
                                   "near_object"]
    assert table["seed"].tolist() == [1000, 1001] and table["success"].tolist() == [True, False]
    assert table["near_object"].isna().tolist() == [False, True]  # a measure the episode lacks is empty
    kept = load_rows(run.info.run_id, "episodes.json", uri)  # the same table, as the campaign keeps it with a cell
    assert kept["columns"] == list(table.columns) and [row[3] for row in kept["data"]] == [1000, 1001]
    with pytest.raises(TableNotFound, match="0" * 32):
        load_rows("0" * 32, "episodes.json", uri)


def test_the_commit_is_dirty_for_an_edited_file_but_not_for_the_lock_files_dvc_rewrites_during_a_run(tmp_path):
    (tmp_path / "campaigns" / "x").mkdir(parents=True)
    for name in ("dvc.lock", "campaigns/x/dvc.lock", "params.yaml"):
        (tmp_path / name).write_text("before\n")
    for args in (["init", "-q"], ["add", "-A"], ["-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "i"]):
        subprocess.run(["git", *args], cwd=tmp_path, check=True)
    head = git_commit(tmp_path)
    (tmp_path / "dvc.lock").write_text("after\n")
    (tmp_path / "campaigns" / "x" / "dvc.lock").write_text("after\n")
    assert git_commit(tmp_path) == head and len(head) == 40
    (tmp_path / "params.yaml").write_text("after\n")
    assert git_commit(tmp_path) == head + "-dirty"
