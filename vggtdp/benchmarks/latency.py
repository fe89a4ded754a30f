"""The paper's encoder latency study: a T-frame window of VGGT tokens with and without FTR.

Without FTR a query encodes all T frames of each of its b windows; with FTR it encodes only the
newest frame (the cache holds the T-1 older ones). Each point is the median of `repeats` timed calls
after `warmup` untimed ones, with the GPU synchronised around every call.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch
from tqdm import tqdm

from vggtdp.encoders.tokens import FrameTokenCache, FrozenVGGTEncoder, encode_windows
from vggtdp.outputs import save_figure


def _median_ms(fn, device: torch.device, warmup: int, repeats: int) -> float:
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def latency_grid(encoder: FrozenVGGTEncoder, *, n_obs_steps: list[int], batch_sizes: list[int], views: int,
                 image_size: int, warmup: int, repeats: int, seed: int = 0, progress: bool = True) -> list[dict]:
    device = encoder.device
    generator = torch.Generator().manual_seed(seed)
    records = []
    grid = [(b, t) for b in batch_sizes for t in n_obs_steps]
    for batch, steps in tqdm(grid, desc="latency grid", unit="point", disable=not progress):
        frames = torch.randint(0, 256, (batch, steps, views, image_size, image_size, 3), dtype=torch.uint8,
                               generator=generator).to(device)
        cache = FrameTokenCache(encoder, n_obs_steps=steps, batch_size=batch)
        for t in range(steps):  # a running episode: the window is already full
            cache.push(frames[:, t])
        newest = frames[:, -1]
        with_ftr = _median_ms(lambda: cache.push(newest), device, warmup, repeats)
        without_ftr = _median_ms(lambda: encode_windows(encoder, frames), device, warmup, repeats)
        records.append({"batch_size": batch, "n_obs_steps": steps, "with_ftr_ms": with_ftr,
                        "without_ftr_ms": without_ftr, "speedup": without_ftr / with_ftr, "ideal_speedup": steps})
    return records


def latency_figure(records: list[dict], out: str | Path, title: str) -> Path:
    """The paper's figure: latency against batch size for each T; FTR blue circles, without red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = sorted({r["n_obs_steps"] for r in records})
    cols = min(3, len(steps))
    rows = -(-len(steps) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False, sharey=True)
    for ax, t in zip(axes.flat, steps):
        points = sorted((r for r in records if r["n_obs_steps"] == t), key=lambda r: r["batch_size"])
        batch = [r["batch_size"] for r in points]
        ax.plot(batch, [r["without_ftr_ms"] for r in points], "s-", color="tab:red", label="without FTR")
        ax.plot(batch, [r["with_ftr_ms"] for r in points], "o-", color="tab:blue", label="with FTR")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_title(f"T = {t} observation steps", fontsize=9)
        ax.set_xlabel("batch size")
        ax.grid(True, which="major", alpha=0.4)
    for ax in axes[:, 0]:
        ax.set_ylabel("encoder latency (ms)")
    for ax in list(axes.flat)[len(steps):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, out)
