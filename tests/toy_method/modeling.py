"""The toy method's encoder: proprio + gripper of each frame through an MLP."""

from tests.toy_method.configuration import GripperOnlyConfig
from vggtdp.policies.encoders import ObservationEncoder, mlp, state_vector


class GripperOnlyEncoder(ObservationEncoder):
    name = "gripper_only"
    config_class = GripperOnlyConfig
    normalized_keys = ("proprio", "gripper")

    def __init__(self, config: GripperOnlyConfig, *, n_obs_steps: int):
        super().__init__()
        self.hparams = self._config_hparams(config, n_obs_steps=n_obs_steps)
        self.n_obs_steps, self.output_dim = n_obs_steps, n_obs_steps * config.feature_dim
        self.state_mlp = mlp(11, config.feature_dim, config.feature_dim)

    @classmethod
    def from_config(cls, config, n_obs_steps, data):
        return cls(config, n_obs_steps=n_obs_steps)

    def encode(self, obs, with_aux=True):
        return self.state_mlp(state_vector(obs, self.normalized_keys, self.n_obs_steps, 11)).flatten(1), {}
