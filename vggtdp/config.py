"""params.yaml -> typed, validated config objects: the schema. The only reader of params.

Every section is a dataclass; `load_params` builds them recursively from the YAML (vggtdp.params_convert
checks unknown keys, missing sections and types), each dataclass checks its own values in `__post_init__`
(each key's own range first, then the rules between its keys), and vggtdp.params_rules the rules between
sections. Every error is a `ConfigError` that names the key path, the bad value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import yaml

from vggtdp.checks import CAMERAS, MISSING, ConfigError  # noqa: F401  (re-exported: callers import them from here)
from vggtdp.checks import at_least as _at_least
from vggtdp.checks import check as _check
from vggtdp.checks import check_cameras as _check_cameras
from vggtdp.checks import check_device as _check_device
from vggtdp.checks import positive as _positive
from vggtdp import methods as _methods
from vggtdp.params_convert import PROJECT_PARAMS, build  # noqa: F401  (PROJECT_PARAMS: callers import it from here)
from vggtdp.params_rules import check_params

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
# Tasks whose MetaWorld info has no phase flags: reach reports the hand's distance to the goal as near_object
# and 1.0 as grasp_success, so the failure tables show neither for it.
TASKS_WITHOUT_PHASE_FLAGS = frozenset({"reach-v3"})
# MetaWorld's SawyerXYZEnv refuses to step past its max_path_length.
METAWORLD_MAX_PATH_LENGTH = 500
VGGT_PATCH_SIZE = 14


@dataclass
class EnvConfig:
    """How the simulator is observed. `cameras` are the views every method records."""

    cameras: list[str] = field(default_factory=lambda: ["corner", "corner2", "corner3"])
    image_size: int = 112  # square images, pixels
    fast_render: bool = True  # MSAA, shadows and reflections off (about 8x faster)
    max_depth: float = 3.0  # metres; farther pixels (the background) are stored as 0 = no surface

    def __post_init__(self):
        _check_cameras("env.cameras", self.cameras)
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
        _check_cameras("point_cloud.cameras", self.cameras)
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
class ViewAugmentConfig:
    """Viewpoint augmentation: every demo frame also rendered from `copies` camera poses around each nominal camera,
    one pose per camera, copy and episode (drawn from the episode's seed, held for the whole episode: a camera
    placed elsewhere, the fixed-offset case). Each copy turned by roll, pitch and yaw each uniform in +-degrees
    and moved by each world axis uniform in +-position metres; its extrinsics (the moved camera's true ones),
    depth and DP3 point cloud are stored with it. 0 copies: none (the paper)."""

    copies: int = 0
    degrees: float = 10.0
    position: float = 0.05  # metres

    def __post_init__(self):
        _at_least("demos.view_augment.copies", self.copies, 0)
        _check(0 <= self.degrees <= 45, "demos.view_augment.degrees", self.degrees, "must be in [0, 45]")
        _check(0 <= self.position <= 0.5, "demos.view_augment.position", self.position, "must be in [0, 0.5] metres")
        _check(self.copies == 0 or self.degrees > 0 or self.position > 0, "demos.view_augment.copies", self.copies,
               "copies of an unmoved camera are the frames themselves: set degrees or position above 0, or copies 0")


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
    view_augment: ViewAugmentConfig = field(default_factory=ViewAugmentConfig)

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

    overrides_only: ClassVar[bool] = True  # `tasks.<task>: {}` is a task with no overrides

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
        # encoder.arch and encoder.layer are checked against the preset's depth where the aggregator is
        # built (vggtdp.encoders): the presets live beside torch, which params loading does not import
        if self.cameras is not None:
            _check_cameras("encoder.cameras", self.cameras)
        _at_least("encoder.seed", self.seed, 0)
        _at_least("encoder.batch_size", self.batch_size, 1)
        _at_least("encoder.threads", self.threads, 1)
        _check_device("encoder.device", self.device)
        _check(self.image_size % VGGT_PATCH_SIZE == 0 and self.image_size > 0, "encoder.image_size",
               self.image_size, f"must be a positive multiple of {VGGT_PATCH_SIZE} (VGGT's patch size)")


@dataclass
class AugmentConfig:
    """Augmentation of the token methods' training frames, as DP's random crops: its own section, so changing
    it reruns only the tokens stages and the token methods' training and evaluation (not FTR, probe or bench)."""

    # the tokens stage also stores this many copies of every demo frame's tokens, each from the views shifted by
    # up to shift_px pixels (edges repeated); training draws one of the 1 + shifted_copies per sample and frame.
    # 0: none (the paper). Evaluation always sees the views as rendered.
    shifted_copies: int = 0
    shift_px: int = 6  # the largest shift, per axis, in pixels of the rendered views (env.image_size)

    def __post_init__(self):
        _at_least("augment.shifted_copies", self.shifted_copies, 0)
        _at_least("augment.shift_px", self.shift_px, 1)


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
        _check_cameras("pretrain.probe.cameras", self.cameras)
        for name in ("train_episodes", "test_episodes", "frame_stride", "max_steps"):
            _at_least(f"pretrain.probe.{name}", getattr(self, name), 1)
        _at_least("pretrain.probe.seed", self.seed, 0)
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
        _check_cameras("pretrain.cameras", self.cameras)
        # views_per_scene's own range first, so a bad value is not reported as min_views
        _check(2 <= self.views_per_scene <= len(self.cameras), "pretrain.views_per_scene", self.views_per_scene,
               f"must be in [2, the number of pretrain.cameras ({len(self.cameras)})]")
        _check(2 <= self.min_views <= self.views_per_scene, "pretrain.min_views", self.min_views,
               f"must be in [2, pretrain.views_per_scene ({self.views_per_scene})]")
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
        _check(1 <= self.max_episode_steps <= METAWORLD_MAX_PATH_LENGTH, "pretrain.max_episode_steps",
               self.max_episode_steps, f"must be in [1, {METAWORLD_MAX_PATH_LENGTH}]")
        _check(self.frames_per_episode <= self.max_episode_steps, "pretrain.frames_per_episode",
               self.frames_per_episode, f"must be <= pretrain.max_episode_steps ({self.max_episode_steps})")
        _check(self.head_features % 4 == 0, "pretrain.head_features", self.head_features, "must be a multiple of 4")
        # each index's range against the aggregator's depth is checked where the model is built (pretraining)
        _check(len(self.depth_layers) > 0 and len(set(self.depth_layers)) == len(self.depth_layers),
               "pretrain.depth_layers", self.depth_layers, "list at least one layer, no duplicates")
        _at_least("pretrain.seed", self.seed, 0)
        _at_least("pretrain.init_seed", self.init_seed, 0)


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
        # Each key's own range, then the rules between keys, in an order that names the key at fault:
        # horizon before the steps inside it, num_train_timesteps before num_inference_steps.
        _check(len(self.down_dims) > 0 and all(d >= 1 for d in self.down_dims), "policy.down_dims",
               self.down_dims, "must be a non-empty list of channel counts >= 1")
        _at_least("policy.horizon", self.horizon, 1)
        factor = 2 ** (len(self.down_dims) - 1)
        _check(self.horizon % factor == 0, "policy.horizon", self.horizon,
               f"must be a multiple of 2 ** (len(down_dims) - 1) = {factor} (the U-Net halves it per level)")
        _check(1 <= self.n_obs_steps <= self.horizon, "policy.n_obs_steps", self.n_obs_steps,
               f"must be in [1, horizon = {self.horizon}]")
        limit = self.horizon - self.n_obs_steps + 1
        _check(1 <= self.n_action_steps <= limit, "policy.n_action_steps", self.n_action_steps,
               f"must be in [1, horizon - n_obs_steps + 1 = {limit}]")
        # the U-Net pads each convolution by kernel_size // 2, which keeps the length only for odd kernels
        _check(self.kernel_size >= 1 and self.kernel_size % 2 == 1, "policy.kernel_size", self.kernel_size,
               "must be odd and >= 1")
        _at_least("policy.n_groups", self.n_groups, 1)
        for dim in self.down_dims:
            _check(dim % self.n_groups == 0, "policy.n_groups", self.n_groups,
                   f"must divide every down_dims channel count ({self.down_dims})")
        # sin and cos halves, each with at least two frequencies (unet.SinusoidalStepEmbedding)
        _check(self.diffusion_step_embed_dim >= 4 and self.diffusion_step_embed_dim % 2 == 0,
               "policy.diffusion_step_embed_dim", self.diffusion_step_embed_dim, "must be even and >= 4")
        _at_least("policy.num_train_timesteps", self.num_train_timesteps, 1)
        _check(1 <= self.num_inference_steps <= self.num_train_timesteps, "policy.num_inference_steps",
               self.num_inference_steps, f"must be in [1, num_train_timesteps = {self.num_train_timesteps}]")


@dataclass
class PipelineConfig:
    """The methods that run, each under the DVC stage family that reads what it reads: `train_on_tokens@`
    and `eval_on_tokens@` depend on the token store and the encoder; `train@`/`eval@` on the demo store
    only, so an encoder change leaves those methods' results up to date. (DVC cannot compute these lists;
    they are checked against each method's declaration in vggtdp/methods/<name>/configuration.py.) A method configured under
    `methods` but in neither list does not run."""

    token_methods: list[str] = field(default_factory=lambda: ["vggt_dp"])
    demo_methods: list[str] = field(default_factory=lambda: ["dp", "dp3", "state"])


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
    # With demos.view_augment copies: a training sample takes its camera pose from one of the 1 + copies (0: the
    # nominal cameras) for its whole observation window ("window": a camera placed elsewhere) or for each frame
    # on its own ("frame": a camera shaking between frames). Without copies it changes nothing.
    view_draw: Literal["window", "frame"] = "window"

    def __post_init__(self):
        for name in ("epochs", "batch_size", "checkpoint_every", "threads", "log_every"):
            _at_least(f"train.{name}", getattr(self, name), 1)
        _positive("train.lr", self.lr)
        _check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), "train.betas", self.betas,
               "must be two numbers in [0, 1)")
        _positive("train.eps", self.eps)  # AdamW divides by sqrt(v) + eps
        _at_least("train.weight_decay", self.weight_decay, 0)
        _at_least("train.warmup_steps", self.warmup_steps, 0)
        _check(len(self.seeds) > 0 and len(set(self.seeds)) == len(self.seeds) and min(self.seeds) >= 0,
               "train.seeds", self.seeds, "must be a non-empty list of distinct integers >= 0")
        _positive("train.ema_power", self.ema_power)  # EMA warm-up: decay = 1 - (1 + step) ** -power
        _check(0 < self.ema_max_decay < 1, "train.ema_max_decay", self.ema_max_decay, "must be in (0, 1)")
        _check_device("train.device", self.device)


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
    # each snapshot on its own episodes: the j-th (by epoch) on seed + j * n_episodes ..., as the paper's public
    # code, whose environment ignores the seed, draws new goals at every evaluation (so its top-k is a maximum
    # over noisy draws); false: every snapshot on the same seeds
    fresh_seeds: bool = False
    # Beside the protocol, the best snapshot of each training seed is also rolled out from the first
    # `demo_episodes` demo seeds (does it replay what it was shown?) and from `check_episodes` seeds
    # check_seed ... that no choice was made on (does it generalise, or was the snapshot picked by luck?).
    demo_episodes: int = 10  # at most the task's demos
    check_episodes: int = 20
    check_seed: int = 200_000
    # the best snapshot's condition probed and its open loop on the demos (needs the probe stage's frames);
    # false: success only, as a campaign that reads nothing else wants
    diagnostics: bool = True
    # the first this many protocol episodes of every snapshot render every frame and are saved as GIFs
    # (the eval stage's videos/<method>/<task>/, and MLflow), successes and failures named so
    video_episodes: int = 4
    # actions executed of each predicted chunk before the policy is called again (null: policy.n_action_steps,
    # as trained); fewer means more closed-loop correction and more policy calls, with the same weights
    n_action_steps: int | None = None
    device: str = "auto"
    threads: int = 1

    def __post_init__(self):
        if self.snapshots is not None:
            _at_least("eval.snapshots", self.snapshots, 1)
        if self.n_action_steps is not None:
            _at_least("eval.n_action_steps", self.n_action_steps, 1)
        for name in ("n_episodes", "max_steps", "every_epochs", "top_k", "n_envs", "threads"):
            _at_least(f"eval.{name}", getattr(self, name), 1)
        for name in ("demo_episodes", "check_episodes", "video_episodes", "seed", "check_seed"):
            _at_least(f"eval.{name}", getattr(self, name), 0)
        _check_device("eval.device", self.device)
        _check(self.max_steps <= METAWORLD_MAX_PATH_LENGTH, "eval.max_steps", self.max_steps,
               f"must be <= {METAWORLD_MAX_PATH_LENGTH} (MetaWorld's episode limit)")
        if self.fresh_seeds:
            _check(self.snapshots is not None, "eval.fresh_seeds", self.fresh_seeds,
                   "needs eval.snapshots (a count of snapshots, so that their seeds are known before training)")

    def snapshot_seeds(self, index: int) -> list[int]:
        """The protocol's episode seeds of the index-th snapshot (by epoch) of a training seed: its own with
        fresh_seeds, else the same for every snapshot."""
        first = self.seed + (index * self.n_episodes if self.fresh_seeds else 0)
        return list(range(first, first + self.n_episodes))

    @property
    def protocol_seeds(self) -> range:
        """Every seed the protocol's snapshots are rolled out on."""
        return range(self.seed, self.seed + self.n_episodes * (self.snapshots if self.fresh_seeds else 1))


