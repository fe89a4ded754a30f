"""One trainer for every method: AdamW, cosine schedule with warm-up, EMA, checkpoints and resume, DDP.

Resume: `checkpoint.pt` in the output directory holds the model (with its normalizer), EMA, optimizer,
scheduler, torch RNG state, epoch and step, and the fingerprint of the settings it was trained with.
A rerun with the same settings continues after the last checkpoint (at most `checkpoint_every`
epochs are lost), once every snapshot its schedule names up to there is present, loadable and of this
run (else it trains again from the start, rewriting them all); with other settings the old checkpoint and
its snapshots are deleted (the folder is a DVC output: DVC's cache keeps earlier runs) and training
starts over. A non-finite loss stops training at that step, before the update, so the last checkpoint
stays good.
Batches are drawn from a permutation seeded by (seed, epoch), so a resumed run sees the same batches
as an uninterrupted one.

Data parallel: under `torchrun` every process trains on its shard of each epoch's permutation
(`train.batch_size` is the global batch, split evenly); gloo on CPU, nccl on GPU; rank 0 logs and saves.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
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
from vggtdp.policies.lookup import LookupPolicy
from vggtdp.outputs import output_lock, remove_scratch, resume_state, save_atomic, settings_hash
from vggtdp.runtime import resolve_device, resolve_dtype

logger = logging.getLogger(__name__)
CHECKPOINT = "checkpoint.pt"
FINAL_POLICY = "policy.pt"  # the EMA weights, what evaluation loads
SNAPSHOTS = "snapshots"  # EMA policies after each of `snapshot_epochs`: epoch_00010.pt, ...


class NonFiniteLossError(FloatingPointError):
    """The loss was NaN or inf: training stopped before the update, keeping the last checkpoint."""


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
    return settings_hash({"train": train, "seed": seed, "policy": policy.hparams, "data": data_identity,
                          **({"snapshots": list(snapshot_epochs)} if snapshot_epochs else {})})


def snapshot_path(out_dir: Path, epoch: int) -> Path:
    return Path(out_dir) / SNAPSHOTS / f"epoch_{epoch:05d}.pt"


def snapshot_problems(out_dir: Path, epochs: list[int], fingerprint: str) -> list[str]:
    """Why each snapshot of `epochs` is not this run's (missing, empty, unreadable, of another run)."""
    problems = []
    for epoch in epochs:
        path = snapshot_path(out_dir, epoch)
        if not path.exists():
            problems.append(f"{path} is missing")
            continue
        if path.stat().st_size == 0:
            problems.append(f"{path} is empty (0 bytes)")
            continue
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001  whatever torch.load makes of damaged bytes
            reason = (str(err).strip().splitlines() or [""])[0][:200]
            problems.append(f"{path} is unreadable ({type(err).__name__}: {reason})")
            continue
        found = saved.get("provenance", {}).get("train_fingerprint") if isinstance(saved, dict) else None
        if found != fingerprint or "state_dict" not in saved:
            problems.append(f"{path} is not this run's (fingerprint {found}, expected {fingerprint})")
    return problems


def _remove_stale(out_dir: Path) -> None:
    """A checkpoint of other settings is never resumed; left in the (DVC-tracked) folder it would be recorded
    with this run's outputs. DVC's cache keeps the run it belonged to."""
    for stale in out_dir.glob(f"{Path(CHECKPOINT).stem}.stale-*.pt"):
        stale.unlink()
        logger.warning("removed %s (a checkpoint of other settings)", stale)


def _drop_other_run(out_dir: Path) -> None:
    shutil.rmtree(out_dir / SNAPSHOTS, ignore_errors=True)  # would be scored with this run's
    _remove_stale(out_dir)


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
        if not follower:  # saves a killed run left half-written, and other runs' checkpoints
            remove_scratch(out_dir)
            remove_scratch(out_dir / SNAPSHOTS)
            _remove_stale(out_dir)
        return _train(policy, data, cfg, out_dir, data_identity=data_identity, seed=seed,
                      snapshot_epochs=snapshot_epochs, log_metrics=log_metrics, on_epoch_end=on_epoch_end,
                      progress=progress)


