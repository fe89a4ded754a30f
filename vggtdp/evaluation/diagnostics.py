"""Where is the episode's information lost between pixels and actions?

Three checks, cheap enough to run on every change (the `diagnose@<task>` stage runs them for every method):

- **Episode probe** (`episode_probe`): first frames of many episodes (new seeds, nothing else in
  common with the demos), from which a regression must recover what differs between episodes: the
  object and goal positions of MetaWorld's state. Fitted on some episodes, scored (R^2) on the others,
  from the frozen features (VGGT tokens, raw pixels, tokens of a random-weight aggregator; a ridge
  probe and one shaped like VGGT-DP's projector) and from each trained policy's condition vector, the
  U-Net's whole input besides the noisy actions. Information the tokens have and the condition lacks
  was lost in the projector.
- **Open loop** (`open_loop`): each trained policy on its demos' recorded observations, replanning
  every n_action_steps as in the closed loop, against the demo's actions: per episode, the error of
  the predicted chunks, and whether the first predicted action changes with the episode as the
  demos' does (a policy that ignores the episode predicts the same first action for all of them).
- Closed-loop success from the demo seeds is the eval stage's `demo_seeds`.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from vggtdp.config import EnvConfig, PointCloudConfig
from vggtdp.pretraining.probe import RIDGE_LAMBDAS, _ridge_fit, pixel_features, r2_score

# What differs between episodes, in MetaWorld's 39-d state: the first object's and the goal's position.
EPISODE_TARGETS = {"object": slice(4, 7), "goal": slice(36, 39)}


def first_frames(task: str, env_cfg: EnvConfig, seeds: list[int], point_cloud: PointCloudConfig | None = None,
                 progress: bool = True) -> dict[str, np.ndarray]:
    """Reset to each seed and observe once: {"rgb": [N, V, H, W, 3] (env_cfg.cameras), "state",
    "proprio", "gripper", ("point_cloud")}, one row per episode."""
    from vggtdp.envs.metaworld_env import MetaWorldEnv

    env = MetaWorldEnv(task, env_cfg, point_cloud, depth=False)
    rows: dict[str, list] = {"rgb": [], "state": [], "proprio": [], "gripper": []}
    if point_cloud is not None:
        rows["point_cloud"] = []
    try:
        for seed in tqdm(seeds, desc=f"first frames {task}", unit="episode", disable=not progress):
            obs = env.reset(seed)
            rows["rgb"].append(np.stack([obs.rgb[c] for c in env_cfg.cameras]))
            for key in ("state", "proprio", "gripper"):
                rows[key].append(getattr(obs, key))
            if point_cloud is not None:
                rows["point_cloud"].append(obs.point_cloud)
    finally:
        env.close()
    return {k: np.stack(v) for k, v in rows.items()}


def marker_pixels(env, site: str = "goal", threshold: int = 8) -> dict[str, int]:
    """Pixels per camera that the `site` marker (MetaWorld draws the goal as a small sphere) covers in the
    env's current frame: the pixels whose colour changes by more than `threshold` (of 255) when the
    marker is hidden. A goal no pixel shows cannot be known by a visual method; one of a few pixels can,
    but a probe on pooled features will not find it."""
    names = [env.model.site(i).name for i in range(env.model.nsite)]
    if site not in names:
        raise KeyError(f"{env.task} has no site {site!r}; its sites: {names}")
    shown = env.rig.render(env.data, depth=False)
    with hidden(env.model.site(site).rgba):
        without = env.rig.render(env.data, depth=False)
    return {c: changed_pixels(shown[c].rgb, without[c].rgb, threshold) for c in shown}


@contextlib.contextmanager
def hidden(rgba: np.ndarray):
    """A site or geom drawn invisible inside the block (alpha 0), given its model rgba array, e.g.
    `env.model.site("goal").rgba`; the alpha comes back however the block ends."""
    alpha, rgba[3] = float(rgba[3]), 0.0
    try:
        yield
    finally:
        rgba[3] = alpha


def changed_pixels(rgb: np.ndarray, other: np.ndarray, threshold: int = 8) -> int:
    """Pixels of two uint8 [H, W, 3] images whose colour differs by more than `threshold` (of 255) in a channel."""
    return int((np.abs(rgb.astype(np.int16) - other).max(-1) > threshold).sum())


@torch.no_grad()
def encode_frames(encoder, rgb: np.ndarray, batch_size: int = 32) -> np.ndarray:
    """[N, V, H, W, 3] uint8 -> tokens [N, V, T, D] in fp16, as the token store keeps them."""
    return np.concatenate([encoder.encode_for_storage(torch.from_numpy(rgb[i:i + batch_size])).cpu().numpy()
                           for i in range(0, len(rgb), batch_size)])


def episode_targets(states: np.ndarray) -> dict[str, np.ndarray]:
    """{name: [N, d]} of the target coordinates that vary between episodes (constant ones say nothing)."""
    out = {}
    for name, cols in EPISODE_TARGETS.items():
        values = states[:, cols]
        varying = values.std(0) > 1e-6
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
            return float(np.mean([((_ridge_fit(X[fold_of != f], Y[:n_train][fold_of != f], choice[1])(X[fold_of == f])
                                    - Y[:n_train][fold_of == f]) ** 2).mean() for f in range(folds)]))

        setting, lam = min(((k, lam) for k in sets for lam in RIDGE_LAMBDAS), key=cv_error)
        predict = _ridge_fit(sets[setting][:n_train], Y[:n_train], lam)
        out[name] = round(r2_score(Y[n_train:], predict(sets[setting][n_train:])), 4)
    return out


class _ProjectorProbe(nn.Module):
    """VGGT-DP's projector (Linear in, view and token-type embeddings, Transformer, mean pool, MLP) with a
    linear read-out: can a model of the policy's shape pull the targets out of the tokens?"""

    def __init__(self, token_shape: tuple[int, int, int], out_dim: int, **projector):
        super().__init__()
        from vggtdp.policies.obs_encoders import VGGTDPEncoder

        n_views, n_tokens, token_dim = token_shape
        self.encoder = VGGTDPEncoder(token_dim, n_views, n_obs_steps=1, n_patch_tokens=n_tokens - 1,
                                     prune_ratio=0.0, **projector)
        self.head = nn.Linear(self.encoder.condition_mlp[-1].out_features, out_dim)

    def forward(self, tokens):  # [B, V, T, D]
        return self.head(self.encoder.visual_condition(tokens[:, None])[:, 0])


