"""A change reruns only what it affects: on a copy of the project whose every stage is locked at today's code,
each edit below makes `dvc status` list exactly the stages that run the edited code (the report and the
stages after them follow through the outputs those stages rewrite)."""

import json
import shutil
import subprocess
import sys

import pytest
import yaml

from tests.conftest import PROJECT_ROOT

COPIED = ("vggtdp", "stages", "scripts/stage.sh", "dvc.yaml", "dvc.lock", "params.yaml", ".dvcignore", ".dvc/config")
DVC = str(PROJECT_ROOT / ".venv" / "bin" / "dvc") if (PROJECT_ROOT / ".venv" / "bin" / "dvc").exists() else "dvc"
# every stage's code deps recorded as they are now; outputs absent here keep whatever the lock says
LOCK_ALL = """
from dvc.repo import Repo
repo = Repo(".")
with repo.lock:
    for stage in repo.index.stages:
        stage.save(allow_missing=True, run_cache=False)
        stage.dump(update_pipeline=False)
"""


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("edits") / "project"
    for name in COPIED:
        source, target = PROJECT_ROOT / name, root / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(source, target)
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([sys.executable, "-c", LOCK_ALL], cwd=root, check=True, capture_output=True)
    assert stale(root) == set()
    return root


def stale(root) -> set[str]:
    """The stages whose code deps `dvc status` reports changed (data absent from the copy is ignored)."""
    out = subprocess.run([DVC, "status", "--json"], cwd=root, check=True, capture_output=True, text=True).stdout
    changed = set()
    for stage, entries in json.loads(out or "{}").items():
        for entry in entries:
            deps = entry.get("changed deps", {}) if isinstance(entry, dict) else {}
            if any(path.startswith(("stages/", "vggtdp/")) and what != "deleted" for path, what in deps.items()):
                changed.add(stage)
    return changed


def edited(root, path: str, text: str = "\n# an edit\n") -> set[str]:
    """The stale stages after appending `text` to `path` (created if new), then the file restored."""
    file = root / path
    before = file.read_text() if file.exists() else None
    file.parent.mkdir(parents=True, exist_ok=True)
    file.write_text((before or "") + text)
    try:
        return stale(root)
    finally:
        if before is None:
            file.unlink()
            if file.parent != root / "vggtdp" / "methods" and not any(file.parent.iterdir()):
                file.parent.rmdir()
        else:
            file.write_text(before)


@pytest.fixture(scope="module")
def default():
    params = yaml.safe_load((PROJECT_ROOT / "params.yaml").read_text())
    return params


def test_a_new_method_makes_nothing_stale(project):
    assert edited(project, "vggtdp/methods/mine.py", '"""A method to be."""\n') == set()
    assert edited(project, "vggtdp/methods/mine/configuration.py", '"""Its params section."""\n') == set()


def test_an_edit_to_vggt_dps_model_reruns_its_own_stages_its_probe_and_its_viewpoint(project, default):
    tasks = list(default["tasks"])
    expected = ({f"train_on_tokens@vggt_dp-{t}" for t in tasks} | {f"eval_on_tokens@vggt_dp-{t}" for t in tasks}
                | {f"probe@{t}" for t in tasks}  # the probe stage fits VGGT-DP's projector as a probe
                | ({"viewpoint"} if default["viewpoint"]["method"] == "vggt_dp" else set()))
    assert edited(project, "vggtdp/methods/vggt_dp/modeling.py") == expected


def test_an_edit_to_dps_encoder_reruns_dps_training_and_evaluation_only(project, default):
    tasks = list(default["tasks"])
    expected = {f"train@dp-{t}" for t in tasks} | {f"eval@dp-{t}" for t in tasks}
    assert edited(project, "vggtdp/methods/dp/modeling.py") == expected
    assert edited(project, "vggtdp/methods/dp/configuration.py") == expected


def test_an_edit_to_the_demos_code_reruns_the_demos_only(project, default):
    assert edited(project, "vggtdp/data/demos.py") == {f"demos@{t}" for t in default["tasks"]}


def test_the_pretraining_is_stale_only_for_the_pretraining_code_and_the_encoder_it_trains(project):
    assert "pretrain" in edited(project, "vggtdp/pretraining/trainer.py")
    assert "pretrain" in edited(project, "vggtdp/encoders/vggt.py")
    for path in ("vggtdp/methods/vggt_dp/modeling.py", "vggtdp/methods/dp/modeling.py", "vggtdp/data/demos.py",
                 "vggtdp/policies/diffusion.py", "vggtdp/training/trainer.py", "vggtdp/evaluation/evaluate.py"):
        assert "pretrain" not in edited(project, path), path