@dataclass
class _Run:
    """A training run's state between steps: what the checkpoint saves and the result reports."""
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    ema: EMAModel
    epoch: int = 0  # epochs done
    step: int = 0
    samples: int = 0
    train_s: float = 0.0
    losses: dict = None  # the last epoch's mean losses
    saved_epoch: int | None = None  # of the last checkpoint written or resumed from


def _optimisation(policy: DiffusionPolicy, cfg: TrainConfig, total_steps: int) -> _Run:
    # fused: one kernel for every parameter instead of a loop of small ones (same update)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps,
                                  weight_decay=cfg.weight_decay, fused=True)
    scheduler = get_cosine_schedule_with_warmup(optimizer, cfg.warmup_steps, total_steps)
    ema = EMAModel(policy.parameters(), decay=cfg.ema_max_decay, min_decay=0.0, use_ema_warmup=True,
                   inv_gamma=1.0, power=cfg.ema_power)
    return _Run(optimizer, scheduler, ema, losses={})


def _resume(run: _Run, policy: DiffusionPolicy, path: Path, fingerprint: str, device, rank: int,
            snapshot_epochs: list[int]) -> None:
    """Continue a killed (or finished) run of the same settings from its checkpoint, if every snapshot it has
    passed is intact; otherwise start over, so no snapshot goes missing (the checkpoint holds only the last
    epoch's EMA)."""
    state = resume_state(path, fingerprint, map_location=device, writer=rank == 0,
                         on_other_run=lambda: _drop_other_run(path.parent))
    problems = []
    if state is not None and rank == 0:
        problems = snapshot_problems(path.parent, [e for e in snapshot_epochs if e <= state["epoch"]], fingerprint)
    if dist.is_available() and dist.is_initialized():  # every rank decides as rank 0 did
        box = [problems]
        dist.broadcast_object_list(box, src=0)
        problems = box[0]
    if problems:
        logger.warning("%s: training again from the start to rewrite its snapshots: %s", path.parent,
                       "; ".join(problems))
        if rank == 0:
            path.unlink(missing_ok=True)
            shutil.rmtree(path.parent / SNAPSHOTS, ignore_errors=True)
        return
    if state is None:
        return
    policy.load_state_dict(state["model"])
    run.ema.load_state_dict(state["ema"])
    run.optimizer.load_state_dict(state["optimizer"])
    run.scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["rng"][min(rank, len(state["rng"]) - 1)])
    run.epoch, run.step = state["epoch"], state["step"]
    trained = state.get("trained", {"samples": 0, "train_s": 0.0, "losses": {}})
    run.samples, run.train_s, run.losses = trained["samples"], trained["train_s"], dict(trained["losses"])
    run.saved_epoch = run.epoch
    logger.info("resuming from %s after epoch %d (step %d)", path, run.epoch, run.step)


