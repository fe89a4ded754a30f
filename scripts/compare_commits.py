"""Issue 24's acceptance check: `dvc repro` on tiny params at two commits gives equal demo and token
stores and equal policy tensors.

    .venv/bin/python scripts/compare_commits.py b9225f5 <HEAD's hash> --also-same --out results/2026-12-17-redesign

Each run is a temporary detached git worktree of the commit (removed afterwards), with that commit's
params.yaml under the tiny overrides of tests/test_pipeline.py at b9225f5 (its TINY dict and `_merged`, read
from git; tasks: reach-v3 only; its `pretrain` section left out, so the pretrain stage stays up to date and
the git-tracked encoder weights are used; one torch thread per stage). In it `dvc repro` runs the training
stage of every method (whatever the commit calls them, e.g. train@ or train_on_tokens@) and what they need,
with PYTHONPATH=<worktree> (each commit imports its own vggtdp), this repository's .venv/bin first on PATH,
and MLflow's store inside the worktree.

Compared: every array of data/demos/reach-v3.zarr and data/tokens/reach-v3.zarr decoded (dtype, shape and
bytes; the chunk files differ on purpose since issue 25 added a crc32c codec and chunk hashes), and every
tensor of each method's models/<method>/reach-v3/seed_*/policy.pt (state_dict, normaliser included, with
torch.equal). --also-same runs AFTER twice and compares the two runs: the determinism check.
Writes <out>/comparison.json.

--pretrain compares a tiny pretraining instead (TINY's `pretrain` section kept, `dvc repro -f pretrain`):
every tensor and the metadata of the weights file, the depth figure's bytes, and the report (the old
commits' metrics/pretrain.json, details/pretrain.json since the headline split) less its timings; writes
<out>/pretrain_comparison.json.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml
import zarr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from vggtdp.machine import describe as describe_machine  # noqa: E402
TINY_SOURCE = "b9225f5"  # tests/test_pipeline.py at the last commit before the redesign
TASK = "reach-v3"
STORES = (f"data/demos/{TASK}.zarr", f"data/tokens/{TASK}.zarr")
ONE_THREAD = {section: {"threads": 1} for section in ("train", "encoder", "eval", "diagnose")}


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def tiny_overrides(pretrain: bool = False) -> tuple[dict, object]:
    """TINY and _merged of tests/test_pipeline.py at TINY_SOURCE, with TASKS = [TASK]; without its pretrain
    section unless `pretrain`."""
    tree = ast.parse(git("show", f"{TINY_SOURCE}:tests/test_pipeline.py"))
    wanted = [node for node in tree.body
              if isinstance(node, ast.FunctionDef) and node.name == "_merged"
              or isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == "TINY"]
    namespace = {"TASKS": [TASK]}
    exec(compile(ast.Module(body=wanted, type_ignores=[]), "test_pipeline.py", "exec"), namespace)
    tiny = namespace["TINY"]
    if not pretrain:
        del tiny["pretrain"]  # the shipped weights, not a tiny pretraining
    return tiny, namespace["_merged"]


def run(args: list[str], cwd: Path, env: dict) -> str:
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    out = result.stdout + result.stderr
    if result.returncode:
        raise RuntimeError(f"{' '.join(args)} failed in {cwd}:\n{out[-4000:]}")
    return out


@contextlib.contextmanager
def worktree(commit: str):
    scratch = Path(tempfile.mkdtemp(prefix="compare-commits-"))
    path = scratch / "repo"
    try:
        git("worktree", "add", "--detach", str(path), commit)
        yield path
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=ROOT, capture_output=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)


def prepare(path: Path, pretrain: bool = False) -> dict:
    """Tiny params into the worktree; the environment that imports the worktree's own vggtdp."""
    tiny, merged = tiny_overrides(pretrain)
    params = yaml.safe_load((path / "params.yaml").read_text())
    params["tasks"] = {}
    params = merged(merged(params, tiny), ONE_THREAD)
    (path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PYTHONPATH"] = str(path)
    env["PATH"] = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{env['PATH']}"
    imported = run(["python", "-c", "import vggtdp; print(vggtdp.__file__)"], path, env).strip()
    if not Path(imported).resolve().is_relative_to(path.resolve()):
        raise RuntimeError(f"the worktree imports vggtdp from {imported}")
    return env


def repro(path: Path) -> dict:
    """`dvc repro` of the worktree's training stages on tiny params; what ran and how long."""
    env = prepare(path)
    if "up to date" not in run(["dvc", "status", "pretrain"], path, env).lower():
        raise RuntimeError(f"pretrain is not up to date in {path}: dvc repro would rerun it")
    names = run(["dvc", "stage", "list", "--name-only"], path, env).split()
    targets = [name for name in names if re.match(r"train\w*@", name)]
    start = time.monotonic()
    out = run(["dvc", "repro", *targets], path, env)
    ran = re.findall(r"Running stage '([^']+)'", out)
    if "pretrain" in ran:
        raise RuntimeError("the pretrain stage ran")
    trained = {p.parent.name: {seed: {k: r[k] for k in ("steps", "final_losses")}
                               for seed, r in json.loads(p.read_text())["seeds"].items()}
               for p in sorted(list(path.glob(f"details/train/*/{TASK}.json"))  # the full record since the split
                               or list(path.glob(f"metrics/train/*/{TASK}.json")))}
    return {"targets": targets, "stages_ran": ran, "wall_s": round(time.monotonic() - start, 1), "trained": trained}


def compare_stores(a: Path, b: Path) -> dict:
    """Every array decoded (dtype, shape, bytes); the root attributes that differ are listed, not judged."""
    ga, gb = zarr.open_group(a, mode="r"), zarr.open_group(b, mode="r")
    in_a, in_b = ({name: node[...] for name, node in g.members(max_depth=None) if isinstance(node, zarr.Array)}
                  for g in (ga, gb))
    attrs_a, attrs_b = dict(ga.attrs), dict(gb.attrs)
    return {**keyed(in_a, in_b, same_array),
            "arrays": {name: {"dtype": str(x.dtype), "shape": list(x.shape)} for name, x in sorted(in_a.items())},
            "attrs_differ": {k: attr_difference(attrs_a.get(k), attrs_b.get(k))
                             for k in sorted(attrs_a.keys() | attrs_b.keys()) if attrs_a.get(k) != attrs_b.get(k)}}


def attr_difference(x, y):
    """Where two attribute values differ: the sub-keys of two dicts, else which side lacks it."""
    if isinstance(x, dict) and isinstance(y, dict):
        return sorted(k for k in x.keys() | y.keys() if x.get(k) != y.get(k))
    return "only in b" if x is None else "only in a" if y is None else "differs"


def keyed(a: dict, b: dict, equal) -> dict:
    """Per key present in both: equal or not; and the keys present in only one."""
    both = sorted(a.keys() & b.keys())
    return {"equal": {k: bool(equal(a[k], b[k])) for k in both},
            "only_in_a": sorted(a.keys() - b.keys()), "only_in_b": sorted(b.keys() - a.keys())}


def same_array(x: np.ndarray, y: np.ndarray) -> bool:
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def same_tensor(x: torch.Tensor, y: torch.Tensor) -> bool:
    return x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y)


