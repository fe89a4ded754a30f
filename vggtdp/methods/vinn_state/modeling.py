"""VINN's lookup on the state vector."""

from __future__ import annotations

from torch import Tensor

from vggtdp.methods.vinn_state.configuration import VINNStateConfig
from vggtdp.policies.lookup import LookupPolicy


class StateVINNPolicy(LookupPolicy):
    """The k nearest demo frames by their 39-d state (standardised per dimension)."""

    name = "vinn_state"
    config_class = VINNStateConfig
    feature_key = "state"

    @staticmethod
    def frame_features(frame: Tensor) -> Tensor:
        return frame.float().flatten(1)
