"""Diffusion Policy (DP): an image encoder trained end to end, a ResNet-18 (GroupNorm) per camera."""

from dataclasses import dataclass, field
from typing import Literal

from vggtdp.checks import at_least, check, check_cameras
from vggtdp.methods import register


def _encoder_class():
    from vggtdp.policies.baseline_encoders import DPImageEncoder

    return DPImageEncoder


def _build(cfg, n_obs_steps, data):
    rgb = data.arrays["rgb"]  # [N, V, H, W, 3]
    return _encoder_class()(
        n_views=rgb.shape[1], n_obs_steps=n_obs_steps, image_size=rgb.shape[2], feature_dim=cfg.feature_dim,
        pool=cfg.pool, num_keypoints=cfg.num_keypoints, crop_ratio=cfg.crop_ratio,
        share_backbone=cfg.share_backbone, widths=tuple(cfg.widths))


@register("dp", obs_keys=("rgb", "proprio", "gripper"), build_encoder=_build, encoder_class=_encoder_class,
          cameras=lambda params: list(params.method("dp").cameras or params.env.cameras))
@dataclass
class DPMethodConfig:
    """Diffusion Policy's image encoder, trained end to end: a ResNet-18 (GroupNorm) per camera."""

    cameras: list[str] | None = None  # null: env.cameras
    feature_dim: int = 64
    pool: Literal["spatial_softmax", "avg"] = "spatial_softmax"
    num_keypoints: int = 32
    crop_ratio: float = 0.9  # random crops of this fraction of the image in training, centre crop in eval
    widths: list[int] = field(default_factory=lambda: [64, 128, 256, 512])  # ResNet-18's
    share_backbone: bool = False

    def __post_init__(self):
        if self.cameras is not None:
            check_cameras("methods.dp.cameras", self.cameras)
        check(0.5 <= self.crop_ratio <= 1.0, "methods.dp.crop_ratio", self.crop_ratio, "must be in [0.5, 1]")
        check(len(self.widths) > 0 and all(w >= 1 for w in self.widths), "methods.dp.widths", self.widths,
              "must be a non-empty list of channel counts")
        at_least("methods.dp.feature_dim", self.feature_dim, 1)
        at_least("methods.dp.num_keypoints", self.num_keypoints, 1)
