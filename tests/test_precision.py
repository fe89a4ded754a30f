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
    assert set(params.tasks) <= set(spec["tasks"]) and params.train.seeds in ([0, 1], [2, 3])
    assert params.eval.snapshots == 1 and params.eval.seed in (500_000, 600_000)  # seeds no other protocol scores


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
    assert json.loads((FOLDER / "pooled.json").read_text()) == json.loads(json.dumps(script.pooled(spec, result)))
    summary = json.loads((FOLDER / "summary.json").read_text())
    assert summary == script.summary_of(spec, result)
    for task, methods in summary["tasks"].items():
        assert task in spec["tasks"]
        for method, cell in methods.items():
            assert set(cell) == {"steps", "successes", "episodes", "demo_successes", "demo_episodes", "commit", "levers"}
            assert cell["episodes"] >= 40 and cell["demo_episodes"] >= 20, (task, method)


def test_the_precision_readme_shows_the_committed_default_table():
    script = _script()
    table = script.default_table(script.levers(), script.table())
    assert table in (FOLDER / "README.md").read_text(), "rerun scripts/precision.py summary, copy levers.md's table"


def test_the_default_is_pooled_over_its_replications_and_set_against_the_targets():
    script = _script()
    spec = {"default": "paper", "tasks": ["reach-v3"], "replications": {"paper": ["paper", "paper_23"]}}

    def cell(successes, commit):
        return {"steps": 999, "successes": successes, "episodes": 40, "demo_successes": 15, "demo_episodes": 20,
                "ci95": script.wilson_interval(successes, 40), "commit": commit}

    result = {"paper": {"reach-v3": {"vggt_dp": cell(20, "a"), "state": cell(10, "b"), "dp": cell(2, "c")}},
              "paper_23": {"reach-v3": {"vggt_dp": cell(16, "d"), "state": cell(14, "e")}}}
    cells = script.default_cells(spec, result)["reach-v3"]
    assert (cells["vggt_dp"]["successes"], cells["vggt_dp"]["episodes"]) == (36, 80)
    assert cells["vggt_dp"]["levers"] == {"paper": "a", "paper_23": "d"}
    assert (cells["dp"]["episodes"], cells["dp"]["levers"]) == (40, {"paper": "c"})  # no replication: its own cell
    header, _, row = script.default_table(spec, result).splitlines()
    assert header.startswith("| task (steps) | vggt_dp | state | dp |")
    assert row.endswith("| 1.50x | dp: above |")  # 36/80 against 24/80; [34-56] against [1-17]
    result["paper_23"]["reach-v3"]["state"]["steps"] = 500
    with pytest.raises(ValueError, match="different steps"):
        script.default_cells(spec, result)


def test_a_design_run_on_two_seed_pairs_pools_its_episodes_and_meets_the_default_s_pool():
    script = _script()
    spec = {"default": "paper", "tasks": ["reach-v3"],
            "replications": {"paper": ["paper", "paper_23"], "embed": ["embed", "embed_23"], "half": ["embed", "gone"]}}

    def cell(successes, demos):
        return {"successes": successes, "episodes": 40, "demo_successes": demos, "demo_episodes": 20}

    result = {"paper": {"reach-v3": {"vggt_dp": cell(7, 14)}}, "paper_23": {"reach-v3": {"vggt_dp": cell(8, 13)}},
              "embed": {"reach-v3": {"vggt_dp": cell(9, 19)}}, "embed_23": {"reach-v3": {"vggt_dp": cell(10, 20)}}}
    pools = script.pooled(spec, result)
    assert "half" not in pools  # a design pools only where every one of its levers has the cell
    embed = pools["embed"]["reach-v3"]["vggt_dp"]
    assert (embed["successes"], embed["episodes"], embed["demo_successes"], embed["demo_episodes"]) == (19, 80, 39, 40)
    assert embed["against_default"] == {"success": "inside the intervals", "demos": "above"}  # 39/40 against 27/40
    assert "against_default" not in pools["paper"]["reach-v3"]["vggt_dp"]


