"""The paper's protocol against the held-out score: results/protocol's summary from its cells."""

import json

import numpy as np
import pytest

from tests.conftest import PROJECT_ROOT, load_script

FOLDER = PROJECT_ROOT / "results" / "protocol"


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "protocol_table.py")


def _cell(by_epoch_successes, heldout, n=20, fresh=True):
    by_epoch = {str(200 * (j + 1)): s / n for j, s in enumerate(by_epoch_successes)}
    top = sorted(by_epoch.values())[-5:]
    return {"per_seed": {"0": {"by_epoch": by_epoch, "top_k_mean": float(np.mean(top)), "top_k_std": float(np.std(top))}},
            "episodes_per_evaluation": n, "fresh_seeds": fresh, "commit": "abc1234",
            "check_seeds": {"successes": heldout, "episodes": 100}}


def _write(folder, method, task, record):
    path = folder / "cells" / method / f"{task}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))


def test_inflation_is_the_paper_protocol_mean_minus_the_held_out_rate(tmp_path):
    _write(tmp_path, "state", "reach-v3", _cell([4, 6, 8, 5, 7, 3, 9, 6, 5, 4, 6, 7, 5, 8, 6], heldout=25))
    summary = _script().summarise(tmp_path)
    cell = summary["tasks"]["reach-v3"]["state"]
    assert {"paper_protocol_mean", "paper_protocol_std", "heldout_successes", "heldout_episodes", "inflation",
            "commit"} <= set(cell)
    assert cell["paper_protocol_mean"] == pytest.approx((9 + 8 + 8 + 7 + 7) / 5 / 20)
    assert cell["inflation"] == pytest.approx(100 * ((9 + 8 + 8 + 7 + 7) / 100 - 0.25), abs=0.05)
    assert cell["inflation_ci95"][0] < cell["inflation"] < cell["inflation_ci95"][1]
    assert summary["pooled"]["cells"] == 1 and summary["pooled"]["inflation"] == cell["inflation"]


def test_selecting_the_top_5_of_15_noisy_evaluations_inflates_a_policy_of_one_true_rate():
    script = _script()
    rng = np.random.default_rng(0)
    draws = rng.binomial(20, 0.3, size=(20000, 15))
    assert 0.08 < script.top_k_mean(draws, 20).mean() - 0.3 < 0.14  # the "about 10 points"
    assert script.top_k_mean(draws, 20, k=15).mean() == pytest.approx(0.3, abs=0.005)  # no selection, no bias
    cell = script.cell_summary(_cell([6] * 15, heldout=30), rng)
    assert cell["inflation"] == 0.0 and cell["simulated_noise_only"] > 0.35


def test_the_inflation_interval_is_centred_on_the_measured_inflation_though_redraws_select_again():
    script = _script()
    # every snapshot scored the held-out rate: no inflation was measured
    cell = script.cell_summary(_cell([6] * 15, heldout=30), np.random.default_rng(0))
    # redrawn at their measured rates, the snapshots' top 5 lands about 10 points higher (selection on noise) ...
    assert cell["simulated_from_snapshots"] > cell["paper_protocol_mean"] + 0.05
    # ... but the interval keeps the measured 0 in its middle, with the redraws' spread
    low, high = cell["inflation_ci95"]
    assert cell["inflation"] == 0.0 and abs((low + high) / 2) < 2 and high - low > 10


def test_a_cell_not_evaluated_on_fresh_seeds_is_refused(tmp_path):
    _write(tmp_path, "dp", "reach-v3", _cell([5] * 15, heldout=20, fresh=False))
    with pytest.raises(ValueError, match="fresh_seeds"):
        _script().summarise(tmp_path)


def test_the_committed_summary_rebuilds_from_the_committed_cells():
    if not (FOLDER / "cells").is_dir():
        pytest.skip("no protocol cell committed yet")
    script = _script()
    summary = script.summarise(FOLDER)
    assert summary == json.loads((FOLDER / "summary.json").read_text())
    assert script.markdown(summary) == (FOLDER / "protocol.md").read_text()
