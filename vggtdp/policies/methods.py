"""Methods by name: which observations a method reads and how its encoder is built from params.

A method is an observation encoder plus its config dataclass (vggtdp.config.METHOD_CONFIGS); the
policy, trainer, evaluator and stages call `build_policy` and never branch on the method.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from vggtdp.config import Params
from vggtdp.data.sequence import WindowDataset
from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp.policies.baseline_encoders import DP3PointEncoder, DPImageEncoder
from vggtdp.policies.obs_encoders import LowDimEncoder, ObservationEncoder, VGGTDPEncoder


@dataclass(frozen=True)
class Method:
    obs_keys: tuple[str, ...]  # what the dataset must provide ("tokens" comes from the token store)
    build_encoder: Callable[[object, int, WindowDataset], ObservationEncoder]  # (method cfg, n_obs_steps, data)
    cameras: Callable[[Params], list[str]]  # the views the method sees (rendered in closed loop)


def _vggt_dp(cfg, n_obs_steps: int, data: WindowDataset) -> ObservationEncoder:
    tokens = data.arrays["tokens"]  # [N, V, 1 + N_p, 2C]
    return VGGTDPEncoder(token_dim=tokens.shape[-1], n_views=tokens.shape[1], n_obs_steps=n_obs_steps,
                         n_patch_tokens=tokens.shape[2] - 1, width=cfg.width, layers=cfg.layers, heads=cfg.heads,
                         condition_dim=cfg.condition_dim, proprio_dim=cfg.proprio_dim, prune_ratio=cfg.prune_ratio,
                         prune_at_inference=cfg.prune_at_inference, token_norm=cfg.token_norm,
                         pool=cfg.pool)


def _dp(cfg, n_obs_steps: int, data: WindowDataset) -> ObservationEncoder:
    rgb = data.arrays["rgb"]  # [N, V, H, W, 3]
    return DPImageEncoder(n_views=rgb.shape[1], n_obs_steps=n_obs_steps, image_size=rgb.shape[2],
                          feature_dim=cfg.feature_dim, pool=cfg.pool, num_keypoints=cfg.num_keypoints,
                          crop_ratio=cfg.crop_ratio, share_backbone=cfg.share_backbone, widths=tuple(cfg.widths))


def _dp3(cfg, n_obs_steps: int, data: WindowDataset) -> ObservationEncoder:
    return DP3PointEncoder(n_obs_steps=n_obs_steps, out_dim=cfg.out_dim, state_feature_dim=cfg.state_feature_dim,
                           use_rgb=cfg.use_rgb)


def _state(cfg, n_obs_steps: int, data: WindowDataset) -> ObservationEncoder:
    return LowDimEncoder(n_obs_steps=n_obs_steps, state_dim=data.arrays["state"].shape[-1],
                         feature_dim=cfg.feature_dim, keys=("state",))


METHODS: dict[str, Method] = {
    "vggt_dp": Method(("tokens", "proprio", "gripper"), _vggt_dp, lambda p: p.encoder_cameras),
    "dp": Method(("rgb", "proprio", "gripper"), _dp, lambda p: list(p.methods["dp"].cameras or p.env.cameras)),
    # DP3 sees no image: the closed loop renders the point-cloud cameras' depth
    "dp3": Method(("point_cloud", "proprio", "gripper"), _dp3, lambda p: list(p.point_cloud.cameras)),
    # no image is read; the closed loop renders one camera only because an env needs one
    "state": Method(("state",), _state, lambda p: list(p.env.cameras[:1])),
}


def build_policy(method: str, params: Params, data: WindowDataset) -> DiffusionPolicy:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {sorted(METHODS)}")
    p, cfg = params.policy, params.methods[method]
    encoder = METHODS[method].build_encoder(cfg, p.n_obs_steps, data)
    return DiffusionPolicy(
        encoder, action_dim=4, horizon=p.horizon, n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps,
        down_dims=tuple(p.down_dims), kernel_size=p.kernel_size, n_groups=p.n_groups,
        diffusion_step_embed_dim=p.diffusion_step_embed_dim, num_train_timesteps=p.num_train_timesteps,
        num_inference_steps=p.num_inference_steps, beta_schedule=p.beta_schedule, clip_sample=p.clip_sample,
        prediction_type=p.prediction_type, proprio_loss_weight=getattr(cfg, "proprio_loss_weight", 0.0))