def policies(path: Path) -> dict[str, dict]:
    return {p.relative_to(path).as_posix(): torch.load(p, map_location="cpu", weights_only=True)
            for p in sorted(path.glob(f"models/*/{TASK}/seed_*/policy.pt"))}


def compare(a: Path, b: Path) -> dict:
    stores = {store: compare_stores(a / store, b / store) for store in STORES}
    in_a, in_b = policies(a), policies(b)
    models = {}
    for name in sorted(in_a.keys() & in_b.keys()):
        pa, pb = in_a[name], in_b[name]
        models[name] = {**keyed(pa["state_dict"], pb["state_dict"], same_tensor),
                        "normalizer_keys": sorted(k for k in pa["state_dict"] if k.startswith("normalizer.")),
                        "hparams_equal": pa["hparams"] == pb["hparams"],
                        "top_level_only_in_a": sorted(pa.keys() - pb.keys()),
                        "top_level_only_in_b": sorted(pb.keys() - pa.keys())}
    only = {"policies_only_in_a": sorted(in_a.keys() - in_b.keys()),
            "policies_only_in_b": sorted(in_b.keys() - in_a.keys())}
    groups = [*stores.values(), *models.values()]
    all_equal = (bool(models) and not any(only.values())
                 and all(all(g["equal"].values()) and not g["only_in_a"] and not g["only_in_b"] for g in groups))
    return {"all_equal": all_equal, "stores": stores, "policies": models, **only}


CHECKPOINT = "models/pretrained/cpu-small-geometry.safetensors"
TIMINGS = re.compile(r"(_s|_minutes|_per_s|store_mb)$")  # measured times and the scene store's size


