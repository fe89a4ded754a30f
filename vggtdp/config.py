"""params.yaml -> typed, validated config objects. The only reader of params.

Every section is a dataclass; `load_params` builds them recursively from the YAML, checking unknown
keys and types, and each dataclass checks its own values in `__post_init__`. Every error is a
`ConfigError` that names the key path, the bad value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

PAPER_TASKS = (
    "disassemble-v3",
    "peg-unplug-side-v3",
    "pick-out-of-hole-v3",
    "shelf-place-v3",
    "reach-v3",
    "soccer-v3",
    "sweep-into-v3",
    "hand-insert-v3",
    "pick-place-v3",
    "stick-pull-v3",
)
CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
# MetaWorld's SawyerXYZEnv refuses to step past its max_path_length.
METAWORLD_MAX_PATH_LENGTH = 500
VGGT_PATCH_SIZE = 14


class ConfigError(ValueError):
    """A bad params value: the message names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"params: `{key}` = {value!r} is invalid: {allowed}")


def _check(ok: bool, key: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(key, value, allowed)


def _at_least(key: str, value: int | float, minimum: int | float) -> None:
    _check(value >= minimum, key, value, f"must be >= {minimum}")


def metaworld_task_names() -> list[str]:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # heavy import (mujoco): only when needed

    return list(ALL_V3_ENVIRONMENTS)


@dataclass
class EnvConfig:
    """How the simulator is observed. `cameras` are the views every method records."""

    cameras: list[str] = field(default_factory=lambda: ["corner", "corner2", "corner3"])
    image_size: int = 112  # square images, pixels
    fast_render: bool = True  # MSAA, shadows and reflections off (about 8x faster)
    max_depth: float = 3.0  # metres; farther pixels (the background) are stored as 0 = no surface

    def __post_init__(self):
        _check(len(self.cameras) > 0, "env.cameras", self.cameras, "list at least one camera")
        for cam in self.cameras:
            _check(cam in CAMERAS, "env.cameras", cam, f"unknown camera; choose from {list(CAMERAS)}")
        _check(len(set(self.cameras)) == len(self.cameras), "env.cameras", self.cameras, "no duplicates")
        _check(8 <= self.image_size <= 640, "env.image_size", self.image_size, "must be in [8, 640]")
        _check(self.max_depth > 0, "env.max_depth", self.max_depth, "must be > 0")


@dataclass
class PointCloudConfig:
    """DP3's point cloud: depth of `cameras` back-projected, fused, cropped, farthest-point-sampled."""

    cameras: list[str] = field(default_factory=lambda: ["corner2"])
    num_points: int = 512
    use_rgb: bool = False  # store xyzrgb instead of xyz
    workspace_min: list[float] = field(default_factory=lambda: [-0.6, 0.25, -0.01])
    workspace_max: list[float] = field(default_factory=lambda: [0.6, 1.0, 0.6])
    presample: int = 8192  # random subset before farthest-point sampling, to bound its cost

    def __post_init__(self):
        _check(len(self.cameras) > 0, "point_cloud.cameras", self.cameras, "list at least one camera")
        for cam in self.cameras:
            _check(cam in CAMERAS, "point_cloud.cameras", cam, f"unknown camera; choose from {list(CAMERAS)}")
        _at_least("point_cloud.num_points", self.num_points, 1)
        _check(self.presample >= self.num_points, "point_cloud.presample", self.presample,
               f"must be >= point_cloud.num_points ({self.num_points})")
        for name in ("workspace_min", "workspace_max"):
            value = getattr(self, name)
            _check(len(value) == 3, f"point_cloud.{name}", value, "must be [x, y, z] in metres")
        for axis in range(3):
            _check(self.workspace_min[axis] < self.workspace_max[axis], "point_cloud.workspace_min",
                   self.workspace_min, f"must be below workspace_max {self.workspace_max} on every axis")


@dataclass
class DemosConfig:
    """Scripted-expert demonstrations (paper: 10 per task)."""

    n_episodes: int = 10
    max_attempts: int = 50  # bound on tried seeds: running out is an error, never a hang
    min_success_steps: int = 5  # DP3's rule: keep an episode only with this many success steps
    max_steps: int = 300
    stop_after_success: int | None = 20  # stop this many steps after the first success; None: run to max_steps
    seed: int = 0  # attempt i uses episode seed `seed + i`
    chunk_steps: int = 100  # zarr chunk length along time
    workers: int = 2  # processes that render kept episodes in parallel (one GL context each)

    def __post_init__(self):
        _at_least("demos.n_episodes", self.n_episodes, 1)
        _at_least("demos.workers", self.workers, 1)
        _check(self.max_attempts >= self.n_episodes, "demos.max_attempts", self.max_attempts,
               f"must be >= demos.n_episodes ({self.n_episodes})")
        _at_least("demos.min_success_steps", self.min_success_steps, 1)
        _check(1 <= self.max_steps <= METAWORLD_MAX_PATH_LENGTH, "demos.max_steps", self.max_steps,
               f"must be in [1, {METAWORLD_MAX_PATH_LENGTH}] (MetaWorld's episode limit)")
        if self.stop_after_success is not None:
            _check(self.stop_after_success >= self.min_success_steps - 1, "demos.stop_after_success",
                   self.stop_after_success,
                   f"must be >= demos.min_success_steps - 1 ({self.min_success_steps - 1}) or null")
        _at_least("demos.seed", self.seed, 0)
        _at_least("demos.chunk_steps", self.chunk_steps, 1)


@dataclass
class TaskConfig:
    """Per-task settings: overrides of `demos` (null: use the `demos` value) and the training budget."""

    n_episodes: int | None = None
    max_attempts: int | None = None
    min_success_steps: int | None = None
    max_steps: int | None = None
    stop_after_success: int | None = None
    # Optimizer steps every method trains for on this task, rounded to whole epochs (null: train.epochs);
    # the ten-task profile sets one per task from the state policy's curve (results/ten-task/).
    train_steps: int | None = None

    @property
    def demos_overrides(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None and k != "train_steps"}


@dataclass
class EncoderConfig:
    """The frozen VGGT aggregator that turns camera views into tokens."""

    arch: str = "cpu-small"  # a preset of vggtdp.encoders.vggt
    checkpoint: str | None = None  # local weight file; null: seeded random weights (labelled as such)
    seed: int = 0  # seed of the random weights when no checkpoint is given
    image_size: int = 112  # views are resized to this; VGGT needs a multiple of 14
    layer: int = -1  # which aggregator layer's tokens (-1: the last)
    keep_register_tokens: bool = False
    view_mode: Literal["joint", "separate"] = "joint"  # joint: the V views are the S frames of one call
    dtype: Literal["auto", "bf16", "fp32"] = "auto"  # auto: bf16 autocast where the CPU/GPU does it fast
    cameras: list[str] | None = None  # the views fed to the encoder (null: all of env.cameras)
    batch_size: int = 32  # frames per encoder call when precomputing tokens
    device: str = "auto"  # auto: cuda when available, else cpu
    threads: int = 2  # torch threads of the tokens stage on CPU, set explicitly

    def __post_init__(self):
        _at_least("encoder.batch_size", self.batch_size, 1)
        _at_least("encoder.threads", self.threads, 1)
        _check(self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:"), "encoder.device",
               self.device, "must be auto, cpu, cuda or cuda:N")
        _check(self.image_size % VGGT_PATCH_SIZE == 0 and self.image_size > 0, "encoder.image_size",
               self.image_size, f"must be a positive multiple of {VGGT_PATCH_SIZE} (VGGT's patch size)")


@dataclass
class ProbeConfig:
    """Linear probe: frozen tokens -> end-effector and object positions on expert rollouts."""

    task: str = "stick-pull-v3"
    cameras: list[str] = field(default_factory=lambda: ["corner", "corner2", "corner3"])
    train_episodes: int = 2  # "few training frames": this many episodes fit the probe ...
    test_episodes: int = 4  # ... and these, other configurations, score it
    frame_stride: int = 4  # every 4th env step
    max_steps: int = 200
    token_grids: list[int] = field(default_factory=lambda: [1, 2, 4])  # patch tokens pooled to g x g per view
    pixel_sizes: list[int] = field(default_factory=lambda: [4, 8, 16])  # raw pixels: each view resized to s x s
    seed: int = 900000  # episode seeds seed, seed+1, ... (apart from demo and eval seeds)

    def __post_init__(self):
        _check(self.task.endswith("-v3"), "pretrain.probe.task", self.task, "must be a MetaWorld v3 task")
        for cam in self.cameras:
            _check(cam in CAMERAS, "pretrain.probe.cameras", cam, f"unknown camera; choose from {list(CAMERAS)}")
        for name in ("train_episodes", "test_episodes", "frame_stride", "max_steps"):
            _at_least(f"pretrain.probe.{name}", getattr(self, name), 1)
        for name in ("token_grids", "pixel_sizes"):
            values = getattr(self, name)
            _check(len(values) > 0 and all(v >= 1 for v in values), f"pretrain.probe.{name}", values,
                   "must be a non-empty list of integers >= 1")
        _check(self.max_steps <= METAWORLD_MAX_PATH_LENGTH, "pretrain.probe.max_steps", self.max_steps,
               f"must be <= {METAWORLD_MAX_PATH_LENGTH}")


@dataclass
class PretrainConfig:
    """Geometry pretraining of the CPU aggregator on simulator renders (the `pretrain` stage).

    Data: episodes of the `tasks` with randomised objects, driven by the expert with action noise or
    by smoothed random actions; `frames_per_episode` moments of each are scenes, each seen by
    `views_per_scene` of `cameras`, every view moved by up to +-position_jitter metres per axis and
    turned by up to +-rotation_jitter degrees of roll, pitch and yaw. Training draws 2..views_per_scene
    of a scene's views per step. The last `heldout_episodes` episodes of each task are held out.
    """

    arch: str = "cpu-small"  # the preset trained; encoder.arch must match to load the result
    tasks: list[str] = field(default_factory=lambda: list(PAPER_TASKS))
    cameras: list[str] = field(default_factory=lambda: ["corner", "corner2", "corner3", "corner4", "topview"])
    views_per_scene: int = 4
    min_views: int = 2
    image_size: int = 112
    max_depth: float = 3.0  # metres; beyond it a pixel is background (no depth supervision)
    position_jitter: float = 0.1  # metres
    rotation_jitter: float = 15.0  # degrees
    episodes_per_task: int = 40
    heldout_episodes: int = 4
    frames_per_episode: int = 8
    max_episode_steps: int = 200
    action_noise: float = 0.3  # std of the Gaussian added to the expert's actions
    random_action_episodes: float = 0.3  # fraction of episodes driven by random actions instead
    seed: int = 1000000  # episode seeds seed + task_index * episodes_per_task + episode
    workers: int = 2  # render processes, one torch thread each
    steps: int = 3700
    # the first low_res_fraction of the steps see the scenes resized by low_res_scale (to a multiple of
    # the patch size): 0.7x the time per step at 84 px, so more steps fit the budget (issue 7 notes)
    low_res_fraction: float = 0.75
    low_res_scale: float = 0.75
    batch_size: int = 8  # scenes per step
    lr: float = 5.0e-4
    weight_decay: float = 0.05
    warmup_steps: int = 100
    camera_weight: float = 2.0
    rotation_weight: float = 4.0  # inside the camera loss: translation + rotation_weight * rotation + fov
    depth_weight: float = 1.0
    gradient_weight: float = 1.0
    confidence_alpha: float = 0.05
    depth_layers: list[int] = field(default_factory=lambda: [0, 1, 2, 3])
    head_features: int = 64
    camera_hidden: int = 256
    camera_attention_pool: bool = False  # the camera head also attends over its view's patch tokens
    camera_per_view: bool = True  # per-view poses in a learned scene frame, composed to the relative encoding
    camera_rays: bool = True  # a ray head; the pose encoding's rotation is the fit to its rays
    ray_weight: float = 64.0  # loss += ray_weight * L1 of the unit ray directions
    dtype: Literal["auto", "bf16", "fp32"] = "bf16"  # bf16: matmuls and the depth head's convolutions
    #                                                    (attention, the camera head and the losses in float32)
    threads: int = 2
    checkpoint_every: int = 200  # steps; a killed stage resumes from the latest
    log_every: int = 20
    eval_batch_size: int = 4
    baseline_steps: int = 800  # heads trained on the frozen random-weight aggregator (baseline b)
    init_seed: int = 0  # random init of the aggregator (and of the random-weight baseline)
    probe: ProbeConfig = field(default_factory=ProbeConfig)

    @property
    def low_res_size(self) -> int:
        """The image size of the low-resolution steps: image_size * low_res_scale, to a multiple of the patch."""
        return max(1, round(self.image_size * self.low_res_scale / VGGT_PATCH_SIZE)) * VGGT_PATCH_SIZE

    def __post_init__(self):
        _check(len(self.tasks) > 0, "pretrain.tasks", self.tasks, "list at least one MetaWorld v3 task")
        for task in self.tasks:
            _check(task.endswith("-v3"), "pretrain.tasks", task, "must be a MetaWorld v3 task")
        for cam in self.cameras:
            _check(cam in CAMERAS, "pretrain.cameras", cam, f"unknown camera; choose from {list(CAMERAS)}")
        _check(len(set(self.cameras)) == len(self.cameras), "pretrain.cameras", self.cameras, "no duplicates")
        _check(2 <= self.min_views <= self.views_per_scene, "pretrain.min_views", self.min_views,
               f"must be in [2, pretrain.views_per_scene ({self.views_per_scene})]")
        _check(self.views_per_scene <= len(self.cameras), "pretrain.views_per_scene", self.views_per_scene,
               f"must be <= the number of pretrain.cameras ({len(self.cameras)})")
        _check(self.image_size % VGGT_PATCH_SIZE == 0 and self.image_size > 0, "pretrain.image_size",
               self.image_size, f"must be a positive multiple of {VGGT_PATCH_SIZE}")
        for name in ("max_depth", "lr"):
            _check(getattr(self, name) > 0, f"pretrain.{name}", getattr(self, name), "must be > 0")
        for name in ("position_jitter", "rotation_jitter", "action_noise", "weight_decay", "camera_weight", "rotation_weight",
                     "depth_weight", "gradient_weight", "confidence_alpha", "ray_weight"):
            _at_least(f"pretrain.{name}", getattr(self, name), 0)
        _check(self.ray_weight > 0 or not self.camera_rays, "pretrain.ray_weight", self.ray_weight,
               "must be > 0 with pretrain.camera_rays (the ray head learns from this loss alone)")
        _check(0 <= self.low_res_fraction < 1, "pretrain.low_res_fraction", self.low_res_fraction,
               "must be in [0, 1): the last steps are at pretrain.image_size")
        _check(0 < self.low_res_scale <= 1, "pretrain.low_res_scale", self.low_res_scale, "must be in (0, 1]")
        _check(self.rotation_jitter < 90, "pretrain.rotation_jitter", self.rotation_jitter, "must be < 90 degrees")
        _check(0 <= self.random_action_episodes <= 1, "pretrain.random_action_episodes",
               self.random_action_episodes, "must be a fraction in [0, 1]")
        for name in ("episodes_per_task", "frames_per_episode", "workers", "steps", "batch_size", "threads",
                     "checkpoint_every", "log_every", "eval_batch_size", "head_features", "camera_hidden"):
            _at_least(f"pretrain.{name}", getattr(self, name), 1)
        _at_least("pretrain.baseline_steps", self.baseline_steps, 0)
        _at_least("pretrain.warmup_steps", self.warmup_steps, 0)
        _check(1 <= self.heldout_episodes < self.episodes_per_task, "pretrain.heldout_episodes",
               self.heldout_episodes, f"must be in [1, pretrain.episodes_per_task - 1 ({self.episodes_per_task - 1})]")
        _check(self.frames_per_episode <= self.max_episode_steps, "pretrain.frames_per_episode",
               self.frames_per_episode, f"must be <= pretrain.max_episode_steps ({self.max_episode_steps})")
        _check(1 <= self.max_episode_steps <= METAWORLD_MAX_PATH_LENGTH, "pretrain.max_episode_steps",
               self.max_episode_steps, f"must be in [1, {METAWORLD_MAX_PATH_LENGTH}]")
        _check(self.head_features % 4 == 0, "pretrain.head_features", self.head_features, "must be a multiple of 4")
        _check(len(self.depth_layers) > 0, "pretrain.depth_layers", self.depth_layers, "list at least one layer")
        _at_least("pretrain.seed", self.seed, 0)


@dataclass
class PolicyConfig:
    """The diffusion policy every method shares: horizons, the FiLM 1D U-Net and the DDIM scheduler."""

    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    down_dims: list[int] = field(default_factory=lambda: [64, 128, 256])  # paper: [512, 1024, 2048]
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: Literal["squaredcos_cap_v2", "linear", "scaled_linear"] = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: Literal["epsilon", "sample"] = "sample"

    def __post_init__(self):
        _at_least("policy.horizon", self.horizon, 1)
        _at_least("policy.n_obs_steps", self.n_obs_steps, 1)
        _at_least("policy.n_action_steps", self.n_action_steps, 1)
        limit = self.horizon - self.n_obs_steps + 1
        _check(self.n_action_steps <= limit, "policy.n_action_steps", self.n_action_steps,
               f"must be <= horizon - n_obs_steps + 1 = {limit}")
        _check(len(self.down_dims) > 0 and all(d >= 1 for d in self.down_dims), "policy.down_dims",
               self.down_dims, "must be a non-empty list of channel counts >= 1")
        factor = 2 ** (len(self.down_dims) - 1)
        _check(self.horizon % factor == 0, "policy.horizon", self.horizon,
               f"must be a multiple of 2 ** (len(down_dims) - 1) = {factor} (the U-Net halves it per level)")
        for dim in self.down_dims:
            _check(dim % self.n_groups == 0, "policy.n_groups", self.n_groups,
                   f"must divide every down_dims channel count ({self.down_dims})")
        _check(1 <= self.num_inference_steps <= self.num_train_timesteps, "policy.num_inference_steps",
               self.num_inference_steps, f"must be in [1, num_train_timesteps = {self.num_train_timesteps}]")


@dataclass
class VGGTDPMethodConfig:
    """VGGT-DP's projector over frozen tokens, token pruning and proprioception loss."""

    width: int = 128  # Transformer encoder width (an input projection maps the 2C-wide tokens to it)
    layers: int = 2
    heads: int = 4
    condition_dim: int = 64  # C_t (paper: 64)
    proprio_dim: int = 64  # feature of p_t concatenated with C_t
    prune_ratio: float = 0.5  # fraction of patch tokens dropped per view in training; the camera token stays
    prune_at_inference: bool = False
    proprio_loss_weight: float = 1.0  # lambda of L_proprio
    token_norm: Literal["none", "center"] = "center"  # subtract each token slot's training mean; none: the paper's raw tokens
    pool: Literal["mean", "attention"] = "mean"  # tokens -> one vector: the mean (paper) or learned attention

    def __post_init__(self):
        for name in ("width", "layers", "heads", "condition_dim", "proprio_dim"):
            _at_least(f"methods.vggt_dp.{name}", getattr(self, name), 1)
        _check(self.width % self.heads == 0, "methods.vggt_dp.heads", self.heads,
               f"must divide methods.vggt_dp.width ({self.width})")
        _check(0.0 <= self.prune_ratio < 1.0, "methods.vggt_dp.prune_ratio", self.prune_ratio, "must be in [0, 1)")
        _check(self.proprio_loss_weight >= 0, "methods.vggt_dp.proprio_loss_weight", self.proprio_loss_weight,
               "must be >= 0")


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
        for cam in self.cameras or []:
            _check(cam in CAMERAS, "methods.dp.cameras", cam, f"unknown camera; choose from {list(CAMERAS)}")
        _check(0.5 <= self.crop_ratio <= 1.0, "methods.dp.crop_ratio", self.crop_ratio, "must be in [0.5, 1]")
        _check(len(self.widths) > 0 and all(w >= 1 for w in self.widths), "methods.dp.widths", self.widths,
               "must be a non-empty list of channel counts")
        _at_least("methods.dp.feature_dim", self.feature_dim, 1)
        _at_least("methods.dp.num_keypoints", self.num_keypoints, 1)


@dataclass
class DP3MethodConfig:
    """3D Diffusion Policy's point-cloud encoder on the demos' point clouds (see `point_cloud`)."""

    out_dim: int = 64
    state_feature_dim: int = 64
    use_rgb: bool = False

    def __post_init__(self):
        _at_least("methods.dp3.out_dim", self.out_dim, 1)
        _at_least("methods.dp3.state_feature_dim", self.state_feature_dim, 1)


@dataclass
class StateMethodConfig:
    """The ceiling the visual methods are measured against: MetaWorld's full 39-d state (object and goal
    positions included) through an MLP per frame, on the same U-Net, trainer and evaluator."""

    feature_dim: int = 64

    def __post_init__(self):
        _at_least("methods.state.feature_dim", self.feature_dim, 1)


# method name -> its config dataclass; a method is an observation encoder plus this config
METHOD_CONFIGS: dict[str, type] = {"vggt_dp": VGGTDPMethodConfig, "dp": DPMethodConfig, "dp3": DP3MethodConfig,
                                   "state": StateMethodConfig}


@dataclass
class TrainConfig:
    """One trainer for every method (paper: 3000 epochs, batch 128, 500 warm-up steps)."""

    epochs: int = 30
    batch_size: int = 64
    lr: float = 1.0e-4
    betas: list[float] = field(default_factory=lambda: [0.95, 0.999])
    eps: float = 1.0e-8
    weight_decay: float = 1.0e-6
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    checkpoint_every: int = 5  # epochs; a killed run resumes from the latest checkpoint
    seeds: list[int] = field(default_factory=lambda: [0])  # one training run per seed (paper: 0, 1, 2)
    threads: int = 1  # torch threads per process, set explicitly
    device: str = "auto"
    # bf16: the forward pass autocasts matmuls and convolutions to bfloat16 (weights, optimizer, losses and
    # normalisations stay float32); fast on AMX CPUs and GPUs, emulated and 12-35x slower on AVX2-only CPUs
    # (vggtdp.runtime.resolve_dtype warns). fp32: full precision throughout.
    precision: Literal["fp32", "bf16"] = "fp32"
    log_every: int = 10  # steps between MLflow loss logs

    def __post_init__(self):
        for name in ("epochs", "batch_size", "checkpoint_every", "threads", "log_every"):
            _at_least(f"train.{name}", getattr(self, name), 1)
        _check(self.lr > 0, "train.lr", self.lr, "must be > 0")
        _check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), "train.betas", self.betas,
               "must be two numbers in [0, 1)")
        _at_least("train.warmup_steps", self.warmup_steps, 0)
        _check(len(self.seeds) > 0 and len(set(self.seeds)) == len(self.seeds), "train.seeds", self.seeds,
               "must be a non-empty list of distinct integers")
        _check(0 < self.ema_max_decay < 1, "train.ema_max_decay", self.ema_max_decay, "must be in (0, 1)")
        _check(self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:"), "train.device",
               self.device, "must be auto, cpu, cuda or cuda:N")


