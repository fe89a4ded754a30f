"""The paper's protocol (from DP3): per training seed, the mean of the top-k evaluations of its EMA
snapshots; over seeds, mean and standard deviation of those per-seed scores."""

from __future__ import annotations

import numpy as np


def seed_score(success_by_epoch: dict[int, float], top_k: int) -> dict:
    """success_by_epoch: snapshot epoch -> success rate in [0, 1]."""
    if not success_by_epoch:
        raise ValueError("no evaluation to score")
    ranked = sorted(success_by_epoch.items(), key=lambda kv: (-kv[1], kv[0]))
    best = ranked[:top_k]
    values = [rate for _, rate in best]
    last_epoch = max(success_by_epoch)
    return {"top_k_mean": float(np.mean(values)), "top_k_std": float(np.std(values)), "k": len(values),
            "best_epochs": [epoch for epoch, _ in best], "last": success_by_epoch[last_epoch],
            "last_epoch": last_epoch, "by_epoch": {str(e): r for e, r in sorted(success_by_epoch.items())}}


def aggregate_seeds(per_seed: dict[int, dict]) -> dict:
    scores = [s["top_k_mean"] for s in per_seed.values()]
    lasts = [s["last"] for s in per_seed.values()]
    return {"success_mean": float(np.mean(scores)), "success_std": float(np.std(scores)),
            "last_mean": float(np.mean(lasts)), "n_seeds": len(scores)}
