"""VGGT-DP's levers in the far band: results/goal's summary from the precision cells' episode tables."""

import json

from tests.conftest import PROJECT_ROOT, load_script

FOLDER = PROJECT_ROOT / "results" / "goal"


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "goal_levers.py")


def _record(rows, kind="protocol"):
    return {"episode_table": {"columns": ["seeds", "seed", "success"], "data": [[kind, s, ok] for s, ok in rows]
                              + [["demo_seeds", 3, True]]}}


def test_the_far_band_counts_new_goals_at_or_beyond_the_radius_from_every_demo_goal():
    script = _script()
    rows = script.new_seed_rows(_record([(10, True), (11, False), (12, True), (13, False)]))
    assert [r["seed"] for r in rows] == [10, 11, 12, 13]  # the demo replay is not a new seed
    nearest = {"10": 1.0, "11": 7.0, "12": 9.5, "13": 3.4}
    assert script.score(rows, nearest, radius_cm=7.0) == {"successes": 2, "episodes": 4, "far_successes": 1,
                                                          "far_episodes": 2}


def test_a_cell_with_check_seeds_is_scored_on_them():
    rows = _script().new_seed_rows(_record([(200000, True)], kind="check_seeds") | {})
    assert [r["seeds"] for r in rows] == ["check_seeds"]


def test_the_committed_summary_reads_as_its_json_says():
    script = _script()
    summary = json.loads((FOLDER / "summary.json").read_text())
    assert script.markdown(summary) == (FOLDER / "summary.md").read_text()
    for task, designs in summary["tasks"].items():
        for design, c in designs.items():
            assert {"steps", "successes", "episodes", "far_successes", "far_episodes", "commit"} <= set(c)
            assert c["far_episodes"] <= c["episodes"] and c["far_successes"] <= c["successes"]


def test_a_levers_check_before_any_rollout_is_kept_per_training_seed():
    record = {"per_seed": {"0": {"keypoint_error": {"median_px": 3.456}}, "1": {"keypoint_error": {"median_px": None}},
                           "2": {"goal_estimate_error": {"median_cm": 1.52}}, "3": {}}}
    assert _script().goal_checks(record) == {"keypoint_median_px": {"0": 3.46}, "goal_estimate_median_cm": {"2": 1.52}}
    assert _script().goal_checks({"per_seed": {"0": {}}}) == {}


def test_the_far_band_videos_show_the_first_training_seeds_far_episodes_successes_first():
    far_rows = load_script(PROJECT_ROOT / "scripts" / "far_videos.py").far_rows
    table = {"columns": ["train_seed", "seeds", "seed", "success"],
             "data": [[1, "protocol", 10, True], [0, "protocol", 11, False], [0, "protocol", 12, True],
                      [0, "protocol", 13, True], [0, "protocol", 14, False], [0, "demo_seeds", 3, True]]}
    nearest = {"10": 9.0, "11": 8.0, "12": 1.0, "13": 7.5, "14": 7.0}
    rows = far_rows({"episode_table": table}, nearest, radius_cm=7.0, n=3)
    assert [(r["seed"], r["success"]) for r in rows] == [(13, True), (11, False), (14, False)]