def pretrain_outputs(path: Path) -> dict:
    """The tiny pretraining's weights, metadata, figure and report (timings left out)."""
    from safetensors import safe_open

    env = prepare(path, pretrain=True)
    start = time.monotonic()
    run(["dvc", "repro", "-f", "pretrain"], path, env)
    with safe_open(str(path / CHECKPOINT), "pt") as f:
        tensors, metadata = {k: f.get_tensor(k) for k in f.keys()}, f.metadata()
    report_file = path / "details" / "pretrain.json"
    report = json.loads((report_file if report_file.exists() else path / "metrics" / "pretrain.json").read_text())

    def untimed(x):
        return {k: untimed(v) for k, v in x.items() if not TIMINGS.search(k)} if isinstance(x, dict) else x

    return {"tensors": tensors, "metadata": metadata, "figure": (path / "plots" / "pretrain_depth.png").read_bytes(),
            "report": untimed(report), "wall_s": round(time.monotonic() - start, 1)}


def compare_pretraining(a: dict, b: dict) -> dict:
    tensors = keyed(a["tensors"], b["tensors"], same_tensor)
    report_differs = sorted(k for k in a["report"].keys() | b["report"].keys() if a["report"].get(k) != b["report"].get(k))
    result = {"tensors": {"count": len(tensors["equal"]), "equal": sum(tensors["equal"].values()),
                          "only_in_a": tensors["only_in_a"], "only_in_b": tensors["only_in_b"]},
              "metadata_equal": a["metadata"] == b["metadata"], "figure_equal": a["figure"] == b["figure"],
              "report_sections_differ": report_differs, "wall_s": [a["wall_s"], b["wall_s"]]}
    result["all_equal"] = (result["tensors"]["equal"] == result["tensors"]["count"] > 0 and not tensors["only_in_a"]
                           and not tensors["only_in_b"] and result["metadata_equal"] and result["figure_equal"]
                           and not report_differs)
    return result


def machine() -> dict:
    return {**describe_machine(), "python": platform.python_version(), "torch": torch.__version__,
            "zarr": zarr.__version__, "dvc": subprocess.run([str(ROOT / ".venv" / "bin" / "dvc"), "--version"],
                                                            capture_output=True, text=True).stdout.strip()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--also-same", action="store_true", help="run AFTER twice and compare the runs")
    parser.add_argument("--pretrain", action="store_true", help="compare a tiny pretraining instead")
    args = parser.parse_args()
    commits = {"before": git("rev-parse", f"{args.before}^{{commit}}"),
               "after": git("rev-parse", f"{args.after}^{{commit}}")}
    if args.pretrain:
        outputs = {}
        for label in ("before", "after"):
            with worktree(commits[label]) as path:
                print(f"pretrain at {label}: {commits[label]} ...", flush=True)
                outputs[label] = pretrain_outputs(path)
        result = {"commits": commits, "machine": machine(), **compare_pretraining(outputs["before"], outputs["after"])}
        print(f"pretraining: {'equal' if result['all_equal'] else 'NOT equal'}: {result}")
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "pretrain_comparison.json").write_text(json.dumps(result, indent=1) + "\n")
        return 0 if result["all_equal"] else 1
    runs = [("before", "before"), ("after", "after")] + ([("after_again", "after")] if args.also_same else [])
    start = time.monotonic()
    with contextlib.ExitStack() as stack:
        paths, records = {}, {}
        for label, which in runs:
            paths[label] = stack.enter_context(worktree(commits[which]))
            print(f"{label}: {commits[which]} ...", flush=True)
            records[label] = {"commit": commits[which], **repro(paths[label])}
            print(f"  {records[label]['stages_ran']} in {records[label]['wall_s']} s", flush=True)
        pairs = [("before", "after")] + ([("after", "after_again")] if args.also_same else [])
        comparisons = {f"{a}_vs_{b}": compare(paths[a], paths[b]) for a, b in pairs}
    for name, result in comparisons.items():
        print(f"{name}: {'equal' if result['all_equal'] else 'NOT equal'}")
    report = {"commits": commits, "tiny_params": f"TINY of tests/test_pipeline.py at {TINY_SOURCE}, tasks [{TASK}], "
                                                  "no pretrain section, threads 1", "one_thread": ONE_THREAD,
              "machine": machine(), "runs": records, "wall_s": round(time.monotonic() - start, 1),
              "comparisons": comparisons}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "comparison.json").write_text(json.dumps(report, indent=1) + "\n")
    return 0 if all(r["all_equal"] for r in comparisons.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
