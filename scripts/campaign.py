"""Campaigns (vggtdp/campaigns.py): many cells of the main pipeline as one DVC pipeline, on one machine or on Ray.

    .venv/bin/python scripts/campaign.py write campaigns/ten-task.yaml     # campaigns/ten-task/dvc.yaml
    .venv/bin/python scripts/campaign.py status campaigns/ten-task.yaml    # which cells are stale, which done
    .venv/bin/python scripts/campaign.py run campaigns/ten-task.yaml --commit              # this machine
    .venv/bin/python scripts/campaign.py run campaigns/ten-task.yaml --ray [--address ...]  # a Ray cluster

`status` and `run` write the campaign's dvc.yaml for the command (and remove it after; its dvc.lock stays, so
the main pipeline's `dvc status` lists the main pipeline only), then `run` runs what DVC says is stale: on this
machine `dvc repro --allow-missing` cell by cell (a cell whose stores are only absent here, a fresh clone without
the DVC cache, is not rerun; absent stores that a rerun stage reads are made again first), on Ray one task per
stage (vggtdp/cluster.py). With --commit each finished cell's record is committed with the campaign's dvc.lock
as it lands, so a stop loses at most the cells in progress. The cells' own stage is stages/record.py.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.campaigns import (Campaign, in_order, load_campaign, needed_by, plan, read_by, stages, stale,  # noqa: E402
                              upstream, write_dvc_yaml)


def commit(paths: list[str], message: str) -> None:
    for _ in range(30):  # another git command may hold the index lock for a moment
        if subprocess.run(["git", "add", "--", *paths], cwd=ROOT, capture_output=True).returncode == 0 and \
                subprocess.run(["git", "commit", "-q", "-m", message, "--", *paths], cwd=ROOT,
                               capture_output=True).returncode == 0:
            return
        time.sleep(2)
    print(f"campaign: could not commit {paths}; they stay in the work tree", file=sys.stderr)


def _cell_stage(campaign: Campaign, stage: str) -> str | None:
    """The record a `cell.<profile>.<method>.<task>` stage writes, or None for another stage."""
    kind, *rest = stage.split(".")
    if kind != "cell":
        return None
    cell = next(c for c in campaign.cells if (c.profile, c.method, c.task) == tuple(rest))
    return campaign.record(cell)


@contextlib.contextmanager
def pipeline(campaign: Campaign):
    """The campaign's dvc.yaml, written from its declaration for the command and removed after it (the lock
    stays): while it is there, the main pipeline's `dvc status` and `dvc exp` would list its stages too."""
    path = write_dvc_yaml(campaign, ROOT)
    try:
        yield path
    finally:
        path.unlink(missing_ok=True)


def status(campaign: Campaign) -> int:
    todo = stale(campaign, ROOT)
    for cell in campaign.cells:
        name = f"cell.{cell.profile}.{cell.method}.{cell.task}"
        print(f"{'stale' if name in todo else 'done '}  {cell.profile}  {cell.method}  {cell.task}  "
              f"{campaign.record(cell)}")
    print(f"{len(todo)} of the campaign's stages to run ({campaign.dvc_yaml})")
    return 0


def selected(campaign: Campaign, cells: list[str] | None) -> list:
    """The campaign's cells named `profile:method:task` (all of them when none are named)."""
    if not cells:
        return campaign.cells
    named = {tuple(c.split(":")) for c in cells}
    unknown = named - {(c.profile, c.method, c.task) for c in campaign.cells}
    if unknown:
        sys.exit(f"campaign: {sorted(':'.join(c) for c in unknown)} are not cells of {campaign.file} "
                 f"(profile:method:task; `status` lists them)")
    return [c for c in campaign.cells if (c.profile, c.method, c.task) in named]


def restore(campaign: Campaign, names: list[str]) -> None:
    """Make these stages' absent outputs again (no DVC cache here), in order: `dvc repro --allow-missing` would
    skip them and the stage that reads them would find no file (treeverse/dvc#9818)."""
    for name in names:
        print(f"campaign: restoring {name} (its outputs are not here; a stage that runs reads them)", flush=True)
        subprocess.run([sys.executable, "-m", "dvc", "repro", "--single-item",
                        f"{campaign.dvc_yaml.as_posix()}:{name}"], cwd=ROOT, check=True)


def run_here(campaign: Campaign, commit_each: bool, cells: list[str] | None) -> int:
    graph = upstream(stages(campaign))
    runs, restorable = plan(campaign, ROOT)  # once (a `dvc status` of the whole campaign), not per cell
    for cell in selected(campaign, cells):
        stage = f"cell.{cell.profile}.{cell.method}.{cell.task}"
        target = f"{campaign.dvc_yaml.as_posix()}:{stage}"
        print(f"campaign: {target}", flush=True)
        needed = read_by(graph, runs & needed_by(graph, {stage}), restorable)
        restore(campaign, in_order(graph, needed))
        restorable -= needed  # made again: the next cell reads them as they are
        subprocess.run([sys.executable, "-m", "dvc", "repro", "--allow-missing", target], cwd=ROOT, check=True)
        if commit_each:
            commit([campaign.record(cell), (campaign.folder / "dvc.lock").as_posix()],
                   f"{campaign.name}: {cell.method} on {cell.task} ({cell.profile})")
    if cells:
        return 0  # the tables read every cell: `run` without --cells rebuilds them
    subprocess.run([sys.executable, "-m", "dvc", "repro", "--allow-missing", campaign.dvc_yaml.as_posix()], cwd=ROOT,
                   check=True)  # the tables
    if commit_each and campaign.tables:
        commit([o for t in campaign.tables for o in t["outs"]] + [(campaign.folder / "dvc.lock").as_posix()],
               f"{campaign.name}: tables")
    return 0


def run_ray(campaign: Campaign, address: str | None, commit_each: bool, cells: list[str] | None) -> int:
    from vggtdp.cluster import run_on_ray  # Ray is the optional extra vggtdp[cluster]

    def on_stage_done(stage: str) -> None:
        record = _cell_stage(campaign, stage)
        if commit_each and record:
            commit([record, (campaign.folder / "dvc.lock").as_posix()], f"{campaign.name}: {stage} (Ray)")

    only = [f"cell.{c.profile}.{c.method}.{c.task}" for c in selected(campaign, cells)] if cells else None
    run_on_ray(campaign, root=ROOT, address=address, on_stage_done=on_stage_done, only=only)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("write", "status", "run"):
        command = sub.add_parser(name)
        command.add_argument("campaign", help="the campaign file, campaigns/<name>.yaml")
        if name == "run":
            command.add_argument("--commit", action="store_true", help="commit each finished cell's record")
            command.add_argument("--ray", action="store_true", help="run the stages as Ray tasks")
            command.add_argument("--address", default=None, help="the Ray cluster (default: a local one, or $RAY_ADDRESS)")
            command.add_argument("--cells", nargs="+", help="only these cells, profile:method:task (and what they need)")
    args = parser.parse_args()
    campaign = load_campaign(args.campaign, ROOT)
    if args.command == "write":  # kept, for plain `dvc status` / `dvc repro` of it (delete it when done)
        print(f"wrote {write_dvc_yaml(campaign, ROOT)} ({len(campaign.cells)} cells)")
        return 0
    with pipeline(campaign):
        if args.command == "status":
            return status(campaign)
        if args.ray:
            return run_ray(campaign, args.address, args.commit, args.cells)
        return run_here(campaign, args.commit, args.cells)


if __name__ == "__main__":
    sys.exit(main())
