"""Diffusion policies: the method, separate from the task data. One DiffusionPolicy (1D FiLM U-Net +
DDIM, normalizer inside) with a swappable observation encoder, one per method (vggtdp.methods)."""

# every method's encoder, imported with the package: a stage that builds policies depends on them all
from vggtdp.policies import baseline_encoders  # noqa: F401
from vggtdp.policies.diffusion import (
    DiffusionPolicy,
    load_policy,
    policy_from_checkpoint_dict,
    policy_from_hparams,
    save_policy,
)
from vggtdp.policies.normalizer import MinMaxNormalizer, NormalizerDict, NotFittedError
from vggtdp.policies.obs_encoders import (
    LowDimEncoder,
    ObservationEncoder,
    VGGTDPEncoder,
    build_obs_encoder,
)
from vggtdp.policies.unet import ConditionalUnet1D

__all__ = [
    "ConditionalUnet1D", "DiffusionPolicy", "LowDimEncoder", "MinMaxNormalizer",
    "NormalizerDict", "NotFittedError", "ObservationEncoder", "VGGTDPEncoder", "build_obs_encoder",
    "load_policy", "policy_from_checkpoint_dict", "policy_from_hparams",
    "save_policy",
]
