"""The scripts of scripts/ that README.md documents for today's use import against today's library (none runs
at import). A dated result (results/<date>-*/) is a record of one commit, as a paper's code is: its README names
that commit and the command that reruns it from `git worktree add ../at <commit>`, and its scripts are not
imported here."""

import re
from pathlib import Path

import pytest

from tests.conftest import PROJECT_ROOT, load_script

README = (PROJECT_ROOT / "README.md").read_text()
SCRIPTS = sorted((PROJECT_ROOT / "scripts").glob("*.py"))
TOOLS = [script for script in SCRIPTS if f"scripts/{script.name}" in README]
DATED = sorted(path for path in (PROJECT_ROOT / "results").iterdir() if re.match(r"\d{4}-\d{2}-\d{2}-", path.name))


@pytest.mark.parametrize("script", TOOLS, ids=lambda p: p.relative_to(PROJECT_ROOT).as_posix())
def test_a_documented_tool_imports(script: Path):
    module = load_script(script)  # a script that ran its work here would be a defect: main() only
    assert hasattr(module, "main"), f"{script} has no main()"


def test_every_script_in_scripts_is_a_tool_the_readme_documents():
    undocumented = [script.name for script in SCRIPTS if script not in TOOLS]
    assert not undocumented, f"name these in README.md (today's tools) or move them to a dated result: {undocumented}"


@pytest.mark.parametrize("folder", DATED, ids=lambda p: p.name)
def test_a_dated_result_names_its_commit_and_the_command_that_reruns_it(folder: Path):
    text = (folder / "README.md").read_text()
    commits = re.findall(r"git worktree add \.\./at ([0-9a-f]{7,40})\b", text)
    assert commits, f"{folder.name}/README.md: no `git worktree add ../at <commit>` rerun command"
    for commit in commits:
        assert re.search(rf"[Mm]ade at commit {commit}\b", text), f"{folder.name}: {commit} is rerun but not named"


def test_no_committed_script_or_note_names_a_path_of_one_machine():
    notes = [PROJECT_ROOT / "README.md", *sorted((PROJECT_ROOT / "docs").glob("*.md"))]
    results = [path for path in sorted((PROJECT_ROOT / "results").rglob("*")) if path.suffix in (".py", ".sh", ".md")]
    for path in [*sorted((PROJECT_ROOT / "scripts").iterdir()), *results, *notes]:
        if path.is_file():
            text = path.read_text()
            assert "/work/" not in text and "/tmp/" not in text, path
