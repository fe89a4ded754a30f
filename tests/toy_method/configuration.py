"""`methods.gripper_only`: the toy method's params section."""

from dataclasses import dataclass

from vggtdp.checks import at_least
from vggtdp.methods import register


@register("gripper_only", obs_keys=("proprio", "gripper"), cameras=lambda params: list(params.env.cameras[:1]))
@dataclass
class GripperOnlyConfig:
    feature_dim: int = 8  # the MLP's width and its feature per frame

    def __post_init__(self):
        at_least("methods.gripper_only.feature_dim", self.feature_dim, 1)