@dataclass
class DiagnoseConfig:
    """Where the episode's information is lost (vggtdp.evaluation.probes, policy_checks): first frames of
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
        _at_least("diagnose.seed", self.seed, 0)
        _at_least("diagnose.threads", self.threads, 1)

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.n_episodes))

    @property
    def n_train(self) -> int:
        return int(round(self.train_fraction * self.n_episodes))


@dataclass
class GoalFramesConfig:
    """Frames for a goal estimator (methods.vggt_dp.goal_estimator: frames), the `goal_frames@<task>` stage: each of
    `episodes` new episodes (seeds seed ..., apart from the demo, evaluation and diagnose seeds) is reset and its arm
    moved by random actions, `frames_per_episode` frames `random_steps` steps apart, each encoded by the frozen
    encoder and labelled with the goal's position. Many goals, none of them a demo's: this departs from the paper's
    ten demos. 0 episodes: the stage writes an empty set (the paper's pipeline)."""

    episodes: int = 0
    frames_per_episode: int = 4
    random_steps: int = 10
    seed: int = 3_000_000

    def __post_init__(self):
        _at_least("goal_frames.episodes", self.episodes, 0)
        for name in ("frames_per_episode", "random_steps"):
            _at_least(f"goal_frames.{name}", getattr(self, name), 1)
        _at_least("goal_frames.seed", self.seed, 0)
        _check(self.frames_per_episode * self.random_steps <= METAWORLD_MAX_PATH_LENGTH, "goal_frames.random_steps",
               self.random_steps, f"times goal_frames.frames_per_episode ({self.frames_per_episode}) must be <= "
                                  f"{METAWORLD_MAX_PATH_LENGTH} (MetaWorld's episode limit)")

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))


