"""Campaigns: many cells (a profile's method on one of its tasks) of the main pipeline as one DVC pipeline.

A campaign is declared in one file, campaigns/<name>.yaml:

    profiles: {ten-task: results/ten-task/params.yaml}      # name -> a complete params file
    cells:                                                  # each entry: a profile, its tasks and methods
      - {profile: ten-task}                                 # (default: all of the profile's, pipeline order)
      - {profile: replan_4, methods: [vggt_dp], models_from: paper}   # evaluate another profile's policies
    results: results/ten-task/cells/{method}/{task}.json    # where each finished cell's record is kept (git)
    tables:                                                 # commands that rebuild tables from the records
      - {cmd: python scripts/ten_task_table.py results/ten-task, outs: [results/ten-task/results.md, ...]}

`write` turns it into campaigns/<name>/dvc.yaml: the main pipeline's own stage definitions (dvc.yaml's
demos, tokens, goal_frames, probe, train and eval families, their commands, code deps and param keys) instantiated for
each cell with `--params <profile>`, their data under campaigns/<name>/run/<profile>/ and their params read
from the profile, then a `cell` stage per cell that writes its record and the table stages. So `dvc status`
there names the cells a code or params change made stale, `dvc repro` runs the campaign on one machine and
a finished cell is never recomputed unless DVC says it is stale. `run_on_ray` runs the same stages as Ray
tasks (vggtdp.cluster).
"""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from vggtdp import methods
from vggtdp.config import Params, load_params
from vggtdp.outputs import write_text_atomic
from vggtdp.pipeline import ROOT, code_deps

MAIN_DVC_YAML = ROOT / "dvc.yaml"
DVC = str(Path(sys.executable).with_name("dvc"))
# the top folders of the main pipeline's data; a campaign puts each cell's under its own work folder
DATA_ROOTS = ("data/", "models/", "details/", "metrics/", "videos/", "plots/", "bench/")
SHARED = ("models/pretrained/",)  # read, never written, by the cells: the encoder's shipped weights


class CampaignError(ValueError):
    """A campaign file that names what is not there (a profile, a task, a method)."""


@dataclass(frozen=True)
class Cell:
    profile: str
    method: str
    task: str
    models_from: str | None = None  # another profile whose trained policies this cell evaluates
    viewpoint: bool = False  # the cell also runs the viewpoint stage (its profile's `viewpoint` curves) on its policy

    @property
    def trains(self) -> str:
        return self.models_from or self.profile


@dataclass
class Campaign:
    name: str
    file: Path  # campaigns/<name>.yaml, relative to the project root
    profiles: dict[str, Path]
    cells: list[Cell]
    results: str  # a path pattern with {profile}, {method} and {task}
    tables: list[dict] = field(default_factory=list)
    params: dict[str, Params] = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.file.parent / self.name

    @property
    def dvc_yaml(self) -> Path:
        return self.folder / "dvc.yaml"

    def work(self, profile: str) -> str:
        return (self.folder / "run" / profile).as_posix()

    def record(self, cell: Cell) -> str:
        return self.results.format(profile=cell.profile, method=cell.method, task=cell.task)


