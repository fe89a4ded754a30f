"""The committed ten-task table is what its committed cells give: results.md and results.json rebuild from
results/ten-task/cells alone."""

import json

from tests.conftest import PROJECT_ROOT, load_script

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
