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
    assert headlines.train(summary) == {"samples_per_s": 150.0, "final_loss": 0.3}


def test_the_bench_headline_is_ftr_at_batch_one_for_the_policy_frames_and_the_most():
    records = [{"n_obs_steps": t, "batch_size": b, "speedup": t / (1 + b)} for t in (1, 2, 6) for b in (1, 8)]
    assert headlines.bench(records, n_obs_steps=2) == {"ftr_speedup_T2_b1": 1.0, "ftr_speedup_T6_b1": 3.0}


def test_write_keeps_the_whole_record_beside_the_headline(tmp_path):
    import json

    headlines.write({"a": 1, "b": {"c": [1, 2]}}, {"a": 1}, details=tmp_path / "d" / "x.json",
                    metrics=tmp_path / "m" / "x.json")
    assert json.loads((tmp_path / "d" / "x.json").read_text()) == {"a": 1, "b": {"c": [1, 2]}}
    assert json.loads((tmp_path / "m" / "x.json").read_text()) == {"a": 1}