def load_campaign(path: str | Path, root: Path = ROOT) -> Campaign:
    """Read and check a campaign file: every profile loads, every cell's task and method are the profile's."""
    file = Path(path)
    if file.is_absolute():  # the paths in it are the project root's
        if not file.resolve().is_relative_to(root.resolve()):
            raise CampaignError(f"{file}: a campaign file lives in the project ({root}), beside what it names")
        file = file.resolve().relative_to(root.resolve())
    data = yaml.safe_load((root / file).read_text()) or {}
    for key in ("profiles", "cells", "results"):
        if key not in data:
            raise CampaignError(f"{file}: `{key}` is missing (see vggtdp/campaigns.py for the layout)")
    odd = [name for name in data["profiles"] if not isinstance(name, str)]
    if odd:  # YAML 1.1 reads off/on/yes/no as booleans
        raise CampaignError(f"{file}: profile names {odd} are not names: YAML reads off, on, yes and no as booleans; "
                            f"quote them or rename them")
    profiles = {name: Path(p) for name, p in data["profiles"].items()}
    params = {}
    for name, profile in profiles.items():
        if not (root / profile).is_file():
            raise CampaignError(f"{file}: profile {name}'s params file {profile} is not there")
        params[name] = load_params(root / profile)
    cells: list[Cell] = []
    for i, entry in enumerate(data["cells"]):
        name = entry.get("profile")
        if name not in profiles:
            raise CampaignError(f"{file}: cells[{i}].profile {name!r} is not under profiles {sorted(profiles)}")
        p = params[name]
        tasks, run = entry.get("tasks") or list(p.tasks), entry.get("methods") or p.run_methods
        source = entry.get("models_from")
        if source is not None and source not in profiles:
            raise CampaignError(f"{file}: cells[{i}].models_from {source!r} is not under profiles {sorted(profiles)}")
        for task in tasks:
            if task not in p.tasks:
                raise CampaignError(f"{file}: cells[{i}] task {task} is not under {profiles[name]}'s tasks {sorted(p.tasks)}")
            for method in run:
                if method not in p.run_methods:
                    raise CampaignError(f"{file}: cells[{i}] method {method} does not run in {profiles[name]} "
                                        f"(pipeline: {p.run_methods})")
                cells.append(Cell(name, method, task, source, bool(entry.get("viewpoint", False))))
    if len(set(cells)) != len(cells):
        raise CampaignError(f"{file}: a cell is listed twice")
    return Campaign(data.get("name", file.stem), file, profiles, cells, data["results"], data.get("tables") or [],
                    params)


# ---- the campaign's DVC stages, from the main pipeline's ------------------------------------------------------

def _values(text: str, values: dict[str, str]) -> str:
    def value(match):
        if match.group(1) not in values:
            raise CampaignError(f"dvc.yaml's {match.group(0)} has no value in a campaign cell")
        return values[match.group(1)]

    return re.sub(r"\$\{([\w.]+)\}", value, text)


def _is_data(path: str) -> bool:
    return path.startswith(DATA_ROOTS) and not path.startswith(SHARED)


def _entries(entries, rewrite) -> list:
    """dvc.yaml's outs/metrics/plots list (a path, or {path: options}) with every path rewritten."""
    return [rewrite(e) if isinstance(e, str) else {rewrite(k): copy.deepcopy(v) for k, v in e.items()}
            for e in entries or []]


def instantiate(family: str, values: dict[str, str], profile: Path, work: str, drop: tuple[str, ...] = (),
                moved: dict[str, str] | None = None, main: dict | None = None) -> dict:
    """The main dvc.yaml's stage `family` for one cell: ${...} replaced by `values`, `--params profile` added, its
    params read from the profile, every data path under `work` (`moved`: paths read from another profile's work
    instead), and the options in `drop` (e.g. `--probe`) left out with their paths."""
    main = main or yaml.safe_load(MAIN_DVC_YAML.read_text())
    stage = copy.deepcopy(main["stages"][family])
    body = stage.get("do", stage)
    words = _values(" ".join(body["cmd"].split()), values).split()
    dropped = set()
    for option in drop:
        if option in words:
            i = words.index(option)
            dropped.add(words[i + 1])
            del words[i:i + 2]
    moved = moved or {}

    def rewrite(path: str) -> str:
        path = _values(path, values)
        return moved.get(path, f"{work}/{path}") if _is_data(path) else path

    script = next(i for i, w in enumerate(words) if w.startswith("stages/") and w.endswith(".py"))
    words = words[:script + 1] + ["--params", profile.as_posix()] + words[script + 1:]
    cmd = " ".join(rewrite(w) if _is_data(w) else w for w in words)
    deps = [rewrite(d) for d in body["deps"] if _values(d, values) not in dropped]
    out = {"cmd": cmd, "deps": deps,
           "params": [{profile.as_posix(): [_values(k, values) for k in body.get("params", [])]}]}
    for kind in ("outs", "metrics", "plots"):
        if body.get(kind):
            out[kind] = _entries(body[kind], rewrite)
    return out


def _family(method: str, kind: str) -> str:
    return f"{kind}_on_tokens" if methods.get(method).reads_tokens else kind


