"""The committed ten-task table is what its committed cells give: results.md and results.json rebuild from
results/ten-task/cells alone."""

import json

import pytest

from tests.conftest import PROJECT_ROOT, load_script
from vggtdp.config import load_params

FOLDER = PROJECT_ROOT / "results" / "ten-task"


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "ten_task_table.py")


def test_the_table_rebuilds_from_the_committed_cells():
    script = _script()
    result = script.table(FOLDER)
    assert script.markdown(result) == (FOLDER / "results.md").read_text()
    assert result == json.loads((FOLDER / "results.json").read_text())
    for task, cells in result["tasks"].items():
        for method, cell in cells.items():
            assert {"steps", "successes", "episodes", "ci95", "protocol_mean", "commit"} <= set(cell), (task, method)
            assert cell["episodes"] >= 50 and cell["ci95"][0] <= cell["successes"] / cell["episodes"] <= cell["ci95"][1]


def test_the_failure_table_gives_a_goal_distance_only_where_the_simulator_reports_one():
    script = _script()
    cells = {"dp": {"check_failures": {"episodes": 4, "near_object": 0.5, "grasp_success": 0.25, "object_moved_cm": 1.0,
                                       "final_to_goal_cm": 0.0, "closest_to_goal_cm": 0.0}},
             "state": {"check_failures": {"episodes": 2, "near_object": 1.0, "final_to_goal_cm": 0.0}}}
    no_goal = script._phase_rows({"tasks": {"disassemble-v3": cells}})  # obj_to_target is always 0 there
    assert no_goal == ["| disassemble-v3 | DP | 4 | 50 % | 25 % | 1 | - |",
                       "| disassemble-v3 | state (39-d) | 2 | 100 % | - | - | - |"]
    cells["dp"]["check_failures"]["final_to_goal_cm"] = 15.2
    assert script._phase_rows({"tasks": {"pick-out-of-hole-v3": cells}})[0].endswith("| 1 | 15.2 |")
    reach = script._phase_rows({"tasks": {"reach-v3": cells}})[0]  # its "near_object" is a distance
    assert reach == "| reach-v3 | DP | 4 | - | - | 1 | 15.2 |"


def test_the_average_pools_the_tasks_every_method_ran_with_an_interval():
    script = _script()
    cells = [{"successes": 30, "episodes": 50}, {"successes": 10, "episodes": 50}]
    pooled = script._pooled(cells)
    assert (pooled["successes"], pooled["episodes"]) == (40, 100)
    assert pooled["ci95"][0] < 0.4 < pooled["ci95"][1]
    apart = script._apart({"vggt_dp": script._pooled([{"successes": 50, "episodes": 150}]),
                           "dp": script._pooled([{"successes": 17, "episodes": 150}]),
                           "dp3": script._pooled([{"successes": 20, "episodes": 150}])})
    assert apart == ["VGGT-DP > DP", "VGGT-DP > DP3"]


@pytest.mark.parametrize("profile", sorted(p.relative_to(PROJECT_ROOT).as_posix() for p in [
    *FOLDER.glob("*params.yaml"), *(PROJECT_ROOT / "results" / "precision" / "profiles").glob("*.yaml"),
    *(PROJECT_ROOT / "results" / "protocol").glob("*params.yaml"),
    *(PROJECT_ROOT / "results" / "viewpoint").glob("*params.yaml")]))
def test_every_committed_campaign_profile_still_loads(profile):
    # a profile is a complete params file: a section added to params.yaml must be added to it too, or the
    # campaign cannot continue from it
    load_params(PROJECT_ROOT / profile)


def test_the_reading_ranks_the_methods_and_counts_the_tasks_each_pair_is_apart_on():
    script = _script()

    def cells(vggt_dp, dp, dp3, state):
        return {m: {"successes": s, "episodes": 50, **script._pooled([{"successes": s, "episodes": 50}])}
                for m, s in zip(script.METHODS, (vggt_dp, dp, dp3, state))}

    tasks = {"reach-v3": cells(30, 5, 10, 40), "soccer-v3": cells(10, 12, 11, 20)}
    result = {"tasks": tasks, "complete_tasks": list(tasks),
              "pooled_over_complete_tasks": {m: script._pooled([tasks[t][m] for t in tasks]) for m in script.METHODS}}
    lines = script.reading(result)
    assert lines[0].startswith("Ranked by that average: state (39-d) > VGGT-DP > DP3 > DP")
    assert ("- VGGT-DP against DP3: above outside the intervals on 1 of 2 tasks (reach-v3), below outside them on 0 "
            "(none); ahead on the point estimate on 1.") in lines
    assert "- VGGT-DP > DP3 > DP on the point estimates on 1 of 2 tasks (reach-v3)." in lines


def _record(successes, episodes=50, steps=1000):
    return {"check_seeds": {"successes": successes, "episodes": episodes, "ci95": script_interval(successes, episodes)},
            "train": {"seeds": {"0": {"steps": steps}}}, "success_mean": 0.3, "commit": "abc1234", "cell_wall_s": 60}


def script_interval(successes, episodes):
    from vggtdp.evaluation.protocol import wilson_interval
    return wilson_interval(successes, episodes)


def test_the_lookup_references_sit_beside_the_table_in_the_methods_schema(tmp_path):
    script = _script()
    for method, successes in {"vggt_dp": 30, "dp": 5, "dp3": 10, "state": 40, "vinn": 8, "vinn_state": 35}.items():
        path = tmp_path / "cells" / method / "reach-v3.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps(_record(successes, steps=0 if method.startswith("vinn") else 1000)))
    result = script.table(tmp_path)
    assert result["complete_tasks"] == ["reach-v3"] and result["cells_done"] == 4  # the learned methods' cells
    assert set(result["tasks"]["reach-v3"]["vinn"]) == set(result["tasks"]["reach-v3"]["dp"])
    assert result["lookup_tasks"] == {"vinn": ["reach-v3"], "vinn_state": ["reach-v3"]}
    row = next(line for line in script.markdown(result).splitlines() if line.startswith("| reach-v3 | 8/50"))
    # VGGT-DP (30/50) and the state policy (40/50) lie above the lookup's 8/50 outside the intervals; DP, DP3 do not
    assert row.endswith("| VGGT-DP, state (39-d) | DP, DP3 |")


def test_the_goal_bands_rebuild_from_metaworld_for_a_task():
    bands = load_script(PROJECT_ROOT / "scripts" / "goal_bands.py")
    committed = json.loads((FOLDER / "goal_bands.json").read_text())
    params = load_params(PROJECT_ROOT / committed["profile"])
    first, last = committed["check_seeds"]
    assert bands.task_bands("reach-v3", params.demos_for("reach-v3"), list(range(first, last + 1))) == \
        committed["tasks"]["reach-v3"]


def test_a_policy_at_its_nearest_demos_goal_succeeds_in_the_bands_within_the_radius():
    script = _script()
    assert [script._band(d, 7.0) for d in (0.0, 3.4, 3.5, 6.9, 7.0, 30.0)] == \
        ["< r/2", "< r/2", "r/2-r", "r/2-r", ">= r", ">= r"]
