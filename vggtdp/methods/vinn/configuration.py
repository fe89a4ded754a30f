"""`methods.vinn`: nearest-neighbour actions on the frozen encoder's pooled tokens (VINN, Pari et al. 2021)."""

from dataclasses import dataclass
from typing import Literal

from vggtdp.checks import at_least, check
from vggtdp.methods import register

@register("vinn", obs_keys=("tokens",), cameras=lambda params: params.encoder_cameras, label="VINN (tokens)")
@dataclass
class VINNConfig:
    """No training: the observation's features (the current frame's tokens, mean-pooled over each view's
    patches, views concatenated, standardised per dimension over the demo frames) against every demo
    frame's; the action chunk is the mean of the k nearest frames' chunks weighted by softmax(-distance /
    temperature), VINN's weighting. What a policy that only recalls its demos scores."""

    k: int = 5  # neighbours averaged (1: the nearest demo frame's own chunk)
    distance: Literal["euclidean", "cosine"] = "euclidean"
    temperature: float = 1.0  # of the softmax over negative distances (VINN: 1); larger: a flatter mean

    def __post_init__(self):
        at_least("methods.vinn.k", self.k, 1)
        check(self.distance in ("euclidean", "cosine"), "methods.vinn.distance", self.distance,
              "must be euclidean or cosine")
        check(self.temperature > 0, "methods.vinn.temperature", self.temperature, "must be > 0")
