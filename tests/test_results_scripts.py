"""Every script kept under results/ still imports against today's library (none runs at import)."""

from pathlib import Path

import pytest

from tests.conftest import PROJECT_ROOT, load_script

SCRIPTS = sorted((PROJECT_ROOT / "results").rglob("*.py")) + sorted((PROJECT_ROOT / "scripts").glob("*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.relative_to(PROJECT_ROOT).as_posix())
def test_the_script_imports(script: Path):
    module = load_script(script)  # a script that ran its work here would be a defect: main() only
    assert hasattr(module, "main"), f"{script} has no main()"


def test_no_committed_script_or_note_names_a_path_of_one_machine():
    for path in SCRIPTS + sorted((PROJECT_ROOT / "results").rglob("*.md")):
        text = path.read_text()
        assert "/work/" not in text and "/tmp/" not in text, path
