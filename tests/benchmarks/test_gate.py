"""The gate's own rules, on a reference of its own making (no timing here)."""

from tests.benchmarks import gate

REFERENCE = {"cpu_kinds": {"AVX512": {"figures": {"ftr_speedup_T4": {"reference": 2.0, "limit": 1.7}}}}}


def test_a_figure_is_held_to_its_cpu_kinds_limit_and_only_there():
    assert gate.limit_for("ftr_speedup_T4", kind="AVX512", reference=REFERENCE) == (2.0, 1.7, "AVX512")
    reference, limit, source = gate.limit_for("ftr_speedup_T4", kind="AVX2", reference=REFERENCE)
    assert (reference, limit) == (2.0, None) and "not gated" in source  # no clean runs on AVX2: reported only
    assert gate.limit_for("unknown", kind="AVX512", reference=REFERENCE) is None


def _saved_runs(tmp_path, values):
    import json

    runs = []
    for i, value in enumerate(values):
        path = tmp_path / f"{i}.json"
        path.write_text(json.dumps({"commit_info": {"id": "abc"}, "benchmarks": [
            {"extra_info": {"gate": {"x": value}, "cpu_kind": "AVX512", "cpu": "test CPU"}}]}))
        runs.append(path)
    return runs


def test_the_limit_is_the_median_less_twice_the_spread_of_clean_runs(tmp_path):
    figure = gate.build_reference(_saved_runs(tmp_path, [2.0, 2.2, 1.9, 2.1, 2.0]))["cpu_kinds"]["AVX512"]["figures"]["x"]
    assert figure["reference"] == 2.0 and abs(figure["limit"] - 2.0 * (1 - 2 * 0.3 / 2.0)) < 1e-9


def test_a_noisy_figure_still_gets_a_limit_that_can_fail(tmp_path):
    # twice this spread is more than the median: uncapped, the limit would be under zero
    figure = gate.build_reference(_saved_runs(tmp_path, [0.43, 0.50, 0.55, 0.29, 0.37]))["cpu_kinds"]["AVX512"]["figures"]["x"]
    assert figure["limit"] == round(0.43 * (1 - gate.MAX_MARGIN), 4) > 0


def test_a_figure_under_its_limit_is_measured_again_and_only_a_second_failure_fails(monkeypatch):
    import pytest

    class Benchmark:
        extra_info: dict = {}

    monkeypatch.setattr(gate, "_reference", lambda: REFERENCE)
    monkeypatch.setattr(gate, "ROWS", [])  # these made-up figures stay out of the session's gate table
    monkeypatch.setattr(gate, "cpu_kind", lambda: "AVX512")
    again = []
    gate.check(Benchmark(), "ftr_speedup_T4", 1.2, measure_again=lambda: again.append(1) or 1.9)  # a moment's load
    assert again == [1] and Benchmark.extra_info["gate"]["ftr_speedup_T4"] == 1.9
    gate.check(Benchmark(), "ftr_speedup_T4", 1.8, measure_again=lambda: again.append(2) or 0.0)  # above: no rerun
    assert again == [1]
    with pytest.raises(AssertionError, match="regressed"):  # a regression fails both measurements
        gate.check(Benchmark(), "ftr_speedup_T4", 1.2, measure_again=lambda: 1.3)


def test_cpus_with_and_without_amx_are_different_kinds_with_the_same_capability(monkeypatch):
    for amx, kind in [(True, "AVX512+AMX"), (False, "AVX512")]:
        monkeypatch.setattr(gate.machine, "describe", lambda amx=amx: {"cpu_capability": "AVX512", "amx": amx})
        assert gate.cpu_kind() == kind
