"""Viewpoint robustness for every method: results/viewpoint's summary from its cells' viewpoint curves."""

import json

from tests.conftest import PROJECT_ROOT, load_script


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "viewpoint_table.py")


def _cell(folder, profile, method, task, curve):
    path = folder / "cells" / profile / method / f"{task}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"commit": "abc1234", "viewpoint": {"curve": curve}}))


def test_the_summary_keys_each_point_by_task_method_augmentation_mode_and_angle(tmp_path):
    curve = [{"mode": "noise", "degrees": 0, "success": 0.5, "successes": 20, "episodes": 40},
             {"mode": "noise", "degrees": 10, "success": 0.1, "successes": 4, "episodes": 40},
             {"mode": "offset", "degrees": 10, "success": 0.25, "successes": 10, "episodes": 40}]
    _cell(tmp_path, "no_augment", "dp3", "disassemble-v3", curve)
    _cell(tmp_path, "no_augment-nominal", "dp3", "disassemble-v3", curve[:1])
    script = _script()
    summary = script.summarise(tmp_path)
    dp3 = summary["tasks"]["disassemble-v3"]["dp3"]["off"]
    assert dp3["offset"]["10"]["successes"] == 10 and dp3["noise"]["10"]["episodes"] == 40
    assert dp3["noise"]["0"]["ci95"][0] < 0.5 < dp3["noise"]["0"]["ci95"][1]
    assert set(summary["tasks"]["disassemble-v3"]) == {"dp3", "dp3_nominal"}  # the rig out of calibration apart
    text = script.markdown(summary)
    assert "| DP3 | off | offset | - | - | 10/40 [14-40] | - | abc1234 |" in text
    assert "| DP3 (nominal poses) | off | noise | 20/40" in text
    script.figure(summary, tmp_path / "viewpoint.png")
    assert (tmp_path / "viewpoint.png").stat().st_size > 0
