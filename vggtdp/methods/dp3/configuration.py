"""`methods.dp3`: DP3's point-cloud encoder (the cloud itself is made as `point_cloud` says)."""

from dataclasses import dataclass

from vggtdp.checks import at_least, check
from vggtdp.methods import register


# DP3 sees no image: the closed loop renders the point-cloud cameras' depth
@register("dp3", obs_keys=("point_cloud", "proprio", "gripper"), cameras=lambda params: list(params.point_cloud.cameras))
@dataclass
class DP3Config:
    """3D Diffusion Policy's point-cloud encoder on the demos' point clouds (see `point_cloud`)."""

    out_dim: int = 64  # the point feature per frame (PointNet, then Linear + LayerNorm)
    state_feature_dim: int = 64  # the proprioception MLP's feature per frame
    use_rgb: bool = False  # read xyzrgb points (needs point_cloud.use_rgb); false: xyz only
    normalize_points: bool = False  # min-max normalise the points per coordinate, as DP3's code does

    def __post_init__(self):
        at_least("methods.dp3.out_dim", self.out_dim, 1)
        at_least("methods.dp3.state_feature_dim", self.state_feature_dim, 1)

    def check_with(self, params) -> None:
        """Its rules against other sections: rgb points exist only when the point cloud stores them."""
        if self.use_rgb:
            check(params.point_cloud.use_rgb, "methods.dp3.use_rgb", True, "needs point_cloud.use_rgb: true")