@dataclass
class BenchConfig:
    """The encoder latency grid, with and without frame-wise token reuse (paper: batch up to 128)."""

    n_obs_steps: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 5, 6])
    batch_sizes: list[int] = field(default_factory=lambda: [1, 2, 4, 8, 16, 32])
    warmup: int = 1
    repeats: int = 3
    threads: int = 2  # torch threads on CPU, set explicitly

    def __post_init__(self):
        for name in ("n_obs_steps", "batch_sizes"):
            values = getattr(self, name)
            _check(len(values) > 0 and all(v >= 1 for v in values), f"bench.{name}", values,
                   "must be a non-empty list of integers >= 1")
        _at_least("bench.warmup", self.warmup, 0)
        _at_least("bench.repeats", self.repeats, 1)
        _at_least("bench.threads", self.threads, 1)


@dataclass
class EvalConfig:
    """Closed-loop evaluation, the paper's protocol: EMA snapshots every `every_epochs` epochs are each
    rolled out for `n_episodes`; a seed scores the mean of its `top_k` best; report mean +- std over seeds."""

    n_episodes: int = 20
    max_steps: int = 200  # the public MetaWorld protocol
    every_epochs: int = 10  # paper: 200
    # null: a snapshot every `every_epochs`; N: N evenly spaced snapshots, the last at the end of training
    # (a task's train_steps sets its epochs, so a count keeps the protocol alike across tasks)
    snapshots: int | None = None
    top_k: int = 5
    n_envs: int = 2  # parallel env processes (one GL context each)
    seed: int = 100_000  # episode seeds seed .. seed + n_episodes - 1, disjoint from the demo seeds
    # Beside the protocol, the best snapshot of each training seed is also rolled out from the first
    # `demo_episodes` demo seeds (does it replay what it was shown?) and from `check_episodes` seeds
    # check_seed ... that no choice was made on (does it generalise, or was the snapshot picked by luck?).
    demo_episodes: int = 10  # at most the task's demos
    check_episodes: int = 20
    check_seed: int = 200_000
    # the best snapshot's condition probed and its open loop on the demos (needs the probe stage's frames);
    # false: success only, as a campaign that reads nothing else wants
    diagnostics: bool = True
    device: str = "auto"
    threads: int = 1

    def __post_init__(self):
        if self.snapshots is not None:
            _at_least("eval.snapshots", self.snapshots, 1)
        for name in ("n_episodes", "max_steps", "every_epochs", "top_k", "n_envs", "threads"):
            _at_least(f"eval.{name}", getattr(self, name), 1)
        for name in ("demo_episodes", "check_episodes"):
            _at_least(f"eval.{name}", getattr(self, name), 0)
        _check(not set(range(self.seed, self.seed + self.n_episodes))
               & set(range(self.check_seed, self.check_seed + self.check_episodes)),
               "eval.check_seed", self.check_seed, "check seeds must differ from the evaluation seeds")
        _check(self.max_steps <= METAWORLD_MAX_PATH_LENGTH, "eval.max_steps", self.max_steps,
               f"must be <= {METAWORLD_MAX_PATH_LENGTH} (MetaWorld's episode limit)")