def _checkpoint(run: _Run, policy: DiffusionPolicy, path: Path, fingerprint: str, rng: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    run.saved_epoch = run.epoch
    save_atomic({"fingerprint": fingerprint, "epoch": run.epoch, "step": run.step, "model": policy.state_dict(),
                 "ema": run.ema.state_dict(), "optimizer": run.optimizer.state_dict(),
                 "scheduler": run.scheduler.state_dict(), "rng": rng,
                 "trained": {"samples": run.samples, "train_s": run.train_s, "losses": run.losses}}, path)


def _stop_non_finite(run: _Run, checkpoint: Path, what: str) -> None:
    kept = (f"{checkpoint} (epoch {run.saved_epoch}) is the last good checkpoint" if run.saved_epoch is not None
            else "no checkpoint was written")
    raise NonFiniteLossError(f"training {checkpoint.parent}: {what}; stopped, {kept}: check the inputs, "
                             f"or lower train.lr")


def _epoch(run: _Run, model: nn.Module, policy: DiffusionPolicy, data: WindowDataset, cfg: TrainConfig, *,
           seed: int, rank: int, world: int, device, autocast, log_metrics, bar, checkpoint: Path) -> None:
    """One pass over the epoch's permutation (seeded by seed and epoch: a resumed run sees the same batches)."""
    steps_per_epoch = math.ceil(len(data) / cfg.batch_size)
    local_batch = cfg.batch_size // world
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed * 1_000_003 + run.epoch))
    sums, count, started = {}, 0, time.perf_counter()
    for i in range(steps_per_epoch):
        indices = order[i * cfg.batch_size:(i + 1) * cfg.batch_size][rank::world][:local_batch]
        batch = _to(data.batch(indices, augment=True), device)
        with autocast():
            losses = model(batch)
        bad = (~torch.isfinite(losses["total"].detach())).int()
        if world > 1:  # every rank stops at the same step
            dist.all_reduce(bad)
        if bad:
            local = float(losses["total"].detach())
            what = f"the loss is {local}" if not math.isfinite(local) else "the loss of another rank is not finite"
            _stop_non_finite(run, checkpoint, f"{what} at step {run.step + 1} (epoch {run.epoch + 1})")
        run.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        run.optimizer.step()
        run.scheduler.step()
        run.ema.step(policy.parameters())
        run.step += 1
        run.samples += len(indices) * world
        count += 1
        for name, value in losses.items():
            sums[name] = sums.get(name, 0.0) + float(value.detach())
        if log_metrics and rank == 0 and run.step % cfg.log_every == 0:
            log_metrics({f"step/{k}": float(v.detach()) for k, v in losses.items()}
                        | {"step/lr": run.scheduler.get_last_lr()[0]}, run.step)
        bar.update(1)
        bar.set_postfix(epoch=run.epoch + 1, loss=f"{float(losses['total'].detach()):.4f}")
    elapsed = time.perf_counter() - started
    run.train_s += elapsed
    run.losses = {k: v / count for k, v in sums.items()}
    run.epoch += 1
    if log_metrics and rank == 0:
        log_metrics({f"epoch/{k}": v for k, v in run.losses.items()}
                    | {"epoch/lr": run.scheduler.get_last_lr()[0], "epoch/samples_per_s": count * cfg.batch_size / elapsed,
                       "epoch": run.epoch}, run.step)


def _remember(policy: LookupPolicy, data: WindowDataset, cfg: TrainConfig, out_dir: Path, *, data_identity: dict, seed: int,
              snapshot_epochs: list[int], rank: int) -> TrainResult:
    """A policy without weights (a lookup of the demos): it remembers the data once, and its final policy and
    every snapshot the schedule names are that one policy, so the evaluator runs it as any other."""
    started = time.perf_counter()
    policy.remember(data)
    policy.provenance = {"data": data_identity,
                         "train_fingerprint": settings_fingerprint(cfg, seed, policy, data_identity, snapshot_epochs)}
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        _drop_other_run(out_dir)
        (out_dir / CHECKPOINT).unlink(missing_ok=True)  # a checkpoint of a trained run would be recorded with it
        for epoch in snapshot_epochs:
            (out_dir / SNAPSHOTS).mkdir(parents=True, exist_ok=True)
            save_policy(policy, snapshot_path(out_dir, epoch))
        save_policy(policy, out_dir / FINAL_POLICY)
    wall = time.perf_counter() - started
    return TrainResult(epochs=0, steps=0, resumed_from_epoch=0, wall_s=wall, samples_per_s=len(data) / max(wall, 1e-9),
                       final_losses={})


