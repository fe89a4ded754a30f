"""Diffusion policies: the method, separate from the task data. One DiffusionPolicy (1D FiLM U-Net +
DDIM, normalizer inside) with a swappable observation encoder registered by name."""

from vggtdp.policies import baseline_encoders  # noqa: F401  (registers "dp" and "dp3")
from vggtdp.policies.diffusion import (
    DiffusionPolicy,
    load_policy,
    policy_from_checkpoint_dict,
    policy_from_hparams,
    save_policy,
)
from vggtdp.policies.normalizer import MinMaxNormalizer, NormalizerDict, NotFittedError
from vggtdp.policies.obs_encoders import (
    OBS_ENCODERS,
    LowDimEncoder,
    ObservationEncoder,
    VGGTDPEncoder,
    build_obs_encoder,
    register_obs_encoder,
)
from vggtdp.policies.unet import ConditionalUnet1D

__all__ = [
    "OBS_ENCODERS", "ConditionalUnet1D", "DiffusionPolicy", "LowDimEncoder", "MinMaxNormalizer",
    "NormalizerDict", "NotFittedError", "ObservationEncoder", "VGGTDPEncoder", "build_obs_encoder",
    "load_policy", "policy_from_checkpoint_dict", "policy_from_hparams", "register_obs_encoder",
    "save_policy",
]