def stages(campaign: Campaign) -> dict[str, dict]:
    """Every stage of the campaign, in the order DVC may run them: per profile and task its demos (and tokens,
    probe where needed), per cell its training (shared by the cells that evaluate its policies), evaluation and
    record, then the tables."""
    main = yaml.safe_load(MAIN_DVC_YAML.read_text())
    out: dict[str, dict] = {}
    for cell in campaign.cells:
        p, work = campaign.params[cell.profile], campaign.work(cell.profile)
        source_work = campaign.work(cell.trains)
        profile = campaign.profiles[cell.profile]
        # a cell that evaluates another profile's policies reads that profile's demos, tokens and models
        moved = {} if cell.models_from is None else {
            f"{kind}/{cell.task}{suffix}": f"{source_work}/{kind}/{cell.task}{suffix}"
            for kind, suffix in (("data/demos", ".zarr"), ("data/tokens", ".zarr"))} | {
            f"models/{cell.method}/{cell.task}": f"{source_work}/models/{cell.method}/{cell.task}"}
        task_values = {"key": cell.task, "item.task": cell.task}
        needs = ["demos"] + (["tokens", "goal_frames"] if methods.get(cell.method).reads_tokens else []) + (
            ["probe"] if p.eval.diagnostics else [])
        source = campaign.profiles[cell.trains]
        for kind in needs:
            on = cell.trains if kind != "probe" else cell.profile
            out.setdefault(f"{kind}.{on}.{cell.task}", instantiate(
                kind, task_values, campaign.profiles[on], campaign.work(on), main=main))
        values = {**task_values, "item.method": cell.method}
        if cell.models_from is None:
            out[f"train.{cell.profile}.{cell.method}.{cell.task}"] = instantiate(
                _family(cell.method, "train"), values, source, work, main=main)
        drop = () if p.eval.diagnostics else ("--probe",)
        out[f"eval.{cell.profile}.{cell.method}.{cell.task}"] = instantiate(
            _family(cell.method, "eval"), values, profile, work, drop=drop, moved=moved, main=main)
        details = f"{work}/details"
        record = campaign.record(cell)
        curves = []  # the viewpoint stage's record, when the cell runs it
        if cell.viewpoint:
            curves = [f"{details}/viewpoint/{cell.method}/{cell.task}.json"]
            per_cell = {f"{kind}/viewpoint.json": f"{work}/{kind}/viewpoint/{cell.method}/{cell.task}.json"
                        for kind in ("details", "metrics", "plots")}
            out[f"viewpoint.{cell.profile}.{cell.method}.{cell.task}"] = instantiate(
                "viewpoint", {**values, "viewpoint.method": cell.method, "viewpoint.task": cell.task}, profile, work,
                moved={**moved, **per_cell}, main=main)
        out[f"cell.{cell.profile}.{cell.method}.{cell.task}"] = {
            "cmd": f"python stages/record.py --profile {profile.as_posix()} --eval {details}/eval/{cell.method}/"
                   f"{cell.task}.json --train {campaign.work(cell.trains)}/details/train/{cell.method}/{cell.task}.json "
                   + "".join(f"--viewpoint {c} " for c in curves) + f"--out {record}",
            # the record's own code only: an edit to the scheduler leaves every finished cell done
            "deps": [*code_deps("stages/record.py"),
                     f"{details}/eval/{cell.method}/{cell.task}.json",
                     f"{campaign.work(cell.trains)}/details/train/{cell.method}/{cell.task}.json", *curves],
            "outs": [{record: {"cache": False}}]}
    for i, table in enumerate(campaign.tables):
        out[f"table.{i}"] = {"cmd": table["cmd"],
                             "deps": sorted({campaign.record(c) for c in campaign.cells} | set(table.get("deps", []))),
                             "outs": [{o: {"cache": False}} for o in table["outs"]]}
    return out


