"""Geometry pretraining: training loop (resumable), held-out evaluation and the two baselines.

Each step draws `batch_size` training scenes and S in [min_views, views_per_scene] of each scene's
views in random order (view 0 is the reference frame of the pose encoding); batches come from a
generator seeded by (seed, step), so a resumed run sees the same batches as an uninterrupted one.
The first `low_res_fraction` of the steps see the scenes at `low_res_size` (progressive resizing:
cheaper early steps, then the full resolution the encoder is used at).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from tqdm import tqdm

from vggtdp.config import VGGT_PATCH_SIZE, PretrainConfig
from vggtdp.encoders.tokens import resolve_dtype
from vggtdp.pretraining.geometry import (
    camera_loss,
    depth_loss,
    depth_metrics,
    mean_rotation,
    pose_encoding,
    pose_errors,
    ray_loss,
    world_ray_directions,
)
from vggtdp.pretraining.model import FORMAT as MODEL_FORMAT, GeometryModel
from vggtdp.pretraining.scenes import SceneSet, resize_batch
from vggtdp.outputs import resume_state, save_atomic, settings_hash

logger = logging.getLogger(__name__)
TRAIN_KEYS = ("arch", "steps", "batch_size", "lr", "weight_decay", "warmup_steps", "camera_weight", "rotation_weight",
              "depth_weight", "gradient_weight", "confidence_alpha", "depth_layers", "head_features", "camera_hidden",
              "camera_attention_pool", "camera_per_view", "dtype", "init_seed", "min_views", "views_per_scene",
              "low_res_fraction", "low_res_scale", "camera_rays", "ray_weight")


@dataclass
class PretrainResult:
    steps: int
    resumed_from_step: int
    wall_s: float  # this invocation
    train_s: float  # all invocations together (what a fresh run would take)
    scenes_per_s: float
    final_losses: dict


def sample_views(n_scenes: int, n_views: int, cfg: PretrainConfig, step: int, seed: int):
    """(scene indices [B], view indices [B, S]) for one step, deterministic in (seed, step)."""
    gen = torch.Generator().manual_seed(seed * 1_000_003 + step)
    scenes = torch.randint(n_scenes, (cfg.batch_size,), generator=gen)
    S = int(torch.randint(cfg.min_views, cfg.views_per_scene + 1, (1,), generator=gen))
    views = torch.stack([torch.randperm(n_views, generator=gen)[:S] for _ in range(cfg.batch_size)])
    return scenes, views


def targets(batch: dict, image_hw) -> dict:
    return {"pose_encoding": pose_encoding(batch["cam_to_world"].double(), batch["intrinsics"].double(),
                                           image_hw).float(),
            "rays": world_ray_directions(batch["cam_to_world"], batch["intrinsics"], image_hw,
                                         VGGT_PATCH_SIZE).float(),
            "depth": batch["depth"], "valid": batch["depth"] > 0}


def geometry_losses(pred: dict, target: dict, cfg: PretrainConfig) -> dict[str, torch.Tensor]:
    cam = camera_loss(pred.get("camera_encoding", pred["pose_encoding"]), target["pose_encoding"], cfg.rotation_weight)
    depth = depth_loss(pred["depth"].flatten(0, 1), pred["depth_conf"].flatten(0, 1), target["depth"].flatten(0, 1),
                       target["valid"].flatten(0, 1), gradient_weight=cfg.gradient_weight,
                       confidence_alpha=cfg.confidence_alpha)
    total = cfg.camera_weight * cam + cfg.depth_weight * depth["depth"]
    losses = {"camera": cam, **depth}
    if "rays" in pred:
        losses["ray"] = ray_loss(pred["rays"], target["rays"])
        total = total + cfg.ray_weight * losses["ray"]
    return {"total": total, **losses}


def set_priors(model: GeometryModel, scenes: SceneSet) -> None:
    """Start the heads at the training set's mean pose encoding and mean depth."""
    batch = scenes.batch(torch.arange(min(len(scenes), 512)))
    enc = targets(batch, batch["images"].shape[-2:])["pose_encoding"]
    model.camera_head.set_prior(enc[:, 1:].reshape(-1, enc.shape[-1]).mean(0))
    valid = batch["depth"] > 0
    model.depth_head.set_prior(float(batch["depth"][valid].mean()))


