"""One trainer for every method: AdamW, cosine schedule with warm-up, EMA, checkpoints and resume, DDP.

Resume: `checkpoint.pt` in the output directory holds the model (with its normalizer), EMA, optimizer,
scheduler, torch RNG state, epoch and step, and the fingerprint of the settings it was trained with.
A rerun with the same settings continues after the last checkpoint (at most `checkpoint_every`
epochs are lost); with other settings the old checkpoint is set aside and training starts over.
Batches are drawn from a permutation seeded by (seed, epoch), so a resumed run sees the same batches
as an uninterrupted one.

Data parallel: under `torchrun` every process trains on its shard of each epoch's permutation
(`train.batch_size` is the global batch, split evenly); gloo on CPU, nccl on GPU; rank 0 logs and saves.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import logging
import math
import os
import pickle
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import torch
import torch.distributed as dist
from diffusers.optimization import get_cosine_schedule_with_warmup
from diffusers.training_utils import EMAModel
from torch import nn
from tqdm import tqdm

from vggtdp.config import TrainConfig
from vggtdp.data.sequence import WindowDataset
from vggtdp.policies.diffusion import DiffusionPolicy, save_policy
from vggtdp.outputs import output_lock, remove_scratch, save_atomic
from vggtdp.runtime import resolve_device, resolve_dtype

logger = logging.getLogger(__name__)
CHECKPOINT = "checkpoint.pt"
FINAL_POLICY = "policy.pt"  # the EMA weights, what evaluation loads
SNAPSHOTS = "snapshots"  # EMA policies after each of `snapshot_epochs`: epoch_00010.pt, ...


@dataclass
class TrainResult:
    epochs: int
    steps: int
    resumed_from_epoch: int  # 0: started fresh
    wall_s: float
    samples_per_s: float
    final_losses: dict


class _Loss(nn.Module):
    """DDP synchronises gradients through forward(), so the loss is the wrapped module's forward."""

    def __init__(self, policy: DiffusionPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, batch):
        return self.policy.compute_loss(batch)


def settings_fingerprint(cfg: TrainConfig, seed: int, policy: DiffusionPolicy, data_identity: dict,
                         snapshot_epochs: list[int] = ()) -> str:
    """What makes two runs the same run (the snapshots it writes included: a run resumed under another
    schedule would lack some); knobs that only change logging or placement are left out."""
    ignored = ("log_every", "checkpoint_every", "threads", "device", "seeds")
    train = {k: v for k, v in asdict(cfg).items() if k not in ignored}
    blob = json.dumps({"train": train, "seed": seed, "policy": policy.hparams, "data": data_identity,
                       **({"snapshots": list(snapshot_epochs)} if snapshot_epochs else {})},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _load_checkpoint(path: Path, device) -> dict | None:
    """The checkpoint, or None when it is damaged (a torn write of an older version, a bad disk): it is
    moved aside with a warning and training starts over, rather than failing on every rerun."""
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError) as err:
        damaged = path.with_name(f"{path.stem}.damaged-{int(time.time())}{path.suffix}")
        os.replace(path, damaged)
        logger.warning("%s is damaged (%s): moved to %s, training starts over", path, err, damaged.name)
        return None


def _to(batch, device):
    if isinstance(batch, dict):
        return {k: _to(v, device) for k, v in batch.items()}
    return batch.to(device, non_blocking=True)


def _ema_policy(policy: DiffusionPolicy, ema: EMAModel) -> DiffusionPolicy:
    averaged = copy.deepcopy(policy)
    ema.copy_to(averaged.parameters())
    return averaged.eval()


def train_policy(policy: DiffusionPolicy, data: WindowDataset, cfg: TrainConfig, out_dir: str | Path, *,
                 data_identity: dict, seed: int = 0, snapshot_epochs: list[int] = (),
                 log_metrics: Callable[[dict, int], None] | None = None,
                 on_epoch_end: Callable[[int], None] | None = None, progress: bool = True) -> TrainResult:
    """Train into `out_dir` (checkpoint, EMA snapshots after `snapshot_epochs`, the final policy), resuming
    a run with the same settings; one writer at a time (a second fails at once, naming the first)."""
    out_dir = Path(out_dir)
    follower = dist.is_available() and dist.is_initialized() and dist.get_rank() != 0  # rank 0 writes
    with contextlib.nullcontext() if follower else output_lock(out_dir, "training output"):
        if not follower:  # saves a killed run left half-written
            remove_scratch(out_dir)
            remove_scratch(out_dir / SNAPSHOTS)
        return _train(policy, data, cfg, out_dir, data_identity=data_identity, seed=seed,
                      snapshot_epochs=snapshot_epochs, log_metrics=log_metrics, on_epoch_end=on_epoch_end,
                      progress=progress)