def projector_r2(tokens: np.ndarray, targets: dict[str, np.ndarray], n_train: int, *, steps: int = 300,
                 width: int = 128, layers: int = 2, heads: int = 4, token_norm: str = "none", pool: str = "mean",
                 seed: int = 0) -> dict:
    """Train a projector-shaped probe on the first n_train episodes' tokens [N, V, T, D] -> R^2 on the rest."""
    torch.manual_seed(seed)
    names = list(targets)
    Y = np.concatenate([targets[n] for n in names], axis=1).astype(np.float32)
    mean, std = Y[:n_train].mean(0), Y[:n_train].std(0) + 1e-8
    x = torch.from_numpy(tokens.astype(np.float32))
    y = torch.from_numpy((Y - mean) / std)
    model = _ProjectorProbe(tuple(x.shape[1:]), y.shape[1], width=width, layers=layers, heads=heads,
                            token_norm=token_norm, pool=pool)
    model.encoder.fit({"tokens": x[:n_train]})
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(seed)
    model.train()
    for _ in range(steps):
        batch = torch.randint(0, n_train, (min(32, n_train),), generator=generator)
        loss = nn.functional.mse_loss(model(x[batch]), y[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        pred = model(x[n_train:]).numpy() * std + mean
    out, col = {}, 0
    for name in names:
        d = targets[name].shape[1]
        out[name] = round(r2_score(Y[n_train:, col:col + d], pred[:, col:col + d]), 4)
        col += d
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


@torch.no_grad()
def condition_vectors(policy, obs: dict[str, torch.Tensor], batch_size: int = 64) -> np.ndarray:
    """The policy's condition (the U-Net's global cond) for single-frame observations {key: [N, ...]},
    each repeated over the n_obs_steps window as the closed loop pads an episode's start."""
    policy.eval()
    n = len(next(iter(obs.values())))
    out = []
    for start in range(0, n, batch_size):
        window = {k: v[start:start + batch_size, None].expand(-1, policy.n_obs_steps, *v.shape[1:]).to(policy.device)
                  for k, v in obs.items()}
        out.append(policy.obs_encoder(policy._prepare_obs(window)).float().cpu().numpy())
    return np.concatenate(out)


@torch.no_grad()
def open_loop(policy, data, episode_ends: np.ndarray, sample_seed: int = 0) -> dict:
    """The policy on each demo's recorded observations at its replanning steps (0, n_action_steps, ...),
    against the demo's next n_action_steps actions. Per episode: mean absolute error of the chunks (action
    units, [-1, 1]); over episodes: the spread (std across episodes) of the first predicted action against
    the demos' own first-action spread."""
    policy.eval()
    n_act, start = policy.n_action_steps, policy.n_obs_steps - 1
    generator = torch.Generator(device=policy.device).manual_seed(sample_seed)
    errors, first_pred, first_demo = [], [], []
    window_at: dict[int, int] = {}  # frame t -> a window whose first executed action is t's
    for i, t in enumerate(data.windows[:, start].tolist()):
        window_at.setdefault(t, i)
    begin = 0
    for end in episode_ends.tolist():
        plan = [window_at[t] for t in range(begin, end, n_act) if t in window_at]  # not the last few steps
        batch = data.batch(torch.tensor(plan))
        pred = policy.predict_action({k: v.to(policy.device) for k, v in batch["obs"].items()},
                                     generator=generator)["action"].cpu()
        demo = batch["action"][:, start:start + n_act]
        errors.append(float((pred - demo).abs().mean()))
        first_pred.append(pred[0, 0].numpy())
        first_demo.append(demo[0, 0].numpy())
        begin = end
    first_pred, first_demo = np.stack(first_pred), np.stack(first_demo)
    return {"chunk_mae_per_episode": [round(e, 4) for e in errors], "chunk_mae": round(float(np.mean(errors)), 4),
            "first_action_spread": round(float(first_pred.std(0).mean()), 4),
            "demo_first_action_spread": round(float(first_demo.std(0).mean()), 4),
            "first_actions": np.round(first_pred, 3).tolist()}



def policy_diagnostics(policy, obs_keys: tuple[str, ...], data, episode_ends: np.ndarray, frames: dict[str, np.ndarray],
                       n_train: int, *, env_cameras: list[str], cameras: list[str], encoder=None) -> dict:
    """Open loop on the policy's demos (`data`, a WindowDataset) and the episode probe of its condition on
    the probe stage's first frames (rgb of `env_cameras`; the method sees `cameras`)."""
    views = [env_cameras.index(c) for c in cameras]
    obs = {"proprio": frames["proprio"], "gripper": frames["gripper"], "state": frames["state"],
           "rgb": frames["rgb"][:, views]}
    if "point_cloud" in frames:
        obs["point_cloud"] = frames["point_cloud"]
    if "tokens" in obs_keys:
        obs["tokens"] = encode_frames(encoder, obs["rgb"])
    obs = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in obs.items() if k in obs_keys}
    condition = condition_vectors(policy, obs)
    return {"open_loop": open_loop(policy, data, episode_ends),
            "condition_probe": ridge_r2({"condition": condition}, episode_targets(frames["state"]), n_train)}
