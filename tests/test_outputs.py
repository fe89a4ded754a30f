"""Writers that cannot clobber each other and files that are never half-written (vggtdp.outputs)."""

import os
import signal
import subprocess
import sys

import pytest
import torch

from vggtdp.outputs import OutputLockedError, output_lock, save_atomic, temporary_path

HOLD = ("import sys, time\nfrom vggtdp.outputs import output_lock\n"
        "with output_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(60)\n")


def _holder(path):
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


def test_a_second_writer_fails_at_once_naming_the_holder(tmp_path):
    holder = _holder(tmp_path / "store.zarr")
    try:
        with pytest.raises(OutputLockedError, match=rf"store .*store.zarr is being written by another process "
                                                     rf"\(pid {holder.pid}"):
            with output_lock(tmp_path / "store.zarr", "store"):
                pass
    finally:
        holder.kill()
        holder.wait()


def test_a_killed_writer_leaves_no_lock_behind(tmp_path):
    holder = _holder(tmp_path / "policy.pt")
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    with output_lock(tmp_path / "policy.pt"):
        assert (tmp_path / "policy.pt.writer-lock").read_text().strip() == str(os.getpid())
    assert (tmp_path / "policy.pt.writer-lock").read_text() == ""


def test_two_writers_get_different_scratch_names(tmp_path):
    assert temporary_path(tmp_path / "checkpoint.pt") != temporary_path(tmp_path / "checkpoint.pt")


def test_a_save_that_fails_midway_keeps_the_previous_file_and_no_scratch(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_atomic({"step": 1}, path)

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        save_atomic({"step": 2, "bad": Unpicklable()}, path)
    assert torch.load(path, weights_only=True) == {"step": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_scratch_files_of_killed_writers_are_removed_by_the_next_holder(tmp_path):
    from vggtdp.outputs import remove_scratch

    (tmp_path / "checkpoint.pt.tmp-123-abcdef12").write_bytes(b"half")
    (tmp_path / "checkpoint.pt").write_bytes(b"whole")
    with output_lock(tmp_path):
        assert [p.name for p in remove_scratch(tmp_path)] == ["checkpoint.pt.tmp-123-abcdef12"]
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_a_json_write_replaces_the_file_whole_or_not_at_all(tmp_path):
    from vggtdp.outputs import write_json

    path = write_json(tmp_path / "metrics" / "eval.json", {"success": 0.5})
    with pytest.raises(TypeError):
        write_json(path, {"success": object()})  # fails while serialising: nothing written
    assert path.read_text() == '{\n  "success": 0.5\n}\n'
    assert sorted(p.name for p in path.parent.iterdir()) == ["eval.json"]