def test_the_lever_figure_has_a_row_per_cell_of_its_task_default_first_pools_last(tmp_path):
    script = _script()
    spec = {"default": "paper", "tasks": ["reach-v3", "stick-pull-v3"], "replications": {"paper": ["paper", "paper_23"]}}

    def cell(successes):
        return {"successes": successes, "episodes": 40, "demo_successes": 10, "demo_episodes": 20,
                "ci95": script.wilson_interval(successes, 40)}

    result = {"layer_1": {"reach-v3": {"vggt_dp": cell(7)}},
              "paper": {"reach-v3": {"vggt_dp": cell(8), "state": cell(11)}, "stick-pull-v3": {"vggt_dp": cell(16)}},
              "paper_23": {"reach-v3": {"vggt_dp": cell(9)}}}
    rows = [(label, method) for label, method, _ in script.figure_rows(spec, result, script.pooled(spec, result), "reach-v3")]
    assert rows == [("paper", "state"), ("paper", "vggt_dp"), ("layer_1", "vggt_dp"), ("paper_23", "vggt_dp"),
                    ("paper, pooled (80 ep.)", "vggt_dp")]
    assert [label for label, _, _ in script.figure_rows(spec, result, {}, "stick-pull-v3")] == ["paper"]
    script.write_figure(spec, result, tmp_path / "levers.png")
    assert (tmp_path / "levers.png").read_bytes()[:4] == b"\x89PNG"


def _coverage():
    return load_script(PROJECT_ROOT / "scripts" / "goal_coverage.py")


def test_new_goals_are_banded_by_their_distance_to_the_nearest_demo_goal():
    script = _coverage()
    goal_of = {0: [0.0, 0.0, 0.0], 1: [1.0, 0.0, 0.0],  # the demos' goals, 1 m apart
               10: [0.0, 0.02, 0.0], 11: [1.0, 0.0, 0.05], 12: [0.5, 0.0, 0.0]}  # 2 cm, 5 cm, 50 cm from a demo's
    rows = [{"seeds": "demo_seeds", "seed": 0, "success": True}, {"seeds": "demo_seeds", "seed": 1, "success": False},
            {"seeds": "protocol", "seed": 10, "success": True}, {"seeds": "protocol", "seed": 11, "success": True},
            {"seeds": "protocol", "seed": 12, "success": False}]
    banded = script.with_nearest_demo(rows, goal_of, n_demos=2)
    assert [r["nearest_demo_cm"] for r in banded] == [0.0, 0.0, 2.0, 5.0, 50.0]
    table = script.band_table(banded, radius_cm=7.0)
    assert [(b["band"], b["successes"], b["episodes"]) for b in table] == [
        ("demo seeds", 1, 2), ("< 3.5 cm", 1, 1), ("3.5-7 cm", 1, 1), (">= 7 cm", 0, 1)]
    with pytest.raises(ValueError, match="eval.demo_episodes"):  # one demo's goal not replayed: not all are known
        script.with_nearest_demo(rows[1:], goal_of, n_demos=2)


def test_cells_pool_only_with_cells_of_their_method_and_demo_count():
    row = {"seeds": "protocol", "seed": 10, "success": True, "nearest_demo_cm": 1.0}
    cells = {key: {"demos": demos, "episodes_by_goal": [row]} for key, demos in
             (("a/vggt_dp", 10), ("b/vggt_dp", 10), ("c/vggt_dp", 40), ("a/state", 10), ("b/state", 10))}
    assert {group: len(rows) for group, rows in _coverage().groups({"cells": cells}).items()} == {
        ("vggt_dp", 10): 2, ("state", 10): 2}  # the 40-demo cell stands alone


def test_the_figure_draws_bands_of_every_success_and_of_none(tmp_path):
    rows = [{"seeds": seeds, "seed": seed, "success": seeds == "demo_seeds", "nearest_demo_cm": 1.0 * seed}
            for seeds, seed in (("demo_seeds", 0), ("demo_seeds", 0), ("protocol", 1), ("protocol", 9))]
    cells = {"a/state": {"demos": 1, "episodes_by_goal": rows}, "b/state": {"demos": 1, "episodes_by_goal": rows}}
    _coverage().write_figure("pick-out-of-hole-v3", 7.0, {"cells": cells}, tmp_path / "coverage.png")
    assert (tmp_path / "coverage.png").stat().st_size > 0


