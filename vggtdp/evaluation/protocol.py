"""The paper's protocol (from DP3): per training seed, the mean of the top-k evaluations of its EMA
snapshots; over seeds, mean and standard deviation of those per-seed scores.

Every rate also carries the episodes behind it and a 95 % Wilson interval, so that a reader can tell
whether two methods differ by more than the episodes can say. The top-k mean pools its k
evaluations' episodes (an upper-biased pick: the interval is of the pooled count, not of a fresh run).
"""

from __future__ import annotations

import math

import numpy as np

Z_95 = 1.959964  # two-sided 95 % normal quantile


def wilson_interval(successes: int, episodes: int, z: float = Z_95) -> list[float]:
    """95 % Wilson score interval [low, high] of a success rate (sound at 0 and at n successes, unlike
    the normal approximation)."""
    if episodes < 1 or not 0 <= successes <= episodes:
        raise ValueError(f"need 0 <= successes ({successes}) <= episodes ({episodes}) and episodes >= 1")
    p = successes / episodes
    denom = 1 + z * z / episodes
    centre = (p + z * z / (2 * episodes)) / denom
    half = z * math.sqrt(p * (1 - p) / episodes + z * z / (4 * episodes * episodes)) / denom
    return [max(0.0, centre - half), min(1.0, centre + half)]


def rate_summary(successes: int, episodes: int) -> dict:
    """{"rate", "successes", "episodes", "ci95"}: what every reported success rate carries."""
    return {"rate": successes / episodes, "successes": int(successes), "episodes": int(episodes),
            "ci95": wilson_interval(successes, episodes)}


def intervals_overlap(a: list[float], b: list[float]) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


def seed_score(success_by_epoch: dict[int, float], top_k: int, n_episodes: int) -> dict:
    """success_by_epoch: snapshot epoch -> success rate in [0, 1] over n_episodes episodes each."""
    if not success_by_epoch:
        raise ValueError("no evaluation to score")
    ranked = sorted(success_by_epoch.items(), key=lambda kv: (-kv[1], kv[0]))
    best = ranked[:top_k]
    values = [rate for _, rate in best]
    last_epoch = max(success_by_epoch)
    successes = int(round(sum(values) * n_episodes))
    return {"top_k_mean": float(np.mean(values)), "top_k_std": float(np.std(values)), "k": len(values),
            "top_k_successes": successes, "top_k_episodes": len(values) * n_episodes,
            "best_epochs": [epoch for epoch, _ in best], "last": success_by_epoch[last_epoch],
            "last_epoch": last_epoch, "by_epoch": {str(e): r for e, r in sorted(success_by_epoch.items())}}


def aggregate_seeds(per_seed: dict[int, dict]) -> dict:
    scores = [s["top_k_mean"] for s in per_seed.values()]
    lasts = [s["last"] for s in per_seed.values()]
    successes = sum(s["top_k_successes"] for s in per_seed.values())
    episodes = sum(s["top_k_episodes"] for s in per_seed.values())
    return {"success_mean": float(np.mean(scores)), "success_std": float(np.std(scores)),
            "last_mean": float(np.mean(lasts)), "n_seeds": len(scores),
            "successes": successes, "episodes": episodes, "ci95": wilson_interval(successes, episodes)}
