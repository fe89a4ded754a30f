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
from vggtdp.policies.obs_encoders import ObservationEncoder, VGGTDPEncoder


@dataclass(frozen=True)
class Method:
    obs_keys: tuple[str, ...]  # what the dataset must provide ("tokens" comes from the token store)
    build_encoder: Callable[[object, int, WindowDataset], ObservationEncoder]  # (method cfg, n_obs_steps, data)


def _vggt_dp(cfg, n_obs_steps: int, data: WindowDataset) -> ObservationEncoder:
    tokens = data.arrays["tokens"]  # [N, V, 1 + N_p, 2C]
    return VGGTDPEncoder(token_dim=tokens.shape[-1], n_views=tokens.shape[1], n_obs_steps=n_obs_steps,
                         n_patch_tokens=tokens.shape[2] - 1, width=cfg.width, layers=cfg.layers, heads=cfg.heads,
                         condition_dim=cfg.condition_dim, proprio_dim=cfg.proprio_dim, prune_ratio=cfg.prune_ratio,
                         prune_at_inference=cfg.prune_at_inference)


METHODS: dict[str, Method] = {
    "vggt_dp": Method(obs_keys=("tokens", "proprio", "gripper"), build_encoder=_vggt_dp),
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
