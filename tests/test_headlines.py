"""DVC metrics hold a few figures a person reads; the records they come from keep everything."""

from vggtdp import headlines


def test_an_evaluation_headline_is_success_with_its_interval_and_the_other_seeds_counts():
    record = {"success_mean": 0.3, "ci95": [0.146, 0.519], "episodes": 20, "per_seed": {"0": {}},
              "demo_seeds": {"successes": 7, "episodes": 10, "rate": 0.7},
              "check_seeds": {"successes": 3, "episodes": 10, "rate": 0.3}}
    assert headlines.evaluation(record) == {"success": 0.3, "ci95": "15-52 % of 20", "demo_seeds": "7/10",
                                            "check_seeds": "3/10"}
    without_replays = {k: v for k, v in record.items() if k != "demo_seeds"}  # eval.demo_episodes: 0
    assert set(headlines.evaluation(without_replays)) == {"success", "ci95", "check_seeds"}


def test_a_training_headline_averages_the_seeds():
    summary = {"seeds": {0: {"samples_per_s": 100.0, "final_losses": {"total": 0.2}},
                         1: {"samples_per_s": 200.0, "final_losses": {"total": 0.4}}}}
    assert headlines.train(summary) == {"samples_per_s": 150.0}


def test_the_default_pipelines_metrics_hold_at_most_60_values():
    """Counted from params.yaml: one metrics file per stage instance, each with its headline's values."""
    from tests.conftest import PROJECT_ROOT
    from vggtdp.config import load_params

    p = load_params(PROJECT_ROOT / "params.yaml")
    pooled = {"successes": 1, "episodes": 10, "rate": 0.1}
    evaluation = {"success_mean": 0.3, "ci95": [0.1, 0.5], "episodes": 20,
                  **({"demo_seeds": pooled} if p.eval.demo_episodes else {}),
                  **({"check_seeds": pooled} if p.eval.check_episodes else {})}
    per_task = (len(headlines.demos({"expert_success_rate": 1.0})) + len(headlines.tokens({"frames_per_s": 1.0}))
                + len(headlines.probe({"ridge": {"tokens": {"goal": 0.5, "object": 0.5}}})))
    per_cell = len(headlines.train({"seeds": {0: {"samples_per_s": 1.0}}})) + len(headlines.evaluation(evaluation))
    grid = [{"n_obs_steps": t, "batch_size": b, "speedup": 1.0} for t in p.bench.n_obs_steps for b in p.bench.batch_sizes]
    report = {"pretrained": {"depth_abs_rel": 0.1, "rotation_error_deg_median": 1.0},
              "probe": {"pretrained": {"mean_r2": 0.9}}}
    total = (len(p.tasks) * per_task + len(p.tasks) * len(p.run_methods) * per_cell
             + len(headlines.viewpoint([{"degrees": d, "success": 0.5} for d in p.viewpoint.degrees]))
             + len(headlines.bench(grid, p.policy.n_obs_steps)) + len(headlines.pretrain(report)))
    assert total <= 60, total


def test_the_bench_headline_is_ftr_at_batch_one_for_the_policy_frames_and_the_most():
    records = [{"n_obs_steps": t, "batch_size": b, "speedup": t / (1 + b)} for t in (1, 2, 6) for b in (1, 8)]
    assert headlines.bench(records, n_obs_steps=2) == {"ftr_speedup_T2_b1": 1.0, "ftr_speedup_T6_b1": 3.0}


def test_write_keeps_the_whole_record_beside_the_headline(tmp_path):
    import json

    headlines.write({"a": 1, "b": {"c": [1, 2]}}, {"a": 1}, details=tmp_path / "d" / "x.json",
                    metrics=tmp_path / "m" / "x.json")
    assert json.loads((tmp_path / "d" / "x.json").read_text()) == {"a": 1, "b": {"c": [1, 2]}}
    assert json.loads((tmp_path / "m" / "x.json").read_text()) == {"a": 1}


def test_viewpoint_headlines_name_fixed_offsets_apart_from_per_step_noise():
    curve = [{"mode": "noise", "degrees": 0, "success": 0.75}, {"mode": "noise", "degrees": 10, "success": 0.1},
             {"mode": "offset", "degrees": 10, "success": 0.25}, {"degrees": 5, "success": 0.5}]  # no mode: noise
    assert headlines.viewpoint(curve) == {"success_0deg": 0.75, "success_10deg": 0.1, "success_offset_10deg": 0.25,
                                          "success_5deg": 0.5}
