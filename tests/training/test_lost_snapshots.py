"""A rerun of a training checks every snapshot its schedule names and writes again what is missing or damaged."""

import logging
import re

import pytest
import torch

from tests.training.tiny_run import demos, tiny_config, tiny_data, tiny_train
from vggtdp.training.trainer import CHECKPOINT, SNAPSHOTS

SCHEDULE = [2, 4]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_data(demos(tmp_path_factory.mktemp("demos") / "reach-v3.zarr"))


def _weights(path):
    return torch.load(path, weights_only=True)["state_dict"]


def _snapshots(out):
    return sorted(p.name for p in (out / SNAPSHOTS).iterdir())


def test_a_deleted_snapshot_of_a_finished_training_is_written_again(data, tmp_path):
    tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    lost = tmp_path / SNAPSHOTS / "epoch_00002.pt"
    before = _weights(lost)
    lost.unlink()
    result = tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    assert result.resumed_from_epoch == 0 and result.epochs == 4  # trained again: nothing else holds epoch 2's EMA
    assert _snapshots(tmp_path) == ["epoch_00002.pt", "epoch_00004.pt"]
    for name, value in before.items():  # the same snapshot: the same batches and seeds
        torch.testing.assert_close(_weights(lost)[name], value, msg=name)


@pytest.mark.parametrize("damage, reason", [
    ("empty", r"is empty \(0 bytes\)"),
    ("torn", r"is unreadable \(\w+: \S.*\)"),
    ("other run", r"is not this run's \(fingerprint \w+, expected \w+\)"),
])
def test_a_damaged_snapshot_is_named_with_its_reason_and_written_again(data, tmp_path, caplog, damage, reason):
    tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    snapshot = tmp_path / SNAPSHOTS / "epoch_00004.pt"
    if damage == "empty":
        snapshot.write_bytes(b"")
    elif damage == "torn":
        snapshot.write_bytes(snapshot.read_bytes()[:200])
    else:  # a snapshot of a run of other settings copied in
        tiny_train(data, tmp_path / "other", cfg=tiny_config(lr=5e-4), snapshot_epochs=SCHEDULE)
        snapshot.write_bytes((tmp_path / "other" / SNAPSHOTS / "epoch_00004.pt").read_bytes())
    with caplog.at_level(logging.WARNING, logger="vggtdp.training.trainer"):
        result = tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    assert re.search(re.escape(str(snapshot)) + " " + reason, caplog.text), caplog.text
    assert result.resumed_from_epoch == 0
    fingerprint = torch.load(tmp_path / CHECKPOINT, weights_only=True)["fingerprint"]
    assert torch.load(snapshot, weights_only=True)["provenance"]["train_fingerprint"] == fingerprint


def test_a_killed_run_whose_passed_snapshot_is_lost_starts_over(data, tmp_path):
    class Killed(Exception):
        pass

    def kill_in_epoch_3(epoch):
        if epoch == 3:
            raise Killed

    with pytest.raises(Killed):  # after the epoch-2 checkpoint and snapshot
        tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE, on_epoch_end=kill_in_epoch_3)
    (tmp_path / SNAPSHOTS / "epoch_00002.pt").unlink()
    result = tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    assert result.resumed_from_epoch == 0
    assert _snapshots(tmp_path) == ["epoch_00002.pt", "epoch_00004.pt"]


def test_an_intact_finished_training_is_not_trained_again(data, tmp_path):
    tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    written = {p.name: p.stat().st_mtime_ns for p in (tmp_path / SNAPSHOTS).iterdir()}
    result = tiny_train(data, tmp_path, snapshot_epochs=SCHEDULE)
    assert result.resumed_from_epoch == 4
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / SNAPSHOTS).iterdir()} == written


def test_a_schedule_beyond_the_training_is_refused_before_training(data, tmp_path):
    with pytest.raises(ValueError, match=r"snapshot epochs \[5\] are outside the 4 epochs of training"):
        tiny_train(data, tmp_path, snapshot_epochs=[2, 5])
    assert not (tmp_path / CHECKPOINT).exists()
