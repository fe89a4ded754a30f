"""The whole `pretrain` stage as one function: scenes, training, checkpoint, evidence, figure."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from vggtdp.config import PretrainConfig
from vggtdp.encoders.vggt import build_aggregator, load_official_checkpoint, preset_config
from vggtdp.pretraining.model import GeometryModel, load_geometry_model, save_geometry_checkpoint
from vggtdp.pretraining.probe import collect_probe_frames, pixel_features, ridge_probe, token_features
from vggtdp.pretraining.scenes import data_fingerprint, ensure_scenes, load_scene_sets, scene_store_bytes
from vggtdp.pretraining.trainer import evaluate_geometry, mean_baseline, pretrain

logger = logging.getLogger(__name__)


def _fresh_model(cfg: PretrainConfig) -> GeometryModel:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.init_seed)  # the same random aggregator the tokens stage would build
        return GeometryModel(preset_config(cfg.arch), cfg.depth_layers, cfg.head_features, cfg.camera_hidden,
                             cfg.camera_attention_pool, cfg.camera_per_view, cfg.camera_rays)


def run_pretraining(cfg: PretrainConfig, *, scenes_path: Path, state_dir: Path, checkpoint_path: Path,
                    figure_path: Path, log_metrics: Callable[[dict, int], None] | None = None,
                    progress: bool = True) -> dict:
    """Everything the stage does; returns the metrics it writes. Resumable at each step: rendered scenes
    are reused when their settings match, and both trainings continue from their state files."""
    torch.set_num_threads(cfg.threads)
    report: dict = {"arch": cfg.arch}

    t0 = time.perf_counter()
    root, reused = ensure_scenes(cfg, scenes_path, progress=progress)
    train_set, heldout_set = load_scene_sets(root)
    report["data"] = {"scenes_train": len(train_set), "scenes_heldout": len(heldout_set),
                      "views_per_scene": cfg.views_per_scene, "store_mb": scene_store_bytes(scenes_path) / 2**20,
                      "render_s": None if reused else time.perf_counter() - t0, "reused": reused}
    fingerprint = data_fingerprint(cfg)

    model = _fresh_model(cfg)
    result = pretrain(model, train_set, cfg, state_dir / "pretrain_state.pt", data_fingerprint=fingerprint,
                      log_metrics=log_metrics, progress=progress, desc="pretrain")
    report["training"] = {"steps": result.steps, "train_minutes": result.train_s / 60,
                          "scenes_per_s": result.scenes_per_s, "resumed_from_step": result.resumed_from_step,
                          "final_losses": result.final_losses, "threads": cfg.threads}
    save_geometry_checkpoint(model, checkpoint_path, metadata={"data_fingerprint": fingerprint,
                                                               "steps": result.steps, "tasks": cfg.tasks})
    # Evaluate what was shipped (fp16 tensors), not the fp32 weights in memory.
    shipped = load_geometry_model(checkpoint_path)
    metrics, kept = evaluate_geometry(shipped, heldout_set, cfg, keep=4)
    report["pretrained"] = metrics

    report["mean_baseline"] = mean_baseline(train_set, heldout_set)
    if cfg.baseline_steps:
        random_model = _fresh_model(cfg)
        base = pretrain(random_model, train_set, cfg, state_dir / "random_heads_state.pt",
                        data_fingerprint=fingerprint, steps=cfg.baseline_steps, heads_only=True,
                        log_metrics=log_metrics, progress=progress, desc="random_heads")
        report["random_weights_trained_heads"] = {**evaluate_geometry(random_model, heldout_set, cfg)[0],
                                                  "head_steps": base.steps}

    frames, targets, episodes = collect_probe_frames(cfg.probe, cfg.image_size, progress=progress)
    pretrained_agg = build_aggregator(preset_config(cfg.arch))
    load_official_checkpoint(pretrained_agg, checkpoint_path)  # the path the tokens stage takes
    random_agg = _fresh_model(cfg).aggregator
    probe = cfg.probe

    report["probe"] = {
        "task": probe.task,
        "pretrained": ridge_probe(token_features(pretrained_agg, frames, probe.token_grids), targets, episodes,
                                  probe.train_episodes),
        "random_weights": ridge_probe(token_features(random_agg, frames, probe.token_grids), targets, episodes,
                                      probe.train_episodes),
        "raw_pixels": ridge_probe({f"pixels{s}": pixel_features(frames, s) for s in probe.pixel_sizes}, targets,
                                  episodes, probe.train_episodes),
    }
    plot_depth(kept, figure_path)
    return report


def plot_depth(kept: list[dict], path: Path, scenes: int = 4) -> None:
    """Rows: held-out scenes' views; columns: RGB, true depth, predicted depth, |error|, confidence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = [(b, s, v) for b in kept for s in range(len(b["images"])) for v in range(b["images"].shape[1])]
    views = [views[i] for i in np.linspace(0, len(views) - 1, min(scenes * 2, len(views))).astype(int)]
    fig, axes = plt.subplots(len(views), 5, figsize=(10, 2.1 * len(views)), squeeze=False)
    titles = ["RGB", "true depth (m)", "predicted depth (m)", "|error| (m)", "log confidence"]
    for row, (b, s, v) in zip(axes, views):
        true, pred = b["depth"][s, v].numpy(), b["pred"][s, v].numpy()
        valid = true > 0
        vmin, vmax = (true[valid].min(), true[valid].max()) if valid.any() else (0, 1)
        row[0].imshow(b["images"][s, v].permute(1, 2, 0).numpy())
        row[1].imshow(np.where(valid, true, np.nan), vmin=vmin, vmax=vmax)
        im = row[2].imshow(np.where(valid, pred, np.nan), vmin=vmin, vmax=vmax)
        fig.colorbar(im, ax=row[2], fraction=0.046)
        err = row[3].imshow(np.where(valid, np.abs(pred - true), np.nan), vmin=0, vmax=0.2, cmap="magma")
        fig.colorbar(err, ax=row[3], fraction=0.046)
        # log confidence over the supervised pixels only: the background's is unsupervised and, unmasked,
        # stretched the scale until the scene was black
        log_conf = np.where(valid, np.log(b["conf"][s, v].numpy()), np.nan)
        low, high = np.nanpercentile(log_conf, [2, 98]) if valid.any() else (0, 1)
        conf = row[4].imshow(log_conf, cmap="gray", vmin=low, vmax=max(high, low + 1e-6))
        fig.colorbar(conf, ax=row[4], fraction=0.046)
    for ax, title in zip(axes[0], titles):
        ax.set_title(title, fontsize=9)
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle("held-out scenes: predicted vs true depth (background beyond max_depth masked)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def rotation_summary(metrics: dict) -> str:
    """The median rotation error in degrees; with a ray head, the camera head's own beside the rays' fit
    (for the random-weight baseline the fit is far worse than the head, so both are shown)."""
    text = f"{metrics['rotation_error_deg_median']:.2f}"
    if "camera_head_rotation_error_deg_median" in metrics:
        text += f" (camera head {metrics['camera_head_rotation_error_deg_median']:.2f})"
    return text


def format_summary(report: dict) -> str:
    p, m = report["pretrained"], report["mean_baseline"]
    lines = [f"pretrained: AbsRel {p['depth_abs_rel']:.4f}, delta<1.25 {p['depth_delta1']:.4f}, rotation error "
             f"{rotation_summary(p)} deg (median), translation {p['translation_error_m_median']:.3f} m",
             f"mean baseline: AbsRel {m['depth_abs_rel']:.4f}, delta<1.25 {m['depth_delta1']:.4f}, rotation "
             f"{m['rotation_error_deg_median']:.2f} deg, translation {m['translation_error_m_median']:.3f} m"]
    if "random_weights_trained_heads" in report:
        r = report["random_weights_trained_heads"]
        lines.append(f"random weights + trained heads: AbsRel {r['depth_abs_rel']:.4f}, delta<1.25 "
                     f"{r['depth_delta1']:.4f}, rotation {rotation_summary(r)} deg")
    probe = report["probe"]
    lines.append("probe R^2 ({}): pretrained {:.3f}, random weights {:.3f}, raw pixels {:.3f}".format(
        probe["task"], probe["pretrained"]["mean_r2"], probe["random_weights"]["mean_r2"],
        probe["raw_pixels"]["mean_r2"]))
    return "\n".join(lines)
