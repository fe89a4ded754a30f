"""What a trained policy does with the episode, beyond closed-loop success.

- **Condition probe**: the episode probe (vggtdp.evaluation.probes) on each policy's condition vector,
  the U-Net's whole input besides the noisy actions, from the probe stage's first frames.
- **Open loop** (`open_loop`): the policy on its demos' recorded observations, replanning every
  n_action_steps as in the closed loop, against the demo's actions: per episode, the error of the
  predicted chunks, and whether the first predicted action changes with the episode as the demos' does
  (a policy that ignores the episode predicts the same first action for all of them).
- Closed-loop success from the demo seeds is the eval stage's `demo_seeds`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from vggtdp.data.labels import GOAL, OBJECT, goal_pixel_labels
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.evaluation.probes import encode_frames, episode_targets, ridge_r2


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


@torch.no_grad()
def keypoint_errors(policy, task: str, env_cfg, cameras: list[str], seeds: list[int]) -> dict:
    """A goal-keypoint policy's (methods.vggt_dp.keypoints) first keypoint against the goal's pixel on the first
    frame of new episodes, before any rollout: in each view where the goal is seen, the distance in pixels of the
    rendered views. {"median_px", "mean_px", "p90_px", "views" (the distances), "frames"}."""
    stem = policy.obs_encoder.keypoint_stem
    env = MetaWorldEnv(task, dataclasses.replace(env_cfg, cameras=list(cameras)))
    errors = []
    try:
        for seed in seeds:
            obs = env.reset(seed)
            rgb = torch.from_numpy(np.stack([obs.rgb[c] for c in cameras])).to(policy.device)
            points = stem(rgb)[:, 0].float().cpu().numpy()  # [V, 2]: each view's first keypoint
            for view, cam in enumerate(cameras):
                label = goal_pixel_labels(obs.state[None, GOAL], env.intrinsics[cam], obs.extrinsics[cam][None],
                                          obs.depth[cam][None])[0]
                if label[2]:
                    errors.append(float(np.hypot(*(points[view] - label[:2]))) * env_cfg.image_size / 2)
    finally:
        env.close()
    if not errors:
        return {"median_px": None, "mean_px": None, "p90_px": None, "views": 0, "frames": len(seeds)}
    return {"median_px": float(np.median(errors)), "mean_px": float(np.mean(errors)),
            "p90_px": float(np.percentile(errors, 90)), "views": len(errors), "frames": len(seeds)}


@torch.no_grad()
def goal_estimate_errors(policy, encoder, task: str, env_cfg, cameras: list[str], seeds: list[int]) -> dict:
    """A goal-estimator policy's (methods.vggt_dp.goal_estimator) estimate of the goal against the true goal on the
    first frame of new episodes, before any rollout, encoded by the closed loop's `encoder`: {"median_cm", "mean_cm",
    "p90_cm", "frames", "validation_cm" (the estimator's own 5-fold figure on what it was fitted on)}; with
    methods.vggt_dp.estimate_object the same of the object's estimate under "object"."""
    goal = policy.obs_encoder.goal
    env = MetaWorldEnv(task, dataclasses.replace(env_cfg, cameras=list(cameras)), depth=False)
    rgb, truth = [], []
    try:
        for seed in seeds:
            obs = env.reset(seed)
            rgb.append(np.stack([obs.rgb[c] for c in cameras]))
            truth.append(np.concatenate([obs.state[GOAL], obs.state[OBJECT]]))
    finally:
        env.close()
    tokens = torch.from_numpy(encode_frames(encoder, np.stack(rgb))).to(goal.weight.device)
    estimate, truth = goal.metres(goal(tokens)).cpu().numpy(), np.stack(truth)

    def errors(columns: slice, validation) -> dict:
        cm = np.linalg.norm(estimate[:, columns] - truth[:, columns], axis=1) * 100
        return {"median_cm": float(np.median(cm)), "mean_cm": float(cm.mean()), "p90_cm": float(np.percentile(cm, 90)),
                "frames": len(seeds), "validation_cm": float(validation) * 100}

    out = errors(slice(0, 3), goal.validation_error_m)
    if goal.n_outputs > 3:
        out["object"] = errors(slice(3, 6), goal.object_validation_error_m)
    return out
