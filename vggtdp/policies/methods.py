"""A method's policy from params: its observation encoder (declared in vggtdp.methods) under the one
diffusion policy. The trainer, evaluator and stages call `build_policy` and never branch on the method.
"""

from __future__ import annotations

from vggtdp.config import Params
from vggtdp.data.sequence import WindowDataset
from vggtdp.methods import METHODS  # the stages import it from here too
from vggtdp.policies.diffusion import DiffusionPolicy


def build_policy(method: str, params: Params, data: WindowDataset) -> DiffusionPolicy:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {sorted(METHODS)}")
    p, cfg = params.policy, params.method(method)
    encoder = METHODS[method].build_encoder(cfg, p.n_obs_steps, data)
    return DiffusionPolicy(
        encoder, action_dim=4, horizon=p.horizon, n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps,
        down_dims=tuple(p.down_dims), kernel_size=p.kernel_size, n_groups=p.n_groups,
        diffusion_step_embed_dim=p.diffusion_step_embed_dim, num_train_timesteps=p.num_train_timesteps,
        num_inference_steps=p.num_inference_steps, beta_schedule=p.beta_schedule, clip_sample=p.clip_sample,
        prediction_type=p.prediction_type, proprio_loss_weight=getattr(cfg, "proprio_loss_weight", 0.0))
