"""A campaign's DVC stages as Ray tasks: the campaign on a cluster (or a local Ray, `ray.init()`).

The driver reads the stages of campaigns/<name>/dvc.yaml and what `dvc status` says is stale, then submits
each stale stage as one Ray task as soon as the stages it reads have finished, asking for the CPUs its profile
gives it (num_cpus: the stage's threads or processes) and a GPU where its device is CUDA. A task runs the
stage's own command in the project folder, which every node sees at the same path (a shared filesystem);
MLflow goes to $MLFLOW_TRACKING_URI (an `mlflow server` on a cluster: sqlite over a network filesystem is not
safe). The driver alone writes DVC and git state: after a stage finishes it records it (`dvc commit` of that
stage), so `dvc status` agrees with what ran. Faults: a node that dies takes its task's command with it (the
command dies with its parent), and Ray runs the task again on another node (`max_retries`, 3 by default);
training resumes from its checkpoint on the shared folder. A killed driver loses nothing that finished:
rerun it and the committed stages are up to date. The cells' record and table stages are light and run in
the driver itself.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Callable

import ray

from vggtdp.campaigns import Campaign, dvc, needed_by, stages, stale, upstream, write_dvc_yaml
from vggtdp.config import Params
from vggtdp.pipeline import ROOT
from vggtdp.runtime import die_with_parent

LIGHT = ("cell", "table")  # run in the driver: a few file reads and writes
ATTEMPTS = ".ray-attempts"  # per stage, one line per start: node, pid (under the campaign's folder)


def resources(name: str, params: Params) -> dict:
    """What the stage asks Ray for: its threads or processes (num_cpus), a GPU where its device is CUDA."""
    family = name.split(".")[0]
    cpus = {"demos": params.demos.workers, "tokens": params.encoder.threads, "goal_frames": params.encoder.threads,
            "probe": params.diagnose.threads,
            "train": params.train.threads, "eval": max(params.eval.n_envs, params.eval.threads)}.get(family, 1)
    device = {"tokens": params.encoder.device, "train": params.train.device, "eval": params.eval.device}.get(family, "cpu")
    return {"num_cpus": cpus, "num_gpus": 1 if device.startswith("cuda") else 0}


# what a stage's command takes from the driver's environment: its Python (PATH), its MLflow store, its runner
PASSED_ENV = ("PATH", "PYTHONPATH", "MLFLOW_TRACKING_URI", "VGGTDP_RUNNER", "VGGTDP_DEBUG", "MUJOCO_GL", "PYOPENGL_PLATFORM")


@ray.remote
def run_stage(name: str, cmd: str, root: str, attempts: str, env: dict) -> dict:
    """One stage's command in the project folder, on whichever node Ray chose; dies with this worker."""
    node = ray.get_runtime_context().get_node_id()
    Path(attempts).mkdir(parents=True, exist_ok=True)
    with open(Path(attempts) / f"{name}.log", "a") as f:
        f.write(f"{node} {os.getpid()} {time.time():.0f}\n")
    started = time.monotonic()
    done = subprocess.run(["bash", "-c", cmd], cwd=root, capture_output=True, text=True, preexec_fn=die_with_parent,
                          env={**os.environ, **env})
    if done.returncode:
        raise RuntimeError(f"stage {name} failed (exit {done.returncode}) on node {node}:\n"
                           f"{done.stdout[-3000:]}{done.stderr[-3000:]}")
    return {"stage": name, "node": node, "wall_s": round(time.monotonic() - started, 1)}


def _largest_node_cpus() -> float:
    return max((n["Resources"].get("CPU", 0) for n in ray.nodes() if n["Alive"]), default=0)


def run_on_ray(campaign: Campaign, *, root: Path = ROOT, address: str | None = None, max_retries: int = 3,
               log: Callable[[str], None] = print, on_stage_done: Callable[[str], None] | None = None,
               only: list[str] | None = None) -> dict:
    """Run the campaign's stale stages on Ray (`only`: those these stages need), recording each as it finishes;
    -> {stage: its result}."""
    write_dvc_yaml(campaign, root)
    all_stages, todo = stages(campaign), stale(campaign, root)
    graph = upstream(all_stages)
    if only:
        todo &= needed_by(graph, set(only))
    if not ray.is_initialized():
        if address or os.environ.get("RAY_ADDRESS"):
            ray.init(address=address, log_to_driver=False)
        else:  # a local cluster of this machine
            ray.init(include_dashboard=False, log_to_driver=False)
    log(f"campaign {campaign.name}: {len(todo)} of {len(all_stages)} stages to run on Ray "
        f"({ray.cluster_resources().get('CPU', 0):g} CPUs)")
    attempts = str(root / campaign.folder / ATTEMPTS)
    env = {k: os.environ[k] for k in PASSED_ENV if k in os.environ}
    running: dict = {}
    results: dict[str, dict] = {}
    warned: set[str] = set()
    while todo:
        ready = [s for s in all_stages if s in todo and s not in running.values() and not graph[s] & todo]
        for name in ready:
            if name.split(".")[0] in LIGHT:
                continue
            params = campaign.params[name.split(".")[1]]
            asks = resources(name, params)
            largest = _largest_node_cpus() if name not in warned else 0
            if asks["num_cpus"] > largest and name not in warned:
                warned.add(name)
                log(f"campaign {campaign.name}: {name} asks for {asks['num_cpus']} CPUs and the largest node has "
                    f"{largest:g}: it stays pending until a node that large joins")
            ref = run_stage.options(max_retries=max_retries, **asks).remote(
                name, all_stages[name]["cmd"], str(root), attempts, env)
            running[ref] = name
        for name in [s for s in ready if s.split(".")[0] in LIGHT]:  # in the driver, in order
            subprocess.run(["bash", "-c", all_stages[name]["cmd"]], cwd=root, check=True, capture_output=True)
            _finish(root, campaign, name, {"stage": name, "node": "driver"}, todo, results, log, on_stage_done)
        if not running:
            if todo and not ready:
                raise RuntimeError(f"campaign {campaign.name}: stages {sorted(todo)} wait on nothing that runs")
            continue
        done, _ = ray.wait(list(running), num_returns=1)
        name = running.pop(done[0])
        _finish(root, campaign, name, ray.get(done[0]), todo, results, log, on_stage_done)
    return results


def _finish(root, campaign, name, result, todo, results, log, on_stage_done) -> None:
    dvc(root, "commit", "-f", f"{campaign.dvc_yaml.as_posix()}:{name}")  # the driver alone writes DVC state
    todo.discard(name)
    results[name] = result
    log(f"campaign {campaign.name}: {name} done on {result['node']}"
        + (f" in {result['wall_s']} s" if "wall_s" in result else ""))
    if on_stage_done:
        on_stage_done(name)
