"""3D Diffusion Policy (DP3): a point-cloud encoder on the demos' point clouds (see `point_cloud`)."""

from dataclasses import dataclass

from vggtdp.checks import at_least
from vggtdp.methods import register


def _encoder_class():
    from vggtdp.policies.baseline_encoders import DP3PointEncoder

    return DP3PointEncoder


def _build(cfg, n_obs_steps, data):
    return _encoder_class()(n_obs_steps=n_obs_steps, out_dim=cfg.out_dim, state_feature_dim=cfg.state_feature_dim,
                            use_rgb=cfg.use_rgb)


# DP3 sees no image: the closed loop renders the point-cloud cameras' depth
@register("dp3", obs_keys=("point_cloud", "proprio", "gripper"), build_encoder=_build, encoder_class=_encoder_class,
          cameras=lambda params: list(params.point_cloud.cameras))
@dataclass
class DP3MethodConfig:
    """3D Diffusion Policy's point-cloud encoder on the demos' point clouds (see `point_cloud`)."""

    out_dim: int = 64
    state_feature_dim: int = 64
    use_rgb: bool = False

    def __post_init__(self):
        at_least("methods.dp3.out_dim", self.out_dim, 1)
        at_least("methods.dp3.state_feature_dim", self.state_feature_dim, 1)
