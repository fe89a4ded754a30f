"""Episode probes: from the first frames of many episodes, can a regression recover what differs between
them (MetaWorld's object and goal positions)? Fitted on some episodes, scored (R^2) on the others, from
frozen features (VGGT tokens, raw pixels, tokens of a random-weight aggregator; a ridge probe and one
and one shaped like VGGT-DP's projector, vggtdp.evaluation.projector_probe). Information the tokens have and a policy's condition lacks was lost
in the projector (vggtdp.evaluation.policy_checks).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from vggtdp.pretraining.probe import RIDGE_LAMBDAS, pixel_features, r2_score, ridge_fit

# What differs between episodes, in MetaWorld's 39-d state: the first object's and the goal's position.
EPISODE_TARGETS = {"object": slice(4, 7), "goal": slice(36, 39)}
MIN_SPREAD = 1e-4  # metres (std over episodes); the positions that do vary spread by 2-7 cm


@torch.no_grad()
def encode_frames(encoder, rgb: np.ndarray, batch_size: int = 32) -> np.ndarray:
    """[N, V, H, W, 3] uint8 -> tokens [N, V, T, D] in fp16, as the token store keeps them."""
    return np.concatenate([encoder.encode_for_storage(torch.from_numpy(rgb[i:i + batch_size])).cpu().numpy()
                           for i in range(0, len(rgb), batch_size)])


def episode_targets(states: np.ndarray) -> dict[str, np.ndarray]:
    """{name: [N, d]} of the target coordinates that vary between episodes. A coordinate spread over less
    than MIN_SPREAD says nothing: disassemble's object and goal heights jitter by ~4 um as the simulator
    settles, and an R^2 over that jitter read -87 to -97 in the report."""
    out = {}
    for name, cols in EPISODE_TARGETS.items():
        values = states[:, cols]
        varying = values.std(0) > MIN_SPREAD
        if varying.any():
            out[name] = values[:, varying]
    return out


def ridge_r2(features: dict[str, np.ndarray], targets: dict[str, np.ndarray], n_train: int, folds: int = 5) -> dict:
    """Ridge probe, one row per episode: fitted on the first n_train, R^2 on the rest. Per target, the
    feature setting and lambda are chosen by `folds`-fold cross-validation on the training episodes."""
    sets = {name: X.astype(np.float64) for name, X in features.items()}
    fold_of = np.arange(n_train) % folds
    out = {}
    for name, Y in targets.items():
        Y = Y.astype(np.float64)

        def cv_error(choice):
            X = sets[choice[0]][:n_train]
            return float(np.mean([((ridge_fit(X[fold_of != f], Y[:n_train][fold_of != f], choice[1])(X[fold_of == f])
                                    - Y[:n_train][fold_of == f]) ** 2).mean() for f in range(folds)]))

        setting, lam = min(((k, lam) for k in sets for lam in RIDGE_LAMBDAS), key=cv_error)
        predict = ridge_fit(sets[setting][:n_train], Y[:n_train], lam)
        out[name] = round(r2_score(Y[n_train:], predict(sets[setting][n_train:])), 4)
    return out


def pixel_ridge_r2(rgb: np.ndarray, targets: dict[str, np.ndarray], n_train: int, sizes=(4, 8, 16)) -> dict:
    return ridge_r2({f"pixels{s}": pixel_features(rgb, s) for s in sizes}, targets, n_train)


def token_ridge_features(tokens: np.ndarray, grids=(1, 2, 4)) -> dict[str, np.ndarray]:
    """Stored tokens [N, V, 1 + g0^2, D] -> per grid g: camera token + patch tokens pooled to g x g, flat."""
    t = torch.from_numpy(tokens.astype(np.float32))
    N, V, T, D = t.shape
    side = int(round((T - 1) ** 0.5))
    patches = t[:, :, 1:].reshape(N * V, side, side, D).permute(0, 3, 1, 2)
    out = {}
    for g in grids:
        pooled = nn.functional.adaptive_avg_pool2d(patches, g).reshape(N, V, D, g * g).transpose(-1, -2)
        out[f"grid{g}"] = torch.cat((t[:, :, :1], pooled), dim=2).reshape(N, -1).numpy()
    return out
