"""The state policy: the ceiling the visual methods are measured against."""

from dataclasses import dataclass

from vggtdp.checks import at_least
from vggtdp.methods import register


def _encoder_class():
    from vggtdp.policies.obs_encoders import LowDimEncoder

    return LowDimEncoder


def _build(cfg, n_obs_steps, data):
    return _encoder_class()(n_obs_steps=n_obs_steps, state_dim=data.arrays["state"].shape[-1],
                            feature_dim=cfg.feature_dim, keys=("state",))


# no image is read; the closed loop renders one camera only because an env needs one
@register("state", obs_keys=("state",), build_encoder=_build, encoder_class=_encoder_class,
          cameras=lambda params: list(params.env.cameras[:1]))
@dataclass
class StateMethodConfig:
    """The ceiling the visual methods are measured against: MetaWorld's full 39-d state (object and goal
    positions included) through an MLP per frame, on the same U-Net, trainer and evaluator."""

    feature_dim: int = 64

    def __post_init__(self):
        at_least("methods.state.feature_dim", self.feature_dim, 1)
