"""A tiny policy and run for the trainer's own tests: the trainer's contract without any method's encoder."""

import copy

import torch
import zarr
from torch import nn

from tests.conftest import write_synthetic_demos
from vggtdp.config import TrainConfig
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.zarr_io import HASHES, chunk_hashes
from vggtdp.training.trainer import train_policy


class TinyPolicy(nn.Module):
    """Predicts the first action from the last proprioception; `nan_at` / `bad_grad_at`: the training steps
    (1-based) whose loss is NaN, or finite with non-finite gradients."""

    def __init__(self, nan_at=(), bad_grad_at=()):
        super().__init__()
        self.net = nn.Linear(10, 4)
        self.register_buffer("mean", torch.zeros(4))
        self.hparams, self.provenance = {"tiny": 1}, {}
        self.nan_at, self.bad_grad_at, self.calls = set(nan_at), set(bad_grad_at), 0

    def fit_normalizer(self, arrays):
        self.mean.copy_(arrays["action"].float().mean(0))

    def compute_loss(self, batch):
        self.calls += 1
        pred = self.net(batch["obs"]["proprio"][:, -1].float())
        loss = ((pred - (batch["action"][:, 0] - self.mean)) ** 2).mean()
        if self.calls in self.nan_at:
            loss = loss * float("nan")
        if self.calls in self.bad_grad_at:  # sqrt'(0) is inf: the value stays finite, the gradients do not
            loss = loss + torch.sqrt(0 * self.net.weight.sum())
        return {"total": loss}

    def checkpoint_dict(self):
        return {"hparams": dict(self.hparams), "provenance": copy.deepcopy(self.provenance),
                "state_dict": {k: v.detach().cpu().clone() for k, v in self.state_dict().items()}}


def tiny_config(**changes) -> TrainConfig:
    values = dict(epochs=4, batch_size=8, lr=1e-3, betas=[0.95, 0.999], eps=1e-8, weight_decay=1e-6, warmup_steps=2,
                  ema_power=0.75, ema_max_decay=0.9999, checkpoint_every=2, seeds=[0], threads=1, device="cpu",
                  precision="fp32", log_every=10)
    return TrainConfig(**{**values, **changes})


def tiny_data(demos_path, obs_keys=("proprio",), **kwargs) -> WindowDataset:
    return WindowDataset(open_demo_store(demos_path), obs_keys, horizon=4, n_obs_steps=2, n_action_steps=2, **kwargs)


def tiny_train(data, out, cfg=None, policy=None, **kwargs):
    torch.manual_seed(0)
    kwargs.setdefault("data_identity", {"tiny": 1})
    return train_policy(policy or TinyPolicy(), data, cfg or tiny_config(), out, progress=False, **kwargs)


def demos(path, **kwargs):
    return write_synthetic_demos(path, **kwargs)


def rewrite(store_path, array: str, index: tuple, value, attrs: dict | None = None) -> None:
    """Change one value (or attributes) of a committed store and record its chunk hashes again, as a buggy
    writer would leave it: the store's own checks pass."""
    root = zarr.open_group(store_path, mode="r+")
    if array:
        root[array][index] = value
    root.attrs.update({**(attrs or {}), HASHES: chunk_hashes(store_path)})


def ddp_worker(rank: int, world: int, port: int, demos_path, out, report) -> None:
    """One rank of a 2-process gloo run: a finished training whose snapshot is lost, trained again; then a
    run whose loss is NaN on rank 1 only. Writes what each call did to `report`.<rank>."""
    import datetime
    import os
    from pathlib import Path

    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world, timeout=datetime.timedelta(seconds=60))
    lines = []
    try:
        data = tiny_data(demos_path)
        lines.append(f"first {tiny_train(data, out, snapshot_epochs=[2, 4]).resumed_from_epoch}")
        dist.barrier()
        if rank == 0:
            (Path(out) / "snapshots" / "epoch_00002.pt").unlink()
        dist.barrier()
        lines.append(f"again {tiny_train(data, out, snapshot_epochs=[2, 4]).resumed_from_epoch}")
        try:
            tiny_train(data, Path(out) / "nan", policy=TinyPolicy(nan_at=[3] if rank == 1 else []))
            lines.append("nan run finished")
        except FloatingPointError as err:
            lines.append(f"nan {err}")
    finally:
        Path(f"{report}.{rank}").write_text("\n".join(lines))
        dist.destroy_process_group()
