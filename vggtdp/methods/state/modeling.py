"""The state policy's encoder: each frame's state vector through an MLP."""

from __future__ import annotations

from vggtdp.methods.state.configuration import StateConfig
from vggtdp.policies.encoders import ObservationEncoder, mlp, state_vector


class LowDimEncoder(ObservationEncoder):
    """Low-dimensional encoder: each frame's state (the state method's "state"; by default proprio + gripper)
    through an MLP to [feature_dim]; output_dim = To * feature_dim."""

    name = "state"
    config_class = StateConfig

    def __init__(self, config: StateConfig, *, n_obs_steps: int, state_dim: int = 11,
                 keys: tuple[str, ...] = ("proprio", "gripper")):
        super().__init__()
        self.hparams = self._config_hparams(config, n_obs_steps=n_obs_steps, state_dim=state_dim, keys=list(keys))
        self.n_obs_steps, self.state_dim, self.keys = n_obs_steps, state_dim, tuple(keys)
        self.normalized_keys = self.keys
        self.output_dim = n_obs_steps * config.feature_dim
        self.state_mlp = mlp(state_dim, config.feature_dim, config.feature_dim)

    @classmethod
    def from_config(cls, config, n_obs_steps, data):
        return cls(config, n_obs_steps=n_obs_steps, state_dim=data.arrays["state"].shape[-1], keys=("state",))

    def encode(self, obs, with_aux=True):
        state = state_vector(obs, self.keys, self.n_obs_steps, self.state_dim)
        return self.state_mlp(state).flatten(1), {}