@dataclass
class ViewpointConfig:
    """Camera-viewpoint perturbation: per-step roll/pitch/yaw noise uniform in [-d, +d] degrees (the paper's), and
    fixed offsets: each camera turned by exactly d degrees about an axis drawn per episode, held for the whole
    episode (a camera knocked once, the deployment case)."""

    task: str = "stick-pull-v3"
    method: str = "vggt_dp"
    degrees: list[float] = field(default_factory=lambda: [0.0, 5.0, 10.0, 15.0])
    offsets: list[float] = field(default_factory=list)  # fixed offsets, degrees ([]: none)
    cameras: list[str] | None = None  # perturbed cameras (null: every camera the policy sees)
    # the observations' extrinsics (and DP3's point clouds) from the moved camera's true pose, a calibrated rig;
    # false: from the nominal pose, a camera out of calibration
    calibrated: bool = True
    n_episodes: int = 20

    def __post_init__(self):
        _check(len(self.degrees) > 0 and all(0 <= d <= 180 for d in self.degrees), "viewpoint.degrees",
               self.degrees, "must be a non-empty list of angles in [0, 180]")
        _check(all(0 < d <= 180 for d in self.offsets), "viewpoint.offsets", self.offsets,
               "must be angles in (0, 180] (the unperturbed point is viewpoint.degrees' 0)")
        if self.cameras is not None:
            _check_cameras("viewpoint.cameras", self.cameras)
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
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    methods: dict[str, dict | None] = field(default_factory=lambda: {"vggt_dp": {}})
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    viewpoint: ViewpointConfig = field(default_factory=ViewpointConfig)
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)
    goal_frames: GoalFramesConfig = field(default_factory=GoalFramesConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)

    def __post_init__(self):
        check_params(self)  # the rules between sections, each naming its key

    @property
    def run_methods(self) -> list[str]:
        """The methods the pipeline trains and evaluates (`pipeline`), in the order of `methods`."""
        listed = set(self.pipeline.token_methods) | set(self.pipeline.demo_methods)
        return [m for m in self.methods if m in listed]

    @property
    def encoder_cameras(self) -> list[str]:
        return list(self.encoder.cameras or self.env.cameras)

    def method(self, name: str) -> Any:
        """The config of method `name` (`methods.<name>`); a ConfigError, not a KeyError, when it is absent."""
        _methods.get(name)  # a ConfigError naming the method folders when there is none of that name
        if name not in self.methods:
            raise ConfigError(f"methods.{name}", MISSING, f"the params file configures only the methods "
                              f"{sorted(self.methods)}; add a methods.{name} section (see the project's params.yaml)")
        return self.methods[name]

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