def settings_fingerprint(cfg: PretrainConfig, data_fingerprint: str, heads_only: bool) -> str:
    settings = {k: getattr(cfg, k) for k in TRAIN_KEYS}
    # the model format too: a state saved by another design of the heads starts over instead of failing to load
    return settings_hash({"train": settings, "data": data_fingerprint, "heads_only": heads_only,
                          "model_format": MODEL_FORMAT})


def pretrain(model: GeometryModel, scenes: SceneSet, cfg: PretrainConfig, state_path: str | Path, *,
             data_fingerprint: str, steps: int | None = None, heads_only: bool = False,
             log_metrics: Callable[[dict, int], None] | None = None, progress: bool = True,
             desc: str = "pretrain") -> PretrainResult:
    """Train `model` on `scenes`; resumes from `state_path` when it holds a run with the same settings.
    heads_only: the aggregator stays frozen (the random-weight baseline)."""
    steps = cfg.steps if steps is None else steps
    state_path = Path(state_path)
    torch.set_num_threads(cfg.threads)
    if heads_only:
        model.aggregator.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)  # 2x faster step
    scheduler = get_cosine_schedule_with_warmup(optimizer, min(cfg.warmup_steps, steps // 2), steps)
    fingerprint = settings_fingerprint(cfg, data_fingerprint, heads_only) + f"-{steps}"
    bf16 = resolve_dtype(cfg.dtype, torch.device("cpu")) == "bf16"
    # the random-weight baseline trains its heads at full resolution throughout: its steps are cheap (no
    # aggregator backward), and it should not be handicapped by a schedule that serves the aggregator's budget
    low_res_steps = 0 if heads_only else int(cfg.low_res_fraction * steps)

    start, train_s = 0, 0.0
    state = resume_state(state_path, fingerprint)  # one of other settings or a damaged one is set aside
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start, train_s = state["step"], state["train_s"]
        logger.info("resuming %s from %s at step %d", desc, state_path, start)
    if start == 0:
        set_priors(model, scenes)

    n_views = scenes.images.shape[1]
    started = time.perf_counter()
    losses: dict = {}
    sums: dict = {}
    model.train()
    bar = tqdm(total=steps, initial=start, desc=desc, unit="step", disable=not progress)
    for step in range(start, steps):
        t0 = time.perf_counter()
        scene_idx, view_idx = sample_views(len(scenes), n_views, cfg, step, cfg.init_seed)
        batch = scenes.batch(scene_idx, view_idx)
        if step < low_res_steps:
            batch = resize_batch(batch, cfg.low_res_size)
        target = targets(batch, batch["images"].shape[-2:])
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            if heads_only:
                with torch.no_grad():
                    layers, start_idx = model.aggregator(batch["images"])
                pred = model.forward_heads(layers, start_idx, batch["images"])
            else:
                pred = model(batch["images"])
        losses = geometry_losses(pred, target, cfg)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        scheduler.step()
        train_s += time.perf_counter() - t0
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
        done = step + 1
        if log_metrics and done % cfg.log_every == 0:
            log_metrics({f"{desc}/{k}": v / cfg.log_every for k, v in sums.items()}
                        | {f"{desc}/lr": scheduler.get_last_lr()[0]}, done)
            sums = {}
        if done % cfg.checkpoint_every == 0 or done == steps:
            save_atomic({"fingerprint": fingerprint, "step": done, "train_s": train_s, "model": model.state_dict(),
                          "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()}, state_path)
        bar.update(1)
        bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}", cam=f"{float(losses['camera'].detach()):.3f}")
    bar.close()
    model.eval()
    n_steps = steps - start
    return PretrainResult(steps=steps, resumed_from_step=start, wall_s=time.perf_counter() - started,
                          train_s=train_s, scenes_per_s=cfg.batch_size * steps / max(train_s, 1e-9),
                          final_losses={k: float(v.detach()) for k, v in losses.items()} if n_steps else {})


# ----------------------------------------------------------------------------- evaluation


def _summarise(abs_rel, delta1, errors, head_errors=()) -> dict:
    rot = torch.cat([e["rotation_deg"].flatten() for e in errors])
    trans = torch.cat([e["translation_m"].flatten() for e in errors])
    trans_deg = torch.cat([e["translation_deg"].flatten() for e in errors])
    abs_rel, delta1 = torch.cat(abs_rel), torch.cat(delta1)
    return {"depth_abs_rel": float(abs_rel.mean()), "depth_delta1": float(delta1.mean()),
            "rotation_error_deg_median": float(rot.median()), "rotation_error_deg_mean": float(rot.mean()),
            "translation_error_m_median": float(trans.median()),
            "translation_direction_error_deg_median": float(trans_deg.median()),
            "images": int(len(abs_rel)), "view_pairs": int(len(rot)),
            # with camera rays, the rotation above is the rays' fit; this one, the camera head's own
            **({"camera_head_rotation_error_deg_median": float(torch.cat(
                [e["rotation_deg"].flatten() for e in head_errors]).median())} if head_errors else {})}


@torch.no_grad()
def evaluate_geometry(model: GeometryModel, scenes: SceneSet, cfg: PretrainConfig, *, keep: int = 0):
    """Held-out metrics with all of each scene's views in stored order; `keep` scenes' predictions are
    returned for plotting. Returns (metrics, kept)."""
    model.eval()
    bf16 = resolve_dtype(cfg.dtype, torch.device("cpu")) == "bf16"
    abs_rel, delta1, errors, head_errors, kept = [], [], [], [], []
    for start in range(0, len(scenes), cfg.eval_batch_size):
        batch = scenes.batch(torch.arange(start, min(start + cfg.eval_batch_size, len(scenes))))
        target = targets(batch, batch["images"].shape[-2:])
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            pred = model(batch["images"])
        metrics = depth_metrics(pred["depth"].flatten(0, 1), target["depth"].flatten(0, 1),
                                target["valid"].flatten(0, 1))
        abs_rel.append(metrics["abs_rel"])
        delta1.append(metrics["delta1"])
        errors.append(pose_errors(pred["pose_encoding"], target["pose_encoding"]))
        if "camera_encoding" in pred:
            head_errors.append(pose_errors(pred["camera_encoding"], target["pose_encoding"]))
        if len(kept) < keep:
            kept.append({"images": batch["images"], "depth": target["depth"], "pred": pred["depth"].float(),
                         "conf": pred["depth_conf"].float()})
    return _summarise(abs_rel, delta1, errors, head_errors), kept


def mean_baseline(train: SceneSet, heldout: SceneSet) -> dict:
    """Baseline (a): per camera and pixel the mean training depth; per camera its mean training pose."""
    n_cameras = int(max(train.camera_index.max(), heldout.camera_index.max())) + 1
    depth = train.depth.float()
    H, W = depth.shape[-2:]
    sums = torch.zeros(n_cameras, H, W)
    counts = torch.zeros(n_cameras, H, W)
    flat_cam = train.camera_index.flatten()
    sums.index_add_(0, flat_cam, depth.flatten(0, 1))
    counts.index_add_(0, flat_cam, (depth > 0).float().flatten(0, 1))
    global_mean = depth[depth > 0].mean()
    mean_depth = torch.where(counts > 0, sums / counts.clamp(min=1), global_mean)

    mean_pose = torch.eye(4).repeat(n_cameras, 1, 1)
    poses = train.cam_to_world.flatten(0, 1)
    for c in range(n_cameras):
        mine = poses[flat_cam == c]
        if len(mine):
            mean_pose[c, :3, :3] = mean_rotation(mine[:, :3, :3])
            mean_pose[c, :3, 3] = mine[:, :3, 3].mean(0)

    batch = heldout.batch(torch.arange(len(heldout)))
    target = targets(batch, (H, W))
    cams = batch["camera_index"]
    metrics = depth_metrics(mean_depth[cams].flatten(0, 1), target["depth"].flatten(0, 1),
                            target["valid"].flatten(0, 1))
    pred_pose = pose_encoding(mean_pose[cams].double(), batch["intrinsics"].double(), (H, W)).float()
    return _summarise([metrics["abs_rel"]], [metrics["delta1"]], [pose_errors(pred_pose, target["pose_encoding"])])

