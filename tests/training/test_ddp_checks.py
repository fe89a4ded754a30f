"""Under data parallel every rank makes the same decision: retrain for a lost snapshot, stop at a NaN loss."""

import socket

import torch.multiprocessing as mp

from tests.training.tiny_run import ddp_worker, demos


def test_two_ranks_retrain_a_lost_snapshot_and_stop_together_at_a_nan_loss_on_one(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = demos(tmp_path / "reach-v3.zarr")
    mp.spawn(ddp_worker, args=(2, port, path, tmp_path / "models", tmp_path / "report"), nprocs=2, join=True)
    for rank in (0, 1):
        first, again, nan = (tmp_path / f"report.{rank}").read_text().splitlines()
        assert (first, again) == ("first 0", "again 0"), rank  # both ranks trained again from the start
        assert nan.startswith("nan training") and "at step 3 (epoch 1)" in nan, nan
        assert ("the loss is nan" if rank == 1 else "the loss of another rank is not finite") in nan, nan
    assert sorted(p.name for p in (tmp_path / "models" / "snapshots").iterdir()) == ["epoch_00002.pt", "epoch_00004.pt"]
