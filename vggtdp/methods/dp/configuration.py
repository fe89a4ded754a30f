"""`methods.dp`: Diffusion Policy's image encoder, trained end to end."""

from dataclasses import dataclass, field
from typing import Literal

from vggtdp.checks import at_least, check, check_cameras
from vggtdp.methods import register


@register("dp", obs_keys=("rgb", "proprio", "gripper"),
          cameras=lambda params: list(params.methods["dp"].cameras or params.env.cameras))
@dataclass
class DPConfig:
    """Diffusion Policy's image encoder, trained end to end: a ResNet-18 (GroupNorm) per camera."""

    cameras: list[str] | None = None  # the views it reads (null: env.cameras)
    feature_dim: int = 64  # each camera's feature per frame
    pool: Literal["spatial_softmax", "avg"] = "spatial_softmax"  # the feature map -> keypoints, or its mean
    num_keypoints: int = 32  # spatial softmax's keypoints per camera
    crop_ratio: float = 0.9  # random crops of this fraction of the image in training, centre crop in eval
    widths: list[int] = field(default_factory=lambda: [64, 128, 256, 512])  # channels per stage (ResNet-18's)
    share_backbone: bool = False  # one network for every camera (DP's share_rgb_model)

    def __post_init__(self):
        if self.cameras is not None:
            check_cameras("methods.dp.cameras", self.cameras)
        check(0.5 <= self.crop_ratio <= 1.0, "methods.dp.crop_ratio", self.crop_ratio, "must be in [0.5, 1]")
        check(len(self.widths) > 0 and all(w >= 1 for w in self.widths), "methods.dp.widths", self.widths,
              "must be a non-empty list of channel counts")
        at_least("methods.dp.feature_dim", self.feature_dim, 1)
        at_least("methods.dp.num_keypoints", self.num_keypoints, 1)

    def check_with(self, params) -> None:
        """Its rules against other sections: it reads recorded views only."""
        if self.cameras is not None:
            check_cameras("methods.dp.cameras", self.cameras, params.env.cameras, "the recorded env.cameras")