# Sections that name what runs: a partial mapping's `tasks` or `methods` replaces the default's list of
# names (each named entry still merges over the default's entry of that name).
_SELECTIONS = ("tasks", "methods")


def _merge(data: Any, defaults: Any, select: bool = False) -> Any:
    """`data` over `defaults`: mappings merge key by key, any other value in `data` replaces the default."""
    if not (isinstance(defaults, dict) and isinstance(data, (dict, type(None)))):
        return data
    merged = {} if select else dict(defaults)
    merged.update({k: _merge(v, defaults.get(k)) for k, v in (data or {}).items()})
    return merged


def parse_params(data: dict | None, defaults: dict | str | Path | None = None) -> Params:
    """Validate a params mapping (a params file's content) into `Params`.

    Every top-level section must be there: one left out would otherwise take the dataclasses' own
    defaults, which are not params.yaml's (e.g. train.epochs 30, train.lr 1e-4, all ten tasks), silently.
    A caller that gives only what it changes (a test's small profile) passes `defaults`, a mapping or a
    params file, usually `PROJECT_PARAMS` (the project's params.yaml): `data` is merged over it, mapping
    by mapping; under `tasks` and `methods`, `data` names which tasks and methods there are (and
    `pipeline` then lists those methods only, unless `data` gives it).
    """
    _check(isinstance(data, dict) or data is None, "params", data, "params.yaml must hold a mapping")
    data = data or {}
    if defaults is not None:
        base = defaults if isinstance(defaults, dict) else _read_yaml(Path(defaults))
        merged = {**base, **{k: _merge(v, base.get(k), select=k in _SELECTIONS) for k, v in data.items()}}
        if "methods" in data and "pipeline" not in data:  # the stage families of the methods it names
            merged["pipeline"] = {group: [m for m in names if m in data["methods"]]
                                  for group, names in (base.get("pipeline") or {}).items()}
        data = merged
    return build(Params, data, required=True)


def _read_yaml(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"params file {path} not found: run from the project root or pass --params")
    with path.open() as f:
        try:
            return yaml.safe_load(f)
        except yaml.YAMLError as err:
            raise ConfigError("params", str(path), f"is not valid YAML: {err}") from None


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate a params file; it must hold every section (see `parse_params`)."""
    return parse_params(_read_yaml(Path(path)))


def to_dict(section: Any) -> dict:
    """A config object back to plain data (for MLflow params and zarr attributes)."""
    return dataclasses.asdict(section)
