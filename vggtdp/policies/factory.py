"""A method's policy from params: its observation encoder (vggtdp/methods/<name>/modeling.py, built from its
config object) under the one diffusion policy, or the method's own policy where it is none (VINN's lookup:
`Method.policy_class`). The trainer, evaluator and stages call `build_policy` and never branch on the method."""

from __future__ import annotations

from vggtdp import methods
from vggtdp.config import Params
from vggtdp.data.sequence import WindowDataset
from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp.policies.lookup import LookupPolicy


def build_policy(method: str, params: Params, data: WindowDataset) -> DiffusionPolicy | LookupPolicy:
    p, cfg = params.policy, params.method(method)
    if (own := methods.get(method).policy_class()) is not None:
        return own.from_config(cfg, p, data)
    encoder = methods.get(method).encoder_class().from_config(cfg, p.n_obs_steps, data)
    return DiffusionPolicy(
        encoder, action_dim=4, horizon=p.horizon, n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps,
        down_dims=tuple(p.down_dims), kernel_size=p.kernel_size, n_groups=p.n_groups,
        diffusion_step_embed_dim=p.diffusion_step_embed_dim, num_train_timesteps=p.num_train_timesteps,
        num_inference_steps=p.num_inference_steps, beta_schedule=p.beta_schedule, clip_sample=p.clip_sample,
        prediction_type=p.prediction_type)
