"""`methods.vggt_dp`: VGGT-DP's projector over frozen tokens, token pruning and the proprioception loss."""

from dataclasses import dataclass
from typing import Literal

from vggtdp.checks import at_least, check
from vggtdp.methods import register


@register("vggt_dp", obs_keys=("tokens", "proprio", "gripper"), cameras=lambda params: params.encoder_cameras,
          extra_obs_keys=lambda config: ("rgb",) if config.keypoints else (),
          label_keys=lambda config: (("goal_pixels",) if config.keypoints and config.keypoint_loss_weight else ())
          + ((("goal", "object") if config.estimate_object else ("goal",)) if config.goal_estimator == "demos" else ())
          + (("camera_calibration",) if config.keypoint_frame == "hand" else ()),
          reads_goal_frames=lambda config: config.goal_estimator == "frames")
@dataclass
class VGGTDPConfig:
    """VGGT-DP's projector over frozen tokens, token pruning and proprioception loss."""

    width: int = 128  # Transformer encoder width (an input projection maps the 2C-wide tokens to it)
    layers: int = 2  # Transformer encoder layers
    heads: int = 4  # attention heads (divide width)
    condition_dim: int = 64  # C_t (paper: 64)
    proprio_dim: int = 64  # feature of p_t concatenated with C_t
    prune_ratio: float = 0.5  # fraction of patch tokens dropped per view in training; the camera token stays
    prune_at_inference: bool = False  # prune in closed loop too (the paper prunes in training only)
    proprio_loss_weight: float = 1.0  # lambda of L_proprio: the decoder of p_t from C_t alone
    token_norm: Literal["none", "center"] = "center"  # subtract each token slot's training mean; none: the paper's raw tokens
    pool: Literal["mean", "attention"] = "mean"  # tokens -> one vector: the mean (paper) or learned attention
    patch_pool: int = 1  # each view's patch grid average-pooled over k x k blocks before pruning (1: off, the paper)
    position_embed: bool = False  # a learned embedding per view and token slot (off: the paper's projector)
    # attention pooling also pools each token's patch centre (u, v in [-1, 1] of its view, and a patch flag) with
    # its head's weights, appended to the pooled value: where in the view a head looks (needs pool: attention)
    pool_coordinates: bool = False
    # goal keypoints from pixels: a shallow convolutional stem over each view's rgb (a map at half the image's
    # resolution) whose `keypoints` spatial soft-argmaxes (u, v) join the condition beside the pooled tokens; in
    # training a loss weighted keypoint_loss_weight pulls each view's first keypoint onto the goal's pixel (the
    # goal projected through the camera, frames where it is hidden masked). 0: off (the paper)
    keypoints: int = 0
    keypoint_loss_weight: float = 1.0
    keypoint_channels: int = 16  # the stem's width
    # where the keypoints join the condition: image (u, v as found) or hand (each minus the hand's pixel: the
    # proprioception's end-effector position projected through the demos' fixed camera calibration)
    keypoint_frame: Literal["image", "hand"] = "image"
    # a goal estimator: a ridge from each frame's tokens (per view the camera token and the patches pooled 2 x 2) to
    # the goal's position, fitted before training and frozen; its estimate joins the condition, detached. frames: on
    # the goal_frames stage's frames of many new episodes (beyond the paper's ten demos); demos: on the demo frames
    # alone (the control: ten goals); none: off (the paper)
    goal_estimator: Literal["none", "frames", "demos"] = "none"
    # the goal estimator also estimates the (first) object's position, from the same features and frames: 3 more
    # numbers in the condition, so that without C_t the views still say where the object is, as the state policy's
    # state does (needs goal_estimator)
    estimate_object: bool = False
    # the projector's C_t in the condition (true: the paper). false: the policy sees the views only through the goal
    # estimate and the keypoints (needs one of them): does it use a goal it is given, when it cannot recall a demo?
    token_condition: bool = True

    def __post_init__(self):
        for name in ("width", "layers", "heads", "condition_dim", "proprio_dim", "patch_pool"):
            at_least(f"methods.vggt_dp.{name}", getattr(self, name), 1)
        check(self.width % self.heads == 0, "methods.vggt_dp.heads", self.heads,
              f"must divide methods.vggt_dp.width ({self.width})")
        check(0.0 <= self.prune_ratio < 1.0, "methods.vggt_dp.prune_ratio", self.prune_ratio, "must be in [0, 1)")
        check(not self.pool_coordinates or self.pool == "attention", "methods.vggt_dp.pool_coordinates",
              self.pool_coordinates, "needs methods.vggt_dp.pool: attention")
        check(self.goal_estimator in ("none", "frames", "demos"), "methods.vggt_dp.goal_estimator",
              self.goal_estimator, "must be none, frames or demos")
        check(not self.estimate_object or self.goal_estimator != "none", "methods.vggt_dp.estimate_object",
              self.estimate_object, "needs methods.vggt_dp.goal_estimator: frames or demos")
        check(self.token_condition or self.goal_estimator != "none" or self.keypoints > 0,
              "methods.vggt_dp.token_condition", self.token_condition,
              "false needs methods.vggt_dp.goal_estimator or keypoints (else the policy sees no view)")
        at_least("methods.vggt_dp.keypoints", self.keypoints, 0)
        at_least("methods.vggt_dp.keypoint_channels", self.keypoint_channels, 1)
        check(self.keypoint_frame in ("image", "hand"), "methods.vggt_dp.keypoint_frame", self.keypoint_frame,
              "must be image or hand")
        check(self.keypoint_frame == "image" or self.keypoints > 0, "methods.vggt_dp.keypoint_frame",
              self.keypoint_frame, "needs methods.vggt_dp.keypoints > 0")
        check(self.keypoint_loss_weight >= 0, "methods.vggt_dp.keypoint_loss_weight", self.keypoint_loss_weight,
              "must be >= 0")
        check(self.proprio_loss_weight >= 0, "methods.vggt_dp.proprio_loss_weight", self.proprio_loss_weight,
              "must be >= 0")