@dataclass
class DiagnoseConfig:
    """Where the episode's information is lost (vggtdp.evaluation.diagnostics): first frames of
    `n_episodes` new episodes (seeds seed ...), probes fitted on the first `train_fraction` of them and
    scored on the rest; the eval stage also probes each policy's condition on them and runs it open loop."""

    n_episodes: int = 100
    train_fraction: float = 0.75
    seed: int = 300_000
    projector_steps: int = 200  # training steps of the projector-shaped probe (0: skip it)
    threads: int = 2

    def __post_init__(self):
        _at_least("diagnose.n_episodes", self.n_episodes, 8)
        _check(0.2 <= self.train_fraction <= 0.9, "diagnose.train_fraction", self.train_fraction, "must be in [0.2, 0.9]")
        _at_least("diagnose.projector_steps", self.projector_steps, 0)
        _at_least("diagnose.threads", self.threads, 1)

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.n_episodes))

    @property
    def n_train(self) -> int:
        return int(round(self.train_fraction * self.n_episodes))


@dataclass
class ViewpointConfig:
    """Camera-viewpoint perturbation: per-step roll/pitch/yaw noise uniform in [-d, +d] degrees."""

    task: str = "stick-pull-v3"
    method: str = "vggt_dp"
    degrees: list[float] = field(default_factory=lambda: [0.0, 5.0, 10.0, 15.0])
    cameras: list[str] | None = None  # perturbed cameras (null: every camera the policy sees)
    n_episodes: int = 20

    def __post_init__(self):
        _check(len(self.degrees) > 0 and all(d >= 0 for d in self.degrees), "viewpoint.degrees", self.degrees,
               "must be a non-empty list of angles >= 0")
        _at_least("viewpoint.n_episodes", self.n_episodes, 1)


