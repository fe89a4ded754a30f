"""MLflow tracking: one run per stage execution, tagged with the git commit and the stage's input hashes.

The tracking URI is, in order: $MLFLOW_TRACKING_URI, `tracking.uri` in params.yaml, or an embedded
sqlite database `mlflow.db` in the project root (MLflow 3's file store is deprecated), also for the
experiments DVC's queue runs in temporary copies; runs of `dvc exp run` carry the experiment's name. Browse with
`mlflow ui --backend-store-uri sqlite:///mlflow.db` and open `ui_url(experiment id)`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterator

from vggtdp.config import TrackingConfig
from vggtdp.outputs import output_lock, pid_alive
from vggtdp.pipeline import code_deps

PROJECT_ROOT = Path(__file__).resolve().parent.parent


QUEUED_WORKSPACE = "/.dvc/tmp/exps/"  # DVC runs queued experiments in a copy of the repo under this

# The experiment's kind as MLflow 3 records it (the tag its UI's kind selector writes): model training, not a
# GenAI app. Which page MLflow 3.18's UI opens first follows its workflow switch instead (see ui_url).
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")


def project_root(path: Path) -> Path:
    """The repository a stage belongs to; for a queued DVC experiment (run in a temporary copy inside
    the repository's .dvc/tmp/exps/) the repository itself, so its runs land in the one MLflow store."""
    text = str(path.resolve())
    return Path(text.split(QUEUED_WORKSPACE)[0]) if QUEUED_WORKSPACE in text else path


def tracking_uri(cfg: TrackingConfig, root: Path | None = None) -> str:
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return os.environ["MLFLOW_TRACKING_URI"]
    if cfg.uri:
        return cfg.uri
    return f"sqlite:///{project_root(root or Path.cwd()) / 'mlflow.db'}"


def ensure_experiment(cfg: TrackingConfig, root: Path | None = None) -> str:
    """Point MLflow at the store and create the experiment if needed; returns its id.

    Called once up front by scripts/bootstrap.sh, so stages never race to create it.
    """
    import mlflow

    uri = tracking_uri(cfg, root)
    mlflow.set_tracking_uri(uri)
    # Two stages starting at once on a new sqlite store (a fresh clone, `dvc queue start -j 2`) would both
    # run MLflow's schema migration, and the second dies in it: the first to come creates it, the other waits.
    database = Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None
    with output_lock(database, "MLflow store", wait=True) if database else contextlib.nullcontext():
        experiment = mlflow.get_experiment_by_name(cfg.experiment)
        if experiment is None:
            return mlflow.create_experiment(cfg.experiment, tags=dict([EXPERIMENT_KIND]))
        if EXPERIMENT_KIND[0] not in experiment.tags:  # a store made before vggtdp set the kind
            mlflow.MlflowClient(uri).set_experiment_tag(experiment.experiment_id, *EXPERIMENT_KIND)
        return experiment.experiment_id


def ui_url(experiment_id: str, server: str = "http://127.0.0.1:5000", page: str = "runs") -> str:
    """A page of the experiment in `mlflow ui` (default: its runs; `runs/<run id>/artifacts`: a run's files).
    MLflow 3.18's UI takes its GenAI or model-training view from the sidebar's switch (kept in the browser,
    GenAI by default), not from the kind tag, and in the GenAI view opens an experiment on its overview;
    `workflowType=machine_learning` picks model training."""
    return f"{server}/#/experiments/{experiment_id}/{page}?workflowType=machine_learning"


def log_rows(rows: list[dict], artifact_file: str) -> None:
    """`rows` (keys may differ between rows: a missing one is empty) as an MLflow table in the active run:
    a JSON artifact that the UI shows as a table and `mlflow.load_table` reads back."""
    import mlflow

    columns = list(dict.fromkeys(key for row in rows for key in row))
    mlflow.log_table({column: [row.get(column) for row in rows] for column in columns}, artifact_file)


class TableNotFound(LookupError):
    """The store lacks the run or the run lacks the table."""


def load_rows(run_id: str, artifact_file: str, uri: str) -> dict:
    """The table `log_rows` wrote to run `run_id` of the store at `uri`, as MLflow keeps it: {"columns": [...],
    "data": [[...], ...]}, a list per row. Read from the artifact itself (not `mlflow.load_table`, which finds
    tables by a run tag); TableNotFound names the run and store when the store lacks either."""
    import mlflow
    from mlflow.exceptions import MlflowException

    try:
        path = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=artifact_file, tracking_uri=uri)
    except (MlflowException, OSError) as error:  # a run of another store, or one without the table
        raise TableNotFound(f"no {artifact_file} in run {run_id} of {uri}: {error}") from error
    return json.loads(Path(path).read_text())


