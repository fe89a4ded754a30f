"""Linear probe: do frozen aggregator tokens carry the scene's geometry?

Expert rollouts of one task (stick-pull by default) are rendered from the pipeline's cameras; a ridge
regression from frozen features to the end-effector and object positions is fitted on the frames of
a few episodes and scored (R^2) on the frames of other episodes (other object configurations).
Features: per view the camera token and the patch tokens average-pooled to a g x g layout,
concatenated over the views (last layer, views encoded jointly as the tokens stage does); the
raw-pixel baseline uses each view resized to s x s. The grid g and size s (from `token_grids` and
`pixel_sizes`) are chosen per target by cross-validation on the training episodes.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from vggtdp.config import EnvConfig, ProbeConfig
from vggtdp.envs.metaworld_env import MetaWorldEnv

# MetaWorld's 39-d state: hand xyz at 0:3, first object xyz at 4:7, second object xyz at 11:14.
TARGETS = {"end_effector": slice(0, 3), "object_1": slice(4, 7), "object_2": slice(11, 14)}
RIDGE_LAMBDAS = tuple(10.0 ** k for k in range(-4, 6))


def collect_probe_frames(cfg: ProbeConfig, image_size: int, *, progress: bool = True):
    """Expert rollouts -> images [N, V, H, W, 3] uint8, targets {name: [N, 3]}, episode id [N]."""
    env = MetaWorldEnv(cfg.task, EnvConfig(cameras=list(cfg.cameras), image_size=image_size), render=True,
                       depth=False)
    images, states, episodes = [], [], []
    n_episodes = cfg.train_episodes + cfg.test_episodes
    try:
        for e in tqdm(range(n_episodes), desc="probe rollouts", unit="episode", disable=not progress):
            obs = env.reset(cfg.seed + e)
            for step in range(cfg.max_steps):
                if step % cfg.frame_stride == 0:
                    images.append(np.stack([obs.rgb[c] for c in cfg.cameras]))
                    states.append(obs.state)
                    episodes.append(e)
                obs, _, _, _ = env.step(env.expert_action(), render=(step + 1) % cfg.frame_stride == 0)
    finally:
        env.close()
    states = np.stack(states)
    return np.stack(images), {k: states[:, s] for k, s in TARGETS.items()}, np.asarray(episodes)


@torch.no_grad()
@torch.no_grad()
def token_features(aggregator, images: np.ndarray, grids, batch_size: int = 16) -> dict[str, np.ndarray]:
    """[N, V, H, W, 3] uint8 -> {"grid<g>": [N, V * (1 + g^2) * 2C]} for each g in `grids`: last-layer
    tokens of the V views encoded jointly (once), the patch tokens average-pooled to g x g."""
    feats = {f"grid{g}": [] for g in grids}
    aggregator.eval()
    for start in range(0, len(images), batch_size):
        x = torch.from_numpy(images[start:start + batch_size]).permute(0, 1, 4, 2, 3).float() / 255.0
        layers, first_patch = aggregator(x, last_only=True)
        tokens = layers[-1].float()  # [B, V, P, 2C]
        B, V, _, C = tokens.shape
        rows = x.shape[-1] // aggregator.patch_size
        patches = tokens[:, :, first_patch:].reshape(B * V, rows, rows, C).permute(0, 3, 1, 2)
        for g in grids:
            pooled = F.adaptive_avg_pool2d(patches, g).reshape(B, V, C, g * g).transpose(-1, -2)
            feats[f"grid{g}"].append(torch.cat((tokens[:, :, :1], pooled), dim=2).reshape(B, -1).numpy())
    return {name: np.concatenate(parts) for name, parts in feats.items()}


def pixel_features(images: np.ndarray, size: int) -> np.ndarray:
    x = torch.from_numpy(images).permute(0, 1, 4, 2, 3).float() / 255.0
    small = F.interpolate(x.flatten(0, 1), size=(size, size), mode="area")
    return small.reshape(len(x), -1).numpy()


def ridge_fit(X: np.ndarray, Y: np.ndarray, lam: float):
    """Ridge in dual form (few frames, many features), lambda scaled by the feature count: a predictor."""
    mean_x, std_x = X.mean(0), X.std(0) + 1e-6
    mean_y = Y.mean(0)
    Xs = (X - mean_x) / std_x
    K = Xs @ Xs.T
    alpha = np.linalg.solve(K + lam * X.shape[1] / 1000.0 * np.eye(len(X)), Y - mean_y)
    weights = Xs.T @ alpha
    return lambda Z: ((Z - mean_x) / std_x) @ weights + mean_y


def r2_score(Y: np.ndarray, P: np.ndarray) -> float:
    """Mean over output columns of 1 - SSE/SST."""
    sse = ((Y - P) ** 2).sum(0)
    sst = ((Y - Y.mean(0)) ** 2).sum(0)
    return float(np.mean(1 - sse / np.maximum(sst, 1e-12)))


def ridge_probe(feature_sets: dict[str, np.ndarray], targets: dict, episodes: np.ndarray,
                train_episodes: int) -> dict:
    """Fit on episodes < train_episodes, score R^2 on the rest. Per target, the feature setting (e.g. the
    token grid or pixel size) and the ridge lambda are chosen together by leave-one-episode-out error on
    the training episodes only, so every feature type gets its best setting without seeing the test set."""
    train, test = episodes < train_episodes, episodes >= train_episodes
    train_ids = np.unique(episodes[train])
    train_idx = np.flatnonzero(train)
    if len(train_ids) >= 2:
        folds = [(train & (episodes != e), episodes == e) for e in train_ids]
    else:  # one training episode: validate on its second half
        half = train_idx[len(train_idx) // 2:]
        fit = np.zeros_like(train)
        fit[np.setdiff1d(train_idx, half)] = True
        val = np.zeros_like(train)
        val[half] = True
        folds = [(fit, val)]
    sets = {name: X.astype(np.float64) for name, X in feature_sets.items()}
    results = {}
    for name, Y in targets.items():
        Y = Y.astype(np.float64)

        def cv_error(choice):
            X = sets[choice[0]]
            return float(np.mean([((ridge_fit(X[f], Y[f], choice[1])(X[v]) - Y[v]) ** 2).mean() for f, v in folds]))

        setting, lam = min(((k, lam) for k in sets for lam in RIDGE_LAMBDAS), key=cv_error)
        predict = ridge_fit(sets[setting][train], Y[train], lam)
        results[name] = {"r2": r2_score(Y[test], predict(sets[setting][test])), "lambda": lam, "setting": setting}
    results["mean_r2"] = float(np.mean([results[k]["r2"] for k in targets]))
    results["train_frames"], results["test_frames"] = int(train.sum()), int(test.sum())
    return results
