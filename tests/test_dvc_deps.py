"""dvc.yaml's code deps are what each stage imports: a missing one would leave a stale result, an extra
one would rerun hours of work. The stage's MLflow run hashes the same files."""

import yaml

from tests.conftest import PROJECT_ROOT
from vggtdp.pipeline import code_deps, imported_files, is_code, stage_method, stage_scripts

DVC_YAML = yaml.safe_load((PROJECT_ROOT / "dvc.yaml").read_text())


def _stages():
    for name, script in stage_scripts(DVC_YAML).items():
        stage = DVC_YAML["stages"][name]
        yield name, script, stage.get("do", stage)


def test_every_stage_lists_exactly_the_code_it_imports():
    wrong = {}
    for name, script, stage in _stages():
        listed, imported = [d for d in stage["deps"] if is_code(d)], code_deps(script, stage_method(DVC_YAML, name))
        if listed != imported:
            wrong[name] = {"missing": sorted(set(imported) - set(listed)), "extra": sorted(set(listed) - set(imported))}
    assert not wrong, f"dvc.yaml's code deps differ from the imports (`python -m vggtdp.pipeline --write`): {wrong}"


def test_a_module_imported_two_steps_away_is_a_dep():
    # stages/eval.py -> vggtdp.evaluation.evaluate -> vggtdp.training.trainer -> vggtdp.data.sequence
    files = {p.relative_to(PROJECT_ROOT).as_posix() for p in imported_files("stages/eval.py")}
    assert {"vggtdp/evaluation/evaluate.py", "vggtdp/data/sequence.py", "vggtdp/encoders/tokens.py"} <= files
    assert "vggtdp/data/sequence.py" in code_deps("stages/eval.py")


def test_a_folder_stands_for_its_files_only_when_every_module_in_it_is_imported():
    deps = code_deps("stages/demos.py")
    assert "vggtdp/data/demos.py" in deps and "vggtdp/data" not in deps  # sequence.py is not imported
    assert "vggtdp/policies" in code_deps("stages/train.py")


def test_the_baselines_stages_do_not_read_the_token_store_or_the_encoder():
    for name, _, stage in _stages():
        reads_tokens = any("data/tokens" in d for d in stage["deps"])
        family = stage.get("matrix", {}).get("method", "")
        if name in ("train", "eval"):
            assert family == "${pipeline.demo_methods}" and not reads_tokens and "encoder" not in stage["params"]
        if name in ("train_on_tokens", "eval_on_tokens"):
            assert family == "${pipeline.token_methods}" and reads_tokens and "encoder" in stage["params"]


def test_only_the_tokens_and_the_token_methods_training_depend_on_the_augmentation():
    depend = sorted(name for name, _, stage in _stages() if "augment" in stage.get("params", []))
    assert depend == ["tokens", "train_on_tokens"]  # the evaluation follows through the trained models


def test_a_stage_run_hashes_the_code_dvc_lists(tmp_path, monkeypatch):
    import mlflow

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # an earlier test's store, exported by MLflow
    from vggtdp.config import TrackingConfig
    from vggtdp.tracking import stage_run

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with stage_run("train@x", TrackingConfig(uri=uri), params={}, inputs=[], root=PROJECT_ROOT,
                   script=PROJECT_ROOT / "stages" / "train.py") as run:
        run_id = run.info.run_id
    tags = mlflow.tracking.MlflowClient(tracking_uri=uri).get_run(run_id).data.tags
    hashed = sorted(k.removeprefix("input_hash.") for k in tags if k.startswith("input_hash."))
    assert hashed == sorted(code_deps("stages/train.py"))


def test_a_method_stage_depends_on_its_own_method_folder_only():
    for name in ("train", "train_on_tokens", "eval", "eval_on_tokens", "viewpoint"):
        stage = DVC_YAML["stages"][name]
        methods = [d for d in stage["deps"] if d.startswith("vggtdp/methods/")]
        variable = "${viewpoint.method}" if name == "viewpoint" else "${item.method}"
        assert methods == ["vggtdp/methods/__init__.py", f"vggtdp/methods/{variable}"], (name, methods)


def _paths(entries) -> list[str]:
    return [next(iter(e)) if isinstance(e, dict) else e for e in entries or []]


def test_every_path_a_stage_reads_or_writes_is_in_its_command():
    """dvc.yaml's cmd passes each dep and output, so what DVC tracks is what the script opens."""
    checkpoint = yaml.safe_load((PROJECT_ROOT / "params.yaml").read_text())["encoder"]["checkpoint"]
    missing = {}
    for name, _, stage in _stages():
        data = [d for d in stage["deps"] if not is_code(d) and d != checkpoint]  # the encoder reads params' path
        paths = data + _paths(stage.get("outs")) + _paths(stage.get("metrics")) + _paths(stage.get("plots"))
        if absent := [p for p in paths if p not in stage["cmd"].split()]:
            missing[name] = absent
    assert not missing, f"paths DVC tracks but the stage's cmd does not pass: {missing}"


def test_no_stage_script_has_a_path_default():
    """A default path beside dvc.yaml's would be a second place to change (only --params has one)."""
    import ast

    defaults = {}
    for name, script, _ in _stages():
        for node in ast.walk(ast.parse((PROJECT_ROOT / script).read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
                flag = node.args[0].value if node.args else ""
                if flag != "--params" and any(k.arg == "default" for k in node.keywords):
                    defaults.setdefault(script, []).append(flag)
    assert not defaults, defaults