def _train(policy: DiffusionPolicy, data: WindowDataset, cfg: TrainConfig, out_dir: Path, *,
           data_identity: dict, seed: int, snapshot_epochs: list[int],
           log_metrics: Callable[[dict, int], None] | None,
           on_epoch_end: Callable[[int], None] | None, progress: bool) -> TrainResult:
    outside = [e for e in snapshot_epochs if not 1 <= e <= cfg.epochs]
    if outside:
        raise ValueError(f"snapshot epochs {outside} are outside the {cfg.epochs} epochs of training")
    distributed = dist.is_available() and dist.is_initialized()
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    if cfg.batch_size % world:
        raise ValueError(f"train.batch_size {cfg.batch_size} must be divisible by the {world} processes")
    device = resolve_device(cfg.device, rank)
    torch.set_num_threads(cfg.threads)
    if isinstance(policy, LookupPolicy):  # VINN: nothing to optimise
        return _remember(policy, data, cfg, out_dir, data_identity=data_identity, seed=seed,
                         snapshot_epochs=snapshot_epochs, rank=rank)

    policy.fit_normalizer(data.normalizer_arrays())
    policy.to(device)
    steps_per_epoch = math.ceil(len(data) / cfg.batch_size)
    run = _optimisation(policy, cfg, cfg.epochs * steps_per_epoch)
    bf16 = resolve_dtype(cfg.precision, device, key="train.precision") == "bf16"
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16)  # noqa: E731
    fingerprint = settings_fingerprint(cfg, seed, policy, data_identity, snapshot_epochs)
    policy.provenance = {"data": data_identity, "train_fingerprint": fingerprint}

    checkpoint_path = out_dir / CHECKPOINT
    torch.manual_seed(seed + rank)  # noise, diffusion steps and token pruning
    _resume(run, policy, checkpoint_path, fingerprint, device, rank, snapshot_epochs)
    if distributed:
        dist.barrier()  # nobody reads the checkpoint after rank 0 moved it
    model = nn.parallel.DistributedDataParallel(_Loss(policy)) if distributed else _Loss(policy)
    resumed_from = run.epoch

    def rng_states():
        states = [torch.get_rng_state()]
        if distributed:
            gathered = [None] * world
            dist.all_gather_object(gathered, states[0])
            states = gathered
        return states

    started = time.perf_counter()
    bar = tqdm(total=(cfg.epochs - run.epoch) * steps_per_epoch, desc="train", unit="step",
               disable=not progress or rank != 0)
    policy.train()
    while run.epoch < cfg.epochs:
        _epoch(run, model, policy, data, cfg, seed=seed, rank=rank, world=world, device=device, autocast=autocast,
               log_metrics=log_metrics, bar=bar, checkpoint=checkpoint_path)
        saving = run.epoch in snapshot_epochs or run.epoch % cfg.checkpoint_every == 0 or run.epoch == cfg.epochs
        bad = next((n for n, p in policy.named_parameters() if not torch.isfinite(p).all()), None) if saving else None
        if bad:  # before anything is saved; equal on every rank, as the weights are
            _stop_non_finite(run, checkpoint_path,
                             f"weight {bad} is non-finite after step {run.step} (epoch {run.epoch})")
        if rank == 0 and run.epoch in snapshot_epochs:
            (out_dir / SNAPSHOTS).mkdir(parents=True, exist_ok=True)
            save_policy(_ema_policy(policy, run.ema), snapshot_path(out_dir, run.epoch))
        if run.epoch % cfg.checkpoint_every == 0 or run.epoch == cfg.epochs:
            states = rng_states()
            if rank == 0:
                _checkpoint(run, policy, checkpoint_path, fingerprint, states)
        if on_epoch_end:
            on_epoch_end(run.epoch)
    bar.close()

    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_policy(_ema_policy(policy, run.ema), out_dir / FINAL_POLICY)
        missing = [e for e in snapshot_epochs if not snapshot_path(out_dir, e).exists()]
        if missing:  # never report a finished training with fewer snapshots than its schedule
            raise RuntimeError(f"{out_dir / SNAPSHOTS} lacks the snapshots of epochs {missing}; rerun its train stage")
    if distributed:
        dist.barrier()
    return TrainResult(epochs=cfg.epochs, steps=run.step, resumed_from_epoch=resumed_from,
                       wall_s=time.perf_counter() - started, samples_per_s=run.samples / max(run.train_s, 1e-9),
                       final_losses={k: float(v) for k, v in run.losses.items()})
