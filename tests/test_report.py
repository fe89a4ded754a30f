"""The report's encoder-geometry table."""

import json

from vggtdp.report.results import comparisons, geometry_table, markdown, results_table


def _metrics(rotation, **extra):
    return {"depth_abs_rel": 0.05, "depth_delta1": 0.97, "rotation_error_deg_median": rotation,
            "translation_error_m_median": 0.12, **extra}


def test_geometry_table_gives_the_camera_heads_rotation_beside_the_rays_fit():
    lines = geometry_table({"pretrained": _metrics(3.9, camera_head_rotation_error_deg_median=4.5),
                            "mean_baseline": _metrics(19.57)})
    pretrained = next(line for line in lines if line.startswith("| pretrained"))
    baseline = next(line for line in lines if line.startswith("| per-camera mean"))
    assert "| 3.90 (camera head 4.50) |" in pretrained
    assert "| 19.57 |" in baseline
    assert not any(line.startswith("| random weights") for line in lines)  # no such metrics, no row


def _eval_json(directory, method, task, successes, episodes=20, demo=None):
    from vggtdp.evaluation.protocol import rate_summary, wilson_interval

    m = {"success_mean": successes / episodes, "success_std": 0.0, "successes": successes, "episodes": episodes,
         "ci95": wilson_interval(successes, episodes)}
    if demo is not None:
        m["demo_seeds"] = rate_summary(demo, 10)
    path = directory / method / f"{task}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(m))


def test_report_gives_every_rate_its_interval_and_says_which_differences_are_noise(tmp_path):
    _eval_json(tmp_path, "vggt_dp", "reach-v3", 7, demo=3)   # 35 %: 18-57
    _eval_json(tmp_path, "dp", "reach-v3", 2)                # 10 %: 3-30, overlaps
    _eval_json(tmp_path, "state", "reach-v3", 19)            # 95 %: 76-99, apart from both
    methods = ["vggt_dp", "dp", "state"]
    table = results_table(["reach-v3"], methods, tmp_path)
    text = markdown(table, methods, notes=[])
    assert "35.0 ± 0.0 [18–57] (n=20)" in text
    lines = comparisons(table, methods)
    assert len(lines) == 1 and "state (39-d) > VGGT-DP" in lines[0] and "state (39-d) > DP" in lines[0]
    assert "no difference can be claimed): VGGT-DP ~ DP" in lines[0]
    assert "| reach-v3 | VGGT-DP | 7/20 (35 %) | 3/10 (30 %) | n/a |" in text


def test_learning_curves_put_every_snapshot_at_its_training_step_with_its_interval(tmp_path):
    from vggtdp.report.results import learning_curve_figure, learning_curves

    evaluation = {"episodes_per_evaluation": 20, "per_seed": {"0": {"by_epoch": {"10": 0.1, "20": 0.35}}}}
    (tmp_path / "eval" / "vggt_dp").mkdir(parents=True)
    (tmp_path / "eval" / "vggt_dp" / "reach-v3.json").write_text(json.dumps(evaluation))
    (tmp_path / "train" / "vggt_dp").mkdir(parents=True)
    (tmp_path / "train" / "vggt_dp" / "reach-v3.json").write_text(json.dumps({"seeds": {"0": {"epochs": 20, "steps": 180}}}))
    rows = learning_curves(["reach-v3"], ["vggt_dp", "dp"], tmp_path / "eval", tmp_path / "train")
    assert [(r["epoch"], r["step"], r["success"]) for r in rows] == [(10, 90, 0.1), (20, 180, 0.35)]
    assert abs(rows[1]["ci95"][0] - 0.181) < 1e-3  # 7 of 20
    assert learning_curve_figure(rows, ["reach-v3"], ["vggt_dp", "dp"], tmp_path / "curves.png").stat().st_size > 0
