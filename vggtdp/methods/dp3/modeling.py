"""3D Diffusion Policy's encoder (Ze et al. 2024), trained from scratch with the policy: a PointNet without
T-Nets (per-point Linear-LayerNorm-ReLU 3 -> 64 -> 128 -> 256, max over points, Linear 256 -> 64 + LayerNorm)
and a state MLP 11 -> 64 -> 64.
"""

from __future__ import annotations

import torch
from torch import nn

from vggtdp.methods.dp3.configuration import DP3Config
from vggtdp.policies.encoders import ObservationEncoder, state_vector, window


class DP3PointEncoder(ObservationEncoder):
    """3D Diffusion Policy's encoder (DP3Encoder with PointNetEncoderXYZ, layernorm + final layernorm).

    obs["point_cloud"] [B, To, P, 3] (or [B, To, P, 6] xyzrgb: rgb dropped unless use_rgb);
    obs["proprio"] [B, To, 10] and obs["gripper"] [B, To, 1], normalised by the policy.

    Per frame: per-point MLP -> max over points (so the order of the points does not matter) ->
    Linear + LayerNorm -> [out_dim]; state -> MLP -> [state_feature_dim]. The condition is both, for
    every frame, flattened: output_dim = To * (out_dim + state_feature_dim).

    DP3 also min-max normalises the point cloud per coordinate; `normalize_points=True` does so too, by
    listing "point_cloud" in normalized_keys (the policy's normalizer must then be fitted on it).
    """

    name = "dp3"
    config_class = DP3Config

    def __init__(self, config: DP3Config, *, n_obs_steps: int, state_dim: int = 11):
        super().__init__()
        self.hparams = self._config_hparams(config, n_obs_steps=n_obs_steps, state_dim=state_dim)
        out_dim, state_feature_dim, use_rgb = config.out_dim, config.state_feature_dim, config.use_rgb
        normalize_points = config.normalize_points
        self.n_obs_steps, self.state_dim, self.use_rgb = n_obs_steps, state_dim, use_rgb
        self.point_dim = 6 if use_rgb else 3
        self.normalized_keys = (("point_cloud",) if normalize_points else ()) + ("proprio", "gripper")
        self.output_dim = n_obs_steps * (out_dim + state_feature_dim)
        layers, previous = [], self.point_dim
        for width in (64, 128, 256):
            layers += [nn.Linear(previous, width), nn.LayerNorm(width), nn.ReLU()]
            previous = width
        self.point_mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(previous, out_dim), nn.LayerNorm(out_dim))
        self.state_mlp = nn.Sequential(nn.Linear(state_dim, state_feature_dim), nn.ReLU(),
                                       nn.Linear(state_feature_dim, state_feature_dim))

    @classmethod
    def from_config(cls, config, n_obs_steps, data):
        return cls(config, n_obs_steps=n_obs_steps)

    def encode(self, obs, with_aux=True):
        points = window(obs, "point_cloud", self.n_obs_steps)
        if points.ndim != 4 or points.shape[-1] not in (3, 6) or points.shape[-1] < self.point_dim:
            need = "[B, To, P, 6] (xyzrgb, use_rgb)" if self.use_rgb else "[B, To, P, 3 or 6]"
            raise ValueError(f"obs['point_cloud'] must be {need}, got {tuple(points.shape)}")
        points = points[..., :self.point_dim].to(self.projection[0].weight.dtype)
        point_feature = self.projection(self.point_mlp(points).amax(dim=2))  # [B, To, out_dim]
        state = state_vector(obs, ("proprio", "gripper"), self.n_obs_steps, self.state_dim)
        return torch.cat([point_feature, self.state_mlp(state)], dim=-1).flatten(1), {}
