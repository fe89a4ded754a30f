"""MLflow tracking: one run per stage execution, tagged with the git commit and the stage's input hashes.

The tracking URI is, in order: $MLFLOW_TRACKING_URI, `tracking.uri` in params.yaml, or an embedded
sqlite database `mlflow.db` in the project root (MLflow 3's file store is deprecated), also for the
experiments DVC's queue runs in temporary copies; runs of `dvc exp run` carry the experiment's name. Browse with
`mlflow ui --backend-store-uri sqlite:///mlflow.db`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any, Iterator

from vggtdp.config import TrackingConfig

PROJECT_ROOT = Path(__file__).resolve().parent.parent


QUEUED_WORKSPACE = "/.dvc/tmp/exps/"  # DVC runs queued experiments in a copy of the repo under this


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

    mlflow.set_tracking_uri(tracking_uri(cfg, root))
    experiment = mlflow.get_experiment_by_name(cfg.experiment)
    if experiment is not None:
        return experiment.experiment_id
    return mlflow.create_experiment(cfg.experiment)


def git_commit(root: Path) -> str:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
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
              root: Path | None = None, tags: dict | None = None) -> Iterator[Any]:
    """One MLflow run for one stage execution. A stage that raises ends its run as FAILED."""
    import mlflow

    root = root or Path.cwd()
    experiment_id = ensure_experiment(cfg, root)
    run_tags = {"stage": stage, "git_commit": git_commit(root), **(tags or {})}
    if os.environ.get("DVC_EXP_NAME"):  # set by `dvc exp run` (queued or not): which experiment ran this
        run_tags["dvc_experiment"] = os.environ["DVC_EXP_NAME"]
    for path in inputs:
        path = Path(path)
        run_tags[f"input_hash.{path.as_posix()}"] = hash_path(root / path) if (root / path).exists() else "missing"
    with mlflow.start_run(experiment_id=experiment_id, run_name=stage, tags=run_tags) as run:
        mlflow.log_params(flatten(params))
        yield run


if __name__ == "__main__":  # `python -m vggtdp.tracking`: create the experiment up front
    from vggtdp.config import load_params

    cfg = load_params(PROJECT_ROOT / "params.yaml").tracking
    print(f"MLflow experiment {cfg.experiment!r} (id {ensure_experiment(cfg, PROJECT_ROOT)}) "
          f"at {tracking_uri(cfg, PROJECT_ROOT)}")
