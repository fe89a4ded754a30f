"""Latency of getting a T-frame window of VGGT tokens with frame-wise token reuse (FTR) and without.

With FTR a policy query encodes only the newest frame (the T-1 older ones are cached); without it,
all T frames are encoded again. Setting: the cpu-small preset, 3 camera views at 112 px, batch 1.

When FTR saves compute in closed loop: the windows of consecutive policy queries overlap only when
frames are encoded as they arrive (every env step) or when n_action_steps < n_obs_steps. With the
paper's n_obs_steps 2 / n_action_steps 8 the saving is in latency at query time (one frame instead
of T), not in total work; see vggtdp/encoders/tokens.py.
"""

import statistics
import time

import pytest
import torch

from tests.benchmarks import gate
from vggtdp.encoders.tokens import FrameTokenCache, build_frozen_encoder, encode_windows

VIEWS, SIZE, BATCH, ROUNDS = 3, 112, 1, 5


@pytest.fixture(scope="module")
def encoder():
    before = torch.get_num_threads()
    # One thread: with another busy process on this 2-core machine, 2-thread torch stalls (x5-x10).
    torch.set_num_threads(1)
    yield build_frozen_encoder("cpu-small", checkpoint=None, seed=0, image_size=SIZE, dtype="auto")
    torch.set_num_threads(before)


def _interleaved_seconds(first, second, rounds=ROUNDS):
    """Per-call times of two functions, alternating so that both see the same machine load."""
    first(), second()  # warm-up: first calls pay for allocation and kernel selection
    times = ([], [])
    for _ in range(rounds):
        for fn, out in zip((first, second), times):
            start = time.perf_counter()
            fn()
            out.append(time.perf_counter() - start)
    return times


@pytest.mark.benchmark(group="ftr-window-latency")
@pytest.mark.parametrize("n_obs_steps", [2, 4])
def test_window_latency_with_and_without_ftr(benchmark, encoder, n_obs_steps):
    frames = torch.randint(0, 256, (BATCH, n_obs_steps, VIEWS, SIZE, SIZE, 3), dtype=torch.uint8)
    cache = FrameTokenCache(encoder, n_obs_steps=n_obs_steps, batch_size=BATCH)
    for t in range(n_obs_steps):  # a running episode: the window is full
        cache.push(frames[:, t])
    newest = frames[:, -1]

    def speedup():
        with_ftr, without_ftr = _interleaved_seconds(lambda: cache.push(newest), lambda: encode_windows(encoder, frames))
        # The ratio of minima: the least disturbed call of each path (another process may share the CPU).
        return min(without_ftr) / min(with_ftr), with_ftr, without_ftr

    ratio, with_ftr, without_ftr = speedup()
    benchmark.extra_info.update({
        "preset": "cpu-small", "views": VIEWS, "image_size": SIZE, "batch": BATCH, "n_obs_steps": n_obs_steps,
        "dtype": encoder.resolved_dtype(), "threads": torch.get_num_threads(),
        "with_ftr_ms_min": round(min(with_ftr) * 1e3, 2), "without_ftr_ms_min": round(min(without_ftr) * 1e3, 2),
        "with_ftr_ms_median": round(statistics.median(with_ftr) * 1e3, 2),
        "without_ftr_ms_median": round(statistics.median(without_ftr) * 1e3, 2),
        "speedup": round(ratio, 3),
    })
    benchmark.pedantic(cache.push, args=(newest,), rounds=ROUNDS, warmup_rounds=1)  # the FTR path

    assert cache.push(newest).shape == (BATCH, n_obs_steps, VIEWS, encoder.num_tokens, encoder.token_dim)
    gate.check(benchmark, f"ftr_speedup_T{n_obs_steps}", ratio,  # FTR encodes 1 frame of T
               measure_again=lambda: speedup()[0])
