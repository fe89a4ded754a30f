"""The precision levers (results/precision): every lever's profile loads, eval-only levers reuse the default's
policies, and the committed summary is what the committed cells give."""

import json

import pytest

from tests.conftest import PROJECT_ROOT, load_script
from vggtdp.config import load_params

FOLDER = PROJECT_ROOT / "results" / "precision"


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "precision.py")


@pytest.mark.parametrize("lever", sorted(_script().levers()["levers"]))
def test_every_lever_writes_a_profile_that_loads(lever, tmp_path):
    script = _script()
    spec = script.levers()
    budgets = json.loads((PROJECT_ROOT / script.BUDGETS).read_text())
    script.write_profile(spec, lever, budgets, tmp_path / "profile.yaml")
    params = load_params(tmp_path / "profile.yaml")
    assert set(params.tasks) <= set(spec["tasks"]) and params.train.seeds == [0, 1]
    assert params.eval.snapshots == 1 and params.eval.seed == 500_000  # seeds no other protocol scores


def test_only_levers_that_change_evaluation_alone_share_the_default_policies():
    script = _script()
    spec = {"levers": {"paper": {}, "replan_2": {"eval": {"n_action_steps": 2}},
                       "layer_1": {"encoder": {"layer": 1}}, "mixed": {"eval": {}, "train": {"lr": 1e-3}}}}
    assert [name for name in spec["levers"] if script.eval_only(spec, name)] == ["paper", "replan_2"]


def test_a_lever_of_one_method_runs_only_that_method():
    script = _script()
    spec = {"levers": {"prune_875": {"methods": {"vggt_dp": {"prune_ratio": 0.875}}},
                       "layer_1": {"encoder": {"layer": 1}}, "shift_6": {"augment": {"shifted_copies": 4}}}}
    assert script.affected(spec, "prune_875", ["vggt_dp", "state"]) == ["vggt_dp"]
    assert script.affected(spec, "layer_1", ["vggt_dp", "state"]) == ["vggt_dp"]  # only VGGT-DP reads the encoder
    assert script.affected(spec, "shift_6", ["vggt_dp", "dp", "state"]) == ["vggt_dp"]  # ... and the shifted tokens
    assert script.affected({"levers": {"lr": {"train": {"lr": 1e-3}}}}, "lr", ["vggt_dp", "state"]) == ["vggt_dp", "state"]
    assert script.affected({"levers": {"paper": {}}}, "paper", ["vggt_dp", "state"]) == ["vggt_dp", "state"]


def test_the_committed_summary_is_what_the_committed_cells_give():
    script = _script()
    spec, result = script.levers(), script.table()
    assert script.markdown(spec, result) == (FOLDER / "levers.md").read_text()
    assert json.loads((FOLDER / "levers.json").read_text()) == json.loads(json.dumps(result))
    summary = json.loads((FOLDER / "summary.json").read_text())
    assert summary == script.summary_of(spec, result)
    for task, methods in summary["tasks"].items():
        assert task in spec["tasks"]
        for method, cell in methods.items():
            assert set(cell) == {"steps", "successes", "episodes", "demo_successes", "demo_episodes", "commit"}
            assert cell["episodes"] >= 40 and cell["demo_episodes"] >= 20, (task, method)
