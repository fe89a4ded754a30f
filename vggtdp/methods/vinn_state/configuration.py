"""`methods.vinn_state`: nearest-neighbour actions on MetaWorld's 39-d state (the state policy's input)."""

from dataclasses import dataclass
from typing import Literal

from vggtdp.checks import at_least, check
from vggtdp.methods import register


# no image is read; the closed loop renders one camera only because an env needs one
@register("vinn_state", obs_keys=("state",), cameras=lambda params: list(params.env.cameras[:1]),
          label="VINN (state)")
@dataclass
class VINNStateConfig:
    """VINN's lookup (methods.vinn) on the current frame's 39-d state instead of tokens: object and goal
    positions included, standardised per dimension over the demo frames."""

    k: int = 5  # neighbours averaged (1: the nearest demo frame's own chunk)
    distance: Literal["euclidean", "cosine"] = "euclidean"
    temperature: float = 1.0  # of the softmax over negative distances (VINN: 1)

    def __post_init__(self):
        at_least("methods.vinn_state.k", self.k, 1)
        check(self.distance in ("euclidean", "cosine"), "methods.vinn_state.distance", self.distance,
              "must be euclidean or cosine")
        check(self.temperature > 0, "methods.vinn_state.temperature", self.temperature, "must be > 0")
