"""The training fingerprint holds what shapes the outputs only; other runs' checkpoints leave the models folder."""

import pytest

from tests.training.tiny_run import demos, rewrite, tiny_config, tiny_data, tiny_train
from vggtdp.data.demo_store import demo_identity, open_demo_store


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_data(demos(tmp_path_factory.mktemp("demos") / "reach-v3.zarr"))


def test_other_settings_leave_no_stale_checkpoint_in_the_models_folder(data, tmp_path):
    tiny_train(data, tmp_path, snapshot_epochs=[4])
    result = tiny_train(data, tmp_path, cfg=tiny_config(lr=5e-4), snapshot_epochs=[4])
    assert result.resumed_from_epoch == 0
    assert not list(tmp_path.glob("checkpoint.stale-*"))


def test_a_stale_checkpoint_left_by_earlier_code_is_removed(data, tmp_path):
    (tmp_path / "checkpoint.stale-0123456789abcdef.pt").write_bytes(b"an earlier run's")
    tiny_train(data, tmp_path)
    assert not list(tmp_path.glob("checkpoint.stale-*"))


def test_demos_made_again_byte_for_byte_resume_the_finished_training(tmp_path):
    first = demos(tmp_path / "first" / "reach-v3.zarr")
    again = demos(tmp_path / "again" / "reach-v3.zarr")
    rewrite(again, None, None, None, attrs={"summary": {"wall_s": 99.0, "recorded_steps_per_s": 3.0}})  # timings
    runs = []
    for path in (first, again):
        data = tiny_data(path)
        identity = demo_identity(open_demo_store(path), data.demo_arrays)
        runs.append(tiny_train(data, tmp_path / "models", data_identity=identity))
    assert runs[1].resumed_from_epoch == runs[0].epochs  # not trained again
    assert not list((tmp_path / "models").glob("checkpoint.stale-*"))
