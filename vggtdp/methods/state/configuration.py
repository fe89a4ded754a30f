"""`methods.state`: MetaWorld's full 39-d state through an MLP per frame."""

from dataclasses import dataclass

from vggtdp.checks import at_least
from vggtdp.methods import register


# no image is read; the closed loop renders one camera only because an env needs one
@register("state", obs_keys=("state",), cameras=lambda params: list(params.env.cameras[:1]), label="state (39-d)")
@dataclass
class StateConfig:
    """The ceiling the visual methods are measured against: MetaWorld's full 39-d state (object and goal
    positions included) through an MLP per frame, on the same U-Net, trainer and evaluator."""

    feature_dim: int = 64  # the MLP's width and its feature per frame

    def __post_init__(self):
        at_least("methods.state.feature_dim", self.feature_dim, 1)
