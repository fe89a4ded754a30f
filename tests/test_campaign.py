"""scripts/campaign.py reuses a demo or token store left under --work only when the store's own checks pass."""

import shutil
from pathlib import Path

from tests.conftest import PROJECT_ROOT, load_script

campaign = load_script(PROJECT_ROOT / "scripts" / "campaign.py")


def copy_task(synthetic_task, root: Path) -> tuple[Path, Path, Path]:
    """The synthetic task's stores under root/demos and root/tokens, and a stage record beside them."""
    demos, tokens = (shutil.copytree(store, root / store.parent.name / store.name) for store in synthetic_task)
    record = root / "metrics.json"
    record.write_text("{}")
    return Path(demos), Path(tokens), record


def drop_one_chunk(store: Path, array: str) -> None:
    next(path for path in sorted((store / array / "c").rglob("*")) if path.is_file()).unlink()


def test_intact_stores_are_reused(synthetic_task, tmp_path):
    demos, tokens, record = copy_task(synthetic_task, tmp_path)
    assert campaign.store_problem(demos, record) is None
    assert campaign.store_problem(tokens, record, demos) is None


def test_a_store_without_its_stage_record_is_rebuilt(synthetic_task, tmp_path):
    demos, _, record = copy_task(synthetic_task, tmp_path)
    record.unlink()
    assert "stage record" in campaign.store_problem(demos, record)


def test_a_demo_store_missing_a_chunk_file_is_rebuilt(synthetic_task, tmp_path):
    demos, _, record = copy_task(synthetic_task, tmp_path)
    drop_one_chunk(demos, "data/action")
    assert "data/action has 4 chunk files, expected 5" in campaign.store_problem(demos, record)


def test_a_token_store_missing_a_chunk_file_is_rebuilt(synthetic_task, tmp_path):
    demos, tokens, record = copy_task(synthetic_task, tmp_path)
    drop_one_chunk(tokens, "tokens")
    assert "tokens has missing chunk files" in campaign.store_problem(tokens, record, demos)
