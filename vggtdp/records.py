"""A campaign cell's record: what git keeps of a finished cell (the `cell` stage, stages/record.py)."""

from __future__ import annotations

import json
from pathlib import Path

from vggtdp.config import Params, load_params
from vggtdp.machine import describe as describe_machine
from vggtdp.outputs import write_json
from vggtdp.tracking import TableNotFound, load_rows, tracking_uri

# what a run of a record keeps that no rerun repeats: wall times, speeds, hosts, run ids, the commit
VOLATILE = ("wall_s", "per_s", "mlflow_run", "machine", "commit", "host", "run_id", "samples_per_s", "cell_wall_s",
            "train_stage_wall_s", "rollout_wall_s", "parallel_seeds")


def cell_record(eval_details: Path, train_details: Path, profile: str, params: Params, root: Path,
                viewpoint: Path | None = None) -> dict:
    """One finished cell, as the campaign keeps it in git: the evaluation's record, the training's beside it (and
    the viewpoint stage's curves, when the cell runs it), the profile and machine, and every episode's row from the
    eval run's MLflow table (when the store has it)."""
    result = json.loads(Path(eval_details).read_text())
    result["train"] = json.loads(Path(train_details).read_text())
    if viewpoint is not None:
        result["viewpoint"] = json.loads(Path(viewpoint).read_text())
    result["profile"] = profile
    result["machine"] = describe_machine()
    try:
        result["episode_table"] = load_rows(result["mlflow_run"]["run_id"], "episodes.json",
                                            tracking_uri(params.tracking, root))
    except (TableNotFound, KeyError):  # the scores stand without it
        result["episode_table"] = None
    return result


def write_record(eval_details: Path, train_details: Path, profile: str, out: Path, root: Path | None = None,
                 viewpoint: Path | None = None) -> Path:
    """The cell stage: its record from the eval and train stages' records (run from the project root)."""
    root = root or Path.cwd()
    return write_json(out, cell_record(eval_details, train_details, profile, load_params(root / profile), root,
                                       viewpoint))


def stable(record, volatile: tuple[str, ...] = VOLATILE):
    """A record without what no rerun repeats (wall times, speeds, hosts, run ids): what two runs must agree on."""
    if isinstance(record, dict):
        return {k: stable(v, volatile) for k, v in record.items() if not any(s in k for s in volatile)}
    if isinstance(record, list):
        return [stable(v, volatile) for v in record]
    return record
