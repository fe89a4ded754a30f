"""One method on one task, every training seed: what the train stage runs between parsing and writing.

Data parallel under torchrun (WORLD_SIZE > 1: gloo on CPU, nccl on GPU); rank 0 alone logs and writes.
The token store's encoder is checked against the params' before a step is taken, and every run records
the identity of its data, so a resumed run refuses data that changed under it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import torch
import torch.distributed as dist

from vggtdp import methods
from vggtdp.config import Params
from vggtdp.data.demo_store import demo_identity, open_demo_store
from vggtdp.data.goal_frames import load_goal_frames
from vggtdp.data.sequence import WindowDataset
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import FINAL_POLICY, SNAPSHOTS, train_policy


class TokenStoreMismatch(ValueError):
    """The token store was made by another encoder than the params configure."""


def is_writer() -> bool:
    """Rank 0 of a torchrun job (RANK, set by torchrun), or a single process: the one that logs and writes."""
    return int(os.environ.get("RANK", "0")) == 0


def _init_distributed(params: Params) -> int:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() and params.train.device != "cpu" else "gloo")
    return world


def open_training_data(params: Params, method: str, task: str, demos_path: Path, tokens_path: Path | None,
                       params_file: str = "params.yaml", goal_frames: Path | None = None) -> tuple[WindowDataset, dict]:
    """The method's training windows and the identity of what they come from (task, method, demos, tokens,
    copies, goal frames): the demo store must be the task's, and the token store and goal frames the demo store's
    and the params' encoder's."""
    spec = methods.get(method)
    demos = open_demo_store(demos_path)
    data = WindowDataset(demos, spec.keys(params.method(method), training=True), horizon=params.policy.horizon, n_obs_steps=params.policy.n_obs_steps,
                         n_action_steps=params.policy.n_action_steps,
                         tokens_path=tokens_path if spec.reads_tokens else None, cameras=spec.cameras(params),
                         shifted_copies=params.augment.shifted_copies if spec.reads_tokens else 0, task=task,
                         view_copies=True, view_draw=params.train.view_draw)
    token_hash = getattr(data, "token_attrs", {}).get("fingerprint_hash")
    if token_hash is not None and token_hash != (configured := encoder_from_config(params.encoder).fingerprint_hash()):
        raise TokenStoreMismatch(f"{tokens_path} holds tokens of encoder {token_hash}, but {params_file}'s encoder is "
                                 f"{configured}: rerun its tokens stage (`dvc repro tokens@{task}`), then train")
    identity = {"task": task, "method": method, "demos": demo_identity(demos, data.demo_arrays), "tokens": token_hash}
    if data.shifted_tokens is not None:  # only then, so the runs without copies keep their checkpoints' hash
        identity["shifted"] = {k: data.token_attrs[k] for k in ("shifted_copies", "shift_px", "shift_seed")}
    if data.view_arrays:  # the copies' bytes are in the demos' identity; how they are drawn is here
        identity["view_draw"] = params.train.view_draw
    if spec.reads_goal_frames(params.method(method)):
        if goal_frames is None:
            raise ValueError(f"methods.{method} fits on the task's goal frames: pass --goal-frames "
                             f"data/goal_frames/{task}.npz (`dvc repro goal_frames@{task}`)")
        frames = load_goal_frames(goal_frames, task=task, fingerprint_hash=token_hash)
        data.fit_arrays |= {"goal_frame_tokens": torch.from_numpy(frames["tokens"]),
                            "goal_frame_goals": torch.from_numpy(frames["goal"]),
                            "goal_frame_objects": torch.from_numpy(frames["object"])}
        digest = hashlib.sha256(frames["tokens"])  # the arrays' buffers, not a joined copy of them
        digest.update(frames["goal"])
        digest.update(frames["object"])
        identity["goal_frames"] = digest.hexdigest()[:16]
    return data, identity


def train_method(params: Params, method: str, task: str, *, demos: Path, tokens: Path | None, models: Path,
                 params_file: str = "params.yaml", goal_frames: Path | None = None,
                 start_run: Callable[[dict, dict], Any] | None = None,
                 log_metrics: Callable[[dict, int], None] | None = None,
                 log_seed: Callable[[int, dict, Path], None] | None = None,
                 on_done: Callable[[dict], None] | None = None) -> dict:
    """Train `method` on `task` for every seed of params.train.seeds into models/seed_<s>/ -> the summary
    {"world_size", "seeds": {seed: TrainResult as a dict}, "parameters"}.

    start_run(logged params, tags): the tracking run's context (rank 0), e.g. an MLflow stage run;
    log_metrics(metrics, step) gets every seed's losses prefixed `seed<s>/`; log_seed(seed, result, folder)
    is called after each seed and on_done(summary) after the last, inside the run (rank 0), e.g. to log the
    policy files and write the stage's record."""
    world, writer = _init_distributed(params), is_writer()
    spec = methods.get(method)
    data, identity = open_training_data(params, method, task, demos, tokens, params_file, goal_frames)
    cfg, snapshot_epochs = params.schedule_for(task, len(data))
    logged = {"method": method, "task": task, "policy": asdict(params.policy), "train": asdict(cfg),
              "method_config": asdict(params.method(method)), "world_size": world, "windows": len(data),
              "snapshot_epochs": snapshot_epochs, **({"augment": asdict(params.augment)} if spec.reads_tokens else {})}
    tags = {"encoder_weights": data.token_attrs["weights"]} if hasattr(data, "token_attrs") else {}
    run = start_run(logged, tags) if start_run and writer else contextlib.nullcontext()
    summary: dict[str, Any] = {"world_size": world, "seeds": {}}
    try:
        with run:
            for seed in cfg.seeds:  # one training run per seed, in models/seed_<seed>/
                torch.manual_seed(seed)  # the policy's initial weights
                policy = build_policy(method, params, data)
                log = (lambda metrics, step, s=seed: log_metrics({f"seed{s}/{k}": v for k, v in metrics.items()}, step)
                       ) if log_metrics and writer else None
                result = asdict(train_policy(policy, data, cfg, models / f"seed_{seed}", data_identity=identity,
                                             seed=seed, snapshot_epochs=snapshot_epochs, log_metrics=log))
                summary["seeds"][seed] = result
                summary["parameters"] = policy.parameter_counts()
                if log_seed and writer:
                    log_seed(seed, result, models / f"seed_{seed}")
            if on_done and writer:
                on_done(summary)
    finally:
        if world > 1:
            dist.destroy_process_group()
    return summary


__all__ = ["FINAL_POLICY", "SNAPSHOTS", "TokenStoreMismatch", "is_writer", "open_training_data", "train_method"]
