"""Figures people look at rather than read."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vggtdp.data.demo_store import DemoStore  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402


def demo_preview(store: DemoStore, out: str | Path, n_frames: int = 3) -> Path:
    """First episode at a few moments: RGB and depth of every camera, and the point cloud from above."""
    episode = store.episode_slice(0)
    steps = np.linspace(episode.start, episode.stop - 1, n_frames).round().astype(int)
    cameras = store.cameras
    cols = 2 * len(cameras) + 1
    fig, axes = plt.subplots(n_frames, cols, figsize=(2.0 * cols, 2.1 * n_frames), squeeze=False)
    for row, step in enumerate(steps):
        for i, cam in enumerate(cameras):
            axes[row, 2 * i].imshow(store[f"data/rgb/{cam}"][step])
            axes[row, 2 * i + 1].imshow(store[f"data/depth/{cam}"][step].astype(np.float32), cmap="viridis")
            if row == 0:
                axes[row, 2 * i].set_title(f"{cam} rgb", fontsize=8)
                axes[row, 2 * i + 1].set_title(f"{cam} depth (m)", fontsize=8)
        cloud = store["data/point_cloud"][step]
        axes[row, -1].scatter(cloud[:, 0], cloud[:, 1], c=cloud[:, 2], s=1, cmap="viridis")
        axes[row, -1].set_aspect("equal")
        if row == 0:
            axes[row, -1].set_title("point cloud x-y (colour z)", fontsize=8)
        axes[row, 0].set_ylabel(f"step {step - episode.start}", fontsize=8)
        for ax in axes[row, :-1]:
            ax.set_xticks([]), ax.set_yticks([])
    fig.suptitle(f"{store.attrs['task']}: episode 0 (seed {int(store['meta/episode_seeds'][0])})", fontsize=10)
    return save_figure(fig, out, dpi=90)