@dataclass
class TrackingConfig:
    """MLflow. `uri` null: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db in the project root."""

    uri: str | None = None
    experiment: str = "vggtdp"

    def __post_init__(self):
        _check(bool(self.experiment.strip()), "tracking.experiment", self.experiment, "must not be empty")


@dataclass
class Params:
    tasks: dict[str, TaskConfig] = field(default_factory=lambda: {t: TaskConfig() for t in PAPER_TASKS})
    env: EnvConfig = field(default_factory=EnvConfig)
    point_cloud: PointCloudConfig = field(default_factory=PointCloudConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    methods: dict[str, dict | None] = field(default_factory=lambda: {"vggt_dp": {}})
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    viewpoint: ViewpointConfig = field(default_factory=ViewpointConfig)
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)

    def __post_init__(self):
        _check(len(self.tasks) > 0, "tasks", self.tasks, "list at least one MetaWorld v3 task")
        _check(len(self.methods) > 0, "methods", self.methods, f"list at least one of {sorted(METHOD_CONFIGS)}")
        for name, raw in list(self.methods.items()):
            _check(name in METHOD_CONFIGS, f"methods.{name}", name, f"unknown method; choose from {sorted(METHOD_CONFIGS)}")
            if not dataclasses.is_dataclass(raw):
                self.methods[name] = _convert(METHOD_CONFIGS[name], raw, f"methods.{name}")
        for cam in self.encoder.cameras or []:
            _check(cam in self.env.cameras, "encoder.cameras", cam,
                   f"must be one of env.cameras {self.env.cameras} (the recorded views)")
        known = set(metaworld_task_names())
        for task in self.tasks:
            _check(task in known, f"tasks.{task}", task,
                   f"not a MetaWorld v3 env; choose from {sorted(known)}")
        for task in self.pretrain.tasks + [self.pretrain.probe.task]:
            _check(task in known, "pretrain.tasks" if task in self.pretrain.tasks else "pretrain.probe.task", task,
                   f"not a MetaWorld v3 env; choose from {sorted(known)}")
        _check(self.viewpoint.task in self.tasks, "viewpoint.task", self.viewpoint.task,
               f"must be one of the pipeline's tasks {sorted(self.tasks)}")
        _check(self.viewpoint.method in self.methods, "viewpoint.method", self.viewpoint.method,
               f"must be one of the pipeline's methods {sorted(self.methods)}")
        if "dp" in self.methods:
            for cam in self.methods["dp"].cameras or []:
                _check(cam in self.env.cameras, "methods.dp.cameras", cam, f"must be one of env.cameras {self.env.cameras}")
        if "dp3" in self.methods and self.methods["dp3"].use_rgb:
            _check(self.point_cloud.use_rgb, "methods.dp3.use_rgb", True, "needs point_cloud.use_rgb: true")
        for cam in self.viewpoint.cameras or []:
            _check(cam in self.encoder_cameras, "viewpoint.cameras", cam, f"must be one of {self.encoder_cameras}")
        for task in self.tasks:
            budget = self.tasks[task].train_steps
            _check(budget is None or budget >= 1, f"tasks.{task}.train_steps", budget, "must be >= 1 or null")
            demos = self.demos_for(task)
            demo_seeds = range(demos.seed, demos.seed + demos.max_attempts)
            overlap = set(demo_seeds) & set(range(self.eval.seed, self.eval.seed + max(self.eval.n_episodes,
                                                                                      self.viewpoint.n_episodes)))
            _check(not overlap, "eval.seed", self.eval.seed,
                   f"evaluation seeds must differ from {task}'s demo seeds {demo_seeds.start}..{demo_seeds.stop - 1}")
            for name, first, count in (("eval.check_seed", self.eval.check_seed, self.eval.check_episodes),
                                       ("diagnose.seed", self.diagnose.seed, self.diagnose.n_episodes)):
                _check(not set(demo_seeds) & set(range(first, first + count)), name, first,
                       f"these seeds must differ from {task}'s demo seeds {demo_seeds.start}..{demo_seeds.stop - 1}")

    @property
    def encoder_cameras(self) -> list[str]:
        return list(self.encoder.cameras or self.env.cameras)

    def schedule_for(self, task: str, n_windows: int) -> tuple[TrainConfig, list[int]]:
        """`train` with the task's step budget as epochs, and the epochs after which EMA snapshots are saved."""
        steps_per_epoch = math.ceil(n_windows / self.train.batch_size)
        budget = self.tasks[task].train_steps
        train = self.train if budget is None else dataclasses.replace(
            self.train, epochs=max(1, round(budget / steps_per_epoch)))
        epochs, count = train.epochs, self.eval.snapshots
        if count is None:
            snapshots = [e for e in range(1, epochs + 1) if e % self.eval.every_epochs == 0 or e == epochs]
        else:
            snapshots = sorted({max(1, round(epochs * i / count)) for i in range(1, count + 1)})
        return train, snapshots

    def demos_for(self, task: str) -> DemosConfig:
        """`demos` with the task's overrides applied (validated again)."""
        try:
            return dataclasses.replace(self.demos, **self.tasks[task].demos_overrides)
        except ConfigError as err:  # name the override, not the global key
            raise ConfigError(err.key.replace("demos.", f"tasks.{task}.", 1), err.value, err.allowed) from None


