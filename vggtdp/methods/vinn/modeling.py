"""VINN's lookup on the frozen encoder's pooled tokens."""

from __future__ import annotations

from torch import Tensor

from vggtdp.methods.vinn.configuration import VINNConfig
from vggtdp.policies.lookup import LookupPolicy, pooled_tokens


class VINNPolicy(LookupPolicy):
    """The k nearest demo frames by the current frame's tokens, each view's patches averaged, views concatenated."""

    name = "vinn"
    config_class = VINNConfig
    feature_key = "tokens"

    @staticmethod
    def frame_features(frame: Tensor) -> Tensor:
        return pooled_tokens(frame)