def _train(policy: DiffusionPolicy, data: WindowDataset, cfg: TrainConfig, out_dir: Path, *,
           data_identity: dict, seed: int, snapshot_epochs: list[int],
           log_metrics: Callable[[dict, int], None] | None,
           on_epoch_end: Callable[[int], None] | None, progress: bool) -> TrainResult:
    distributed = dist.is_available() and dist.is_initialized()
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    if cfg.batch_size % world:
        raise ValueError(f"train.batch_size {cfg.batch_size} must be divisible by the {world} processes")
    local_batch = cfg.batch_size // world
    device = resolve_device(cfg.device, rank)
    torch.set_num_threads(cfg.threads)

    policy.fit_normalizer(data.normalizer_arrays())
    policy.to(device)
    # fused: one kernel for every parameter instead of a loop of small ones (same update)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps,
                                  weight_decay=cfg.weight_decay, fused=True)
    bf16 = resolve_dtype(cfg.precision, device, key="train.precision") == "bf16"
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16)  # noqa: E731
    steps_per_epoch = math.ceil(len(data) / cfg.batch_size)
    scheduler = get_cosine_schedule_with_warmup(optimizer, cfg.warmup_steps, cfg.epochs * steps_per_epoch)
    ema = EMAModel(policy.parameters(), decay=cfg.ema_max_decay, min_decay=0.0, use_ema_warmup=True,
                   inv_gamma=1.0, power=cfg.ema_power)
    fingerprint = settings_fingerprint(cfg, seed, policy, data_identity, snapshot_epochs)
    policy.provenance = {"data": data_identity, "train_fingerprint": fingerprint}

    start_epoch, step = 0, 0
    # what the run measured so far, kept in the checkpoint so a resumed (or already finished) run reports it
    trained = {"samples": 0, "train_s": 0.0, "losses": {}}
    checkpoint_path = out_dir / CHECKPOINT
    torch.manual_seed(seed + rank)  # noise, diffusion steps and token pruning
    state = _load_checkpoint(checkpoint_path, device) if checkpoint_path.exists() else None
    if state is not None:
        if state.get("fingerprint") == fingerprint:
            policy.load_state_dict(state["model"])
            ema.load_state_dict(state["ema"])
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            torch.set_rng_state(state["rng"][min(rank, len(state["rng"]) - 1)])
            start_epoch, step = state["epoch"], state["step"]
            trained = state.get("trained", trained)
            logger.info("resuming from %s after epoch %d (step %d)", checkpoint_path, start_epoch, step)
        elif rank == 0:
            stale = checkpoint_path.with_name(f"checkpoint.stale-{state.get('fingerprint')}.pt")
            os.replace(checkpoint_path, stale)
            shutil.rmtree(out_dir / SNAPSHOTS, ignore_errors=True)  # they belong to the other run
            logger.warning("%s was trained with other settings (%s, now %s): moved to %s, starting over",
                           checkpoint_path, state.get("fingerprint"), fingerprint, stale.name)
    if distributed:
        dist.barrier()  # nobody reads the checkpoint after rank 0 moved it
    model = nn.parallel.DistributedDataParallel(_Loss(policy)) if distributed else _Loss(policy)
    resumed_from = start_epoch

    def rng_states():
        states = [torch.get_rng_state()]
        if distributed:
            gathered = [None] * world
            dist.all_gather_object(gathered, states[0])
            states = gathered
        return states

    samples, train_time, losses = trained["samples"], trained["train_s"], dict(trained["losses"])
    started = time.perf_counter()
    bar = tqdm(total=(cfg.epochs - start_epoch) * steps_per_epoch, desc="train", unit="step",
               disable=not progress or rank != 0)
    policy.train()
    for epoch in range(start_epoch, cfg.epochs):
        order = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed * 1_000_003 + epoch))
        sums, count, epoch_start = {}, 0, time.perf_counter()
        for i in range(steps_per_epoch):
            indices = order[i * cfg.batch_size:(i + 1) * cfg.batch_size][rank::world][:local_batch]
            batch = _to(data.batch(indices), device)
            with autocast():
                losses = model(batch)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            optimizer.step()
            scheduler.step()
            ema.step(policy.parameters())
            step += 1
            samples += len(indices) * world
            count += 1
            for name, value in losses.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            if log_metrics and rank == 0 and step % cfg.log_every == 0:
                log_metrics({f"step/{k}": float(v.detach()) for k, v in losses.items()}
                            | {"step/lr": scheduler.get_last_lr()[0]}, step)
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{float(losses['total'].detach()):.4f}")
        elapsed = time.perf_counter() - epoch_start
        train_time += elapsed
        epoch_means = {k: v / count for k, v in sums.items()}
        losses = epoch_means
        if log_metrics and rank == 0:
            log_metrics({f"epoch/{k}": v for k, v in epoch_means.items()}
                        | {"epoch/lr": scheduler.get_last_lr()[0], "epoch/samples_per_s": count * cfg.batch_size / elapsed,
                           "epoch": epoch + 1}, step)
        done = epoch + 1
        if rank == 0 and done in snapshot_epochs:
            (out_dir / SNAPSHOTS).mkdir(parents=True, exist_ok=True)
            save_policy(_ema_policy(policy, ema), out_dir / SNAPSHOTS / f"epoch_{done:05d}.pt")
        if done % cfg.checkpoint_every == 0 or done == cfg.epochs:
            states = rng_states()
            if rank == 0:
                out_dir.mkdir(parents=True, exist_ok=True)
                save_atomic({"fingerprint": fingerprint, "epoch": done, "step": step, "model": policy.state_dict(),
                              "ema": ema.state_dict(), "optimizer": optimizer.state_dict(),
                              "scheduler": scheduler.state_dict(), "rng": states,
                              "trained": {"samples": samples, "train_s": train_time, "losses": losses}},
                             checkpoint_path)
        if on_epoch_end:
            on_epoch_end(done)
    bar.close()

    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_policy(_ema_policy(policy, ema), out_dir / FINAL_POLICY)
    if distributed:
        dist.barrier()
    return TrainResult(epochs=cfg.epochs, steps=step, resumed_from_epoch=resumed_from,
                       wall_s=time.perf_counter() - started, samples_per_s=samples / max(train_time, 1e-9),
                       final_losses={k: float(v) for k, v in losses.items()})