# ---------------------------------------------------------------- building from plain data


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _convert(tp: Any, value: Any, key: str) -> Any:
    """Check `value` against the annotation `tp`, recursing into dataclasses, lists and dicts."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None:
            _check(type(None) in options, key, value, "must not be null")
            return None
        (inner,) = [o for o in options if o is not type(None)]
        return _convert(inner, value, key)
    if origin is Literal:
        allowed = typing.get_args(tp)
        _check(value in allowed, key, value, f"must be one of {list(allowed)}")
        return value
    if dataclasses.is_dataclass(tp):
        if value is None:  # `section:` with nothing under it means all defaults
            value = {}
        _check(isinstance(value, dict), key, value, f"must be a mapping of {tp.__name__} fields")
        return build(tp, value, key)
    if origin is list:
        _check(isinstance(value, list), key, value, "must be a list")
        (inner,) = typing.get_args(tp)
        return [_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        _check(isinstance(value, dict), key, value, "must be a mapping")
        _, inner = typing.get_args(tp)
        return {str(k): _convert(inner, v, f"{key}.{k}") for k, v in value.items()}
    _check(value is not None, key, value, f"must be a {_type_name(tp)}, not null")
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key, value, "must be a number")
        return float(value)
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, value, "must be an integer")
        return value
    _check(isinstance(value, tp), key, value, f"must be a {_type_name(tp)}")
    return value


def build(cls: type, data: dict, prefix: str = "") -> Any:
    """Build dataclass `cls` from a mapping, refusing unknown keys; missing keys take defaults."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        _check(key in names, f"{prefix}.{key}".lstrip("."), data[key],
               f"unknown key; `{prefix or 'params'}` takes {names}")
    kwargs = {k: _convert(hints[k], v, f"{prefix}.{k}".lstrip(".")) for k, v in data.items()}
    return cls(**kwargs)


def parse_params(data: dict | None) -> Params:
    _check(isinstance(data, dict) or data is None, "params", data, "params.yaml must hold a mapping")
    return build(Params, data or {})


def load_params(path: str | Path = "params.yaml") -> Params:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"params file {path} not found: run from the project root or pass --params")
    with path.open() as f:
        try:
            data = yaml.safe_load(f)
        except yaml.YAMLError as err:
            raise ConfigError("params", str(path), f"is not valid YAML: {err}") from None
    return parse_params(data)


def to_dict(section: Any) -> dict:
    """A config object back to plain data (for MLflow params and zarr attributes)."""
    return dataclasses.asdict(section)