def test_a_seeds_goal_is_the_goal_its_episode_is_scored_against():
    from vggtdp.config import EnvConfig
    from vggtdp.envs.metaworld_env import MetaWorldEnv

    goal_of = _coverage().goals("pick-out-of-hole-v3", [3, 4])
    env = MetaWorldEnv("pick-out-of-hole-v3", EnvConfig(image_size=28), render=False)
    for seed, goal in goal_of.items():
        env.reset(seed, render=False)
        assert goal == pytest.approx(list(env._env._target_pos))
    env.close()
    assert goal_of[3] != goal_of[4]  # the goal moves between episodes


def test_coverage_reads_each_cells_episode_table_from_mlflow_and_names_the_missing(tmp_path, monkeypatch):
    import mlflow

    from vggtdp.tracking import log_rows

    script = _coverage()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)  # set_tracking_uri exports it: restored after the test
    mlflow.set_tracking_uri(uri)
    experiment = mlflow.create_experiment("coverage", artifact_location=(tmp_path / "artifacts").as_uri())
    n_demos = load_params(PROJECT_ROOT / "params.yaml").demos.n_episodes  # the cells' profile: params.yaml
    with mlflow.start_run(experiment_id=experiment) as run:
        log_rows([{"train_seed": 0, "epoch": 3, "seeds": "demo_seeds", "seed": s, "success": True} for s in range(n_demos)]
                 + [{"train_seed": 0, "epoch": epoch, "seeds": "protocol", "seed": 500007, "success": epoch == 1}
                    for epoch in (1, 3)], "episodes.json")  # epoch 1: a snapshot the cell did not score
    for lever, run_id in (("ours", run.info.run_id), ("elsewhere", "0" * 32)):
        cell = tmp_path / "results" / lever / "vggt_dp" / "pick-out-of-hole-v3.json"
        cell.parent.mkdir(parents=True)
        cell.write_text(json.dumps({"mlflow_run": {"experiment_id": experiment, "run_id": run_id}, "commit": "c0ffee",
                                    "successes": 0, "episodes": 1, "profile": "params.yaml"}))
    result = script.collect("pick-out-of-hole-v3", uri, known={}, folder=tmp_path / "results")
    assert list(result["cells"]) == ["ours/vggt_dp"]
    assert result["not_in_this_store"] == [f"elsewhere/vggt_dp (run {'0' * 32})"]
    rows = result["cells"]["ours/vggt_dp"]["episodes_by_goal"]
    assert [(r["seeds"], r["seed"], r["success"]) for r in rows[-2:]] == [("demo_seeds", n_demos - 1, True),
                                                                          ("protocol", 500007, False)]
    assert rows[-1]["nearest_demo_cm"] > 0 and rows[0]["nearest_demo_cm"] == 0
    elsewhere = f"sqlite:///{tmp_path / 'another-machine.db'}"
    again = script.collect("pick-out-of-hole-v3", elsewhere, known=result["cells"], folder=tmp_path / "results")
    assert again["cells"] == result["cells"]  # a cell already in the JSON is kept without its store


def test_the_committed_goal_coverage_is_what_its_episode_rows_give():
    script = _coverage()
    committed = json.loads((FOLDER / "goal_coverage" / "pick-out-of-hole-v3.json").read_text())
    assert committed["success_radius_cm"] == script.SUCCESS_RADIUS_CM["pick-out-of-hole-v3"]
    for key, cell in committed["cells"].items():
        lever, method = key.split("/")
        source = json.loads((FOLDER / lever / method / "pick-out-of-hole-v3.json").read_text())
        assert cell["run_id"] == source["mlflow_run"]["run_id"] and cell["commit"] == source["commit"]
        new = [r for r in cell["episodes_by_goal"] if r["seeds"] == "protocol"]
        assert (sum(r["success"] for r in new), len(new)) == (source["successes"], source["episodes"])
    expected = script.markdown("pick-out-of-hole-v3", committed["success_radius_cm"], committed)
    assert (FOLDER / "goal_coverage" / "pick-out-of-hole-v3.md").read_text() == expected