def write_dvc_yaml(campaign: Campaign, root: Path = ROOT) -> Path:
    """campaigns/<name>/dvc.yaml (each stage runs from the project root: `wdir`), returned."""
    path = root / campaign.dvc_yaml
    wdir = Path(*[".."] * len(campaign.dvc_yaml.parent.parts)).as_posix()
    body = {"stages": {name: {**stage, "wdir": wdir} for name, stage in stages(campaign).items()}}
    header = (f"# Generated from {campaign.file.as_posix()} by `scripts/campaign.py write`: edit that file, not this one.\n"
              f"# Each stage runs from the project root (wdir); paths are relative to it.\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, header + yaml.safe_dump(body, sort_keys=False, width=120))
    # the cells' stores and models (DVC's cache keeps them) and the Ray driver's attempt logs: not git's
    (path.parent / ".gitignore").write_text("/run/\n/.ray-attempts/\n")
    return path


def dvc(root: Path, *args: str) -> str:
    """Run a DVC command in `root`; its output, or an error with its output."""
    done = subprocess.run([DVC, *args], cwd=root, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"dvc {' '.join(args)} failed in {root}:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    return done.stdout


def upstream(all_stages: dict[str, dict]) -> dict[str, set[str]]:
    """stage -> the stages whose outputs it reads (a dep equal to, or inside, another stage's output)."""
    outs = {name: [next(iter(o)) if isinstance(o, dict) else o for kind in ("outs", "metrics", "plots")
                   for o in stage.get(kind, [])] for name, stage in all_stages.items()}
    return {name: {other for other, paths in outs.items() if other != name and any(
        d == p or d.startswith(p.rstrip("/") + "/") for d in stage["deps"] for p in paths)}
        for name, stage in all_stages.items()}


def stale(campaign: Campaign, root: Path = ROOT) -> set[str]:
    """The stages to run: those `dvc status` says changed (deps, params or command) or never ran, what follows
    them, and the absent outputs they need (`restore` of plan())."""
    runs, restore = plan(campaign, root)
    return runs | restore


def plan(campaign: Campaign, root: Path = ROOT) -> tuple[set[str], set[str]]:
    """(runs, restore): the stages that changed or never ran and what follows them; and the stages whose outputs
    are only absent here (a clone without the DVC cache) that a stage which runs reads. An absent output is not a
    change: what follows a restored stage stays done, as DVC would find it."""
    report = json.loads(dvc(root, "status", "--json", campaign.dvc_yaml.as_posix()) or "{}")
    return plan_from_status(report, upstream(stages(campaign)))


def plan_from_status(report: dict, graph: dict[str, set[str]]) -> tuple[set[str], set[str]]:
    """plan() from `dvc status --json` (stage -> what changed) and the stage graph (stage -> stages it reads)."""
    changed, absent = set(), set()
    for key, entries in report.items():
        name = key.split(":")[-1]
        for entry in entries:
            if isinstance(entry, str):  # "changed command", "always changed", ...
                changed.add(name)
                continue
            for kind, paths in entry.items():
                if kind == "changed outs" and all(v in ("deleted", "not in cache") for v in paths.values()):
                    absent.add(name)
                elif kind == "changed deps" and all(v == "deleted" for v in paths.values()):
                    continue  # its inputs are absent here: stale only if what makes them is
                else:
                    changed.add(name)
    runs = downstream(graph, changed)
    return runs, read_by(graph, runs, absent - runs)


def read_by(graph: dict[str, set[str]], readers: set[str], among: set[str]) -> set[str]:
    """The stages of `among` whose outputs `readers` read, directly or through others of `among` (a restored
    stage reads its inputs too)."""
    found, grew = set(), True
    while grew:
        more = {up for name in readers | found for up in graph[name] if up in among} - found
        found, grew = found | more, bool(more)
    return found


def downstream(graph: dict[str, set[str]], names: set[str]) -> set[str]:
    """`names` and every stage that reads, directly or not, what one of them writes."""
    found, grew = set(names), True
    while grew:
        more = {name for name, ups in graph.items() if ups & found} - found
        found, grew = found | more, bool(more)
    return found


def needed_by(graph: dict[str, set[str]], names: set[str]) -> set[str]:
    """`names` and every stage whose outputs they read, directly or not."""
    found, grew = set(names), True
    while grew:
        more = set().union(*(graph[name] for name in found)) - found
        found, grew = found | more, bool(more)
    return found


def in_order(graph: dict[str, set[str]], names: set[str]) -> list[str]:
    """`names`, each after the stages among them that it reads."""
    ordered: list[str] = []
    while len(ordered) < len(names):
        left = names - set(ordered)
        ordered += sorted(n for n in left if not graph[n] & left)
    return ordered
