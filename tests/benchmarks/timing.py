"""Timing helper shared by the benchmarks that compare two measurements made in one run."""

import statistics
import time


def median_seconds(fn, rounds=3):
    """Median wall time of `rounds` calls of `fn`, after one warm-up call."""
    fn()
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)