def git_commit(root: Path) -> str:
    """HEAD, with "-dirty" when a tracked file differs from it; DVC's lock files do not count: `dvc repro` rewrites
    them as each stage of a run finishes, so every later stage would otherwise report a dirty tree."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude,glob)**/dvc.lock"], cwd=root, capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def hash_path(path: Path) -> str:
    """sha256 over file contents (directories: every file, in sorted order, with its relative name)."""
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for file in files:
        if "__pycache__" in file.parts:
            continue
        digest.update(str(file.relative_to(path) if path.is_dir() else file.name).encode())
        with file.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:16]


def flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """Nested params -> {'a.b.c': value} as MLflow params want."""
    if isinstance(data, dict):
        out = {}
        for key, value in data.items():
            out.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(data, list):
        return {prefix: json.dumps(data)}
    return {prefix: data}


@contextlib.contextmanager
def stage_run(stage: str, cfg: TrackingConfig, *, params: dict, inputs: list[str | Path],
              root: Path | None = None, tags: dict | None = None, script: str | Path | None = None,
              method: str | None = None) -> Iterator[Any]:
    """One MLflow run for one stage execution, tagged with the hash of each of `inputs` (data, params) and
    of the stage's code (`script`, default: the running one, the project modules it imports and the folder
    of the `method` it is for: the code deps dvc.yaml lists). A stage that raises ends its run FAILED; one
    stopped by a signal, KILLED."""
    import mlflow

    root = root or Path.cwd()
    script = Path(script or sys.argv[0]).resolve()
    if script.suffix == ".py" and script.is_relative_to(PROJECT_ROOT / "stages"):
        inputs = [*inputs, *code_deps(script, method)]
    experiment_id = ensure_experiment(cfg, root)
    run_tags = {"stage": stage, "git_commit": git_commit(root), **(tags or {})}
    if os.environ.get("DVC_EXP_NAME"):  # set by `dvc exp run` (queued or not): which experiment ran this
        run_tags["dvc_experiment"] = os.environ["DVC_EXP_NAME"]
    for path in inputs:
        path = Path(path)
        run_tags[f"input_hash.{path.as_posix()}"] = hash_path(root / path) if (root / path).exists() else "missing"
    run_tags |= {"pid": str(os.getpid()), "host": socket.gethostname()}
    _end_dead_runs(mlflow.tracking.MlflowClient(), experiment_id, stage)
    with _terminate_as_interrupt(), mlflow.start_run(experiment_id=experiment_id, run_name=stage,
                                                      tags=run_tags) as run:
        try:
            mlflow.log_params(flatten(params))
            yield run
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (a killed `dvc repro`, a container stop)
            mlflow.end_run("KILLED")
            raise


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt inside the block, so the run is ended (not left RUNNING)."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _end_dead_runs(client, experiment_id: str, stage: str) -> None:
    """Runs of `stage` still RUNNING whose process on this host is gone (kill -9, a power cut) become KILLED."""
    host = socket.gethostname()
    for run in client.search_runs([experiment_id], f"tags.stage = '{stage}' and attributes.status = 'RUNNING'"):
        pid = run.data.tags.get("pid")
        if run.data.tags.get("host") == host and pid and not pid_alive(int(pid)):
            client.set_terminated(run.info.run_id, "KILLED")


if __name__ == "__main__":  # `python -m vggtdp.tracking`: create the experiment up front
    from vggtdp.config import load_params

    cfg = load_params(PROJECT_ROOT / "params.yaml").tracking
    experiment_id = ensure_experiment(cfg, PROJECT_ROOT)
    print(f"MLflow experiment {cfg.experiment!r} (id {experiment_id}) at {tracking_uri(cfg, PROJECT_ROOT)}; "
          f"its runs in `mlflow ui`: {ui_url(experiment_id)}")
