"""The geometry model pretrained on simulator renders: the project's VGGT aggregator + a camera head on
the camera token + a light dense depth head (with confidence) on patch tokens of several layers.

Parameter names follow the official VGGT checkpoint: `aggregator.*`, `camera_head.*`, `depth_head.*`,
so `vggtdp.encoders.vggt.load_official_checkpoint` loads the aggregator out of the file like VGGT-1B's.
The heads are lighter than VGGT's (an MLP instead of the iterative camera trunk, a small convolutional
upsampler instead of the DPT), sized for a 2-core CPU. With `camera_rays`, a ray head (`ray_head.*`)
predicts each patch's ray direction in the world frame, and the pose encoding's rotation is fitted to
those rays: at equal steps, that is a fifth closer than the camera head's own rotation (issue 7 notes).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from vggtdp.encoders.vggt import Attention, build_aggregator, validate_config
from vggtdp.pretraining.geometry import (
    POSE_ENCODING_DIM,
    camera_ray_directions,
    relative_pose_encoding,
    rotation_from_rays,
    with_relative_rotations,
)

FORMAT = "vggtdp-geometry-3"  # 2: the depth head reads the image too; 3: the ray head


class CameraHead(nn.Module):
    """Last layer's tokens -> pose encoding [B, S, 9]: the camera token, and (attention_pool) the view's patch
    tokens pooled by attention with the camera token as the query, through an MLP."""

    def __init__(self, token_dim: int, hidden: int, attention_pool: bool = False, heads: int = 4):
        super().__init__()
        self.norm = nn.LayerNorm(token_dim)
        self.attention_pool = attention_pool
        width = token_dim
        if attention_pool:
            self.patch_norm = nn.LayerNorm(token_dim)
            self.pool = nn.MultiheadAttention(token_dim, heads, batch_first=True)
            width = 2 * token_dim
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, POSE_ENCODING_DIM))

    def set_prior(self, mean_encoding: torch.Tensor) -> None:
        """Start from the mean pose (of the training set): the head then learns the deviations."""
        with torch.no_grad():
            self.mlp[-1].weight.mul_(0.1)
            self.mlp[-1].bias.copy_(mean_encoding)

    def forward(self, camera_tokens: torch.Tensor, patch_tokens: torch.Tensor | None = None) -> torch.Tensor:
        x = self.norm(camera_tokens)
        if self.attention_pool:
            B, S, N, D = patch_tokens.shape
            patches = self.patch_norm(patch_tokens).reshape(B * S, N, D)
            pooled, _ = self.pool(x.reshape(B * S, 1, D), patches, patches, need_weights=False)
            x = torch.cat((x, pooled.reshape(B, S, D)), dim=-1)
        return self.mlp(x)


class RayHead(nn.Module):
    """Last layer's patch tokens [B, S, N, 2C] -> unit ray directions [B, S, N, 3] in the world frame: one
    target per patch instead of one pose per view (RayDiffusion's argument: a dense, local target is
    easier to regress than a global pose, and the fit over N rays averages their errors)."""

    def __init__(self, token_dim: int, hidden: int):
        super().__init__()
        self.norm = nn.LayerNorm(token_dim)
        self.mlp = nn.Sequential(nn.Linear(token_dim, hidden), nn.GELU(), nn.Linear(hidden, 3))

    def forward(self, patch_tokens: torch.Tensor) -> torch.Tensor:
        rays = self.mlp(self.norm(patch_tokens))
        return rays / rays.norm(dim=-1, keepdim=True).clamp(min=1e-6)


IMAGE_STEM_CHANNELS = 8


def _conv_block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.GroupNorm(min(8, c_out), c_out), nn.GELU())


class DepthHead(nn.Module):
    """Patch tokens of `len(layers)` aggregator layers (+ the image) -> metric depth and confidence at full
    resolution.

    Each layer's tokens are normalised and projected, summed on the patch grid, then upsampled in
    three bilinear steps (to 1/4, 1/2 and full size) with a conv block after each; before the last, a
    one-conv stem of the RGB image is concatenated, because the tokens (one per 14 px patch) do not
    place depth edges to the pixel: more than half of the held-out depth error was within 2 px of an
    edge (issue 7 notes). The full-resolution block has no GroupNorm (scored no worse without it).
    Depth = exp(x) (positive, metres), confidence = 1 + exp(y) (as VGGT: >= 1, so the depth error
    keeps its gradient everywhere and the -alpha * log(c) term only up-weights pixels it predicts well)."""

    def __init__(self, token_dim: int, layers: list[int], features: int):
        super().__init__()
        self.layers = list(layers)
        self.project = nn.ModuleList(nn.Sequential(nn.LayerNorm(token_dim), nn.Linear(token_dim, features))
                                     for _ in self.layers)
        widths = [features, features, features // 2, features // 4]
        self.grid = _conv_block(widths[0], widths[1])
        self.up = nn.ModuleList(_conv_block(widths[i], widths[i + 1]) for i in range(1, 3))
        self.image_stem = nn.Sequential(nn.Conv2d(3, IMAGE_STEM_CHANNELS, 3, padding=1), nn.GELU())
        self.last = nn.Sequential(nn.Conv2d(widths[3] + IMAGE_STEM_CHANNELS, widths[3], 3, padding=1), nn.GELU())
        self.out = nn.Conv2d(widths[3], 2, 3, padding=1)
        self.log_depth_bias = nn.Parameter(torch.zeros(()))

    def set_prior(self, mean_depth: float) -> None:
        with torch.no_grad():
            self.log_depth_bias.fill_(float(torch.log(torch.tensor(mean_depth))))

    def forward(self, layer_tokens: list[torch.Tensor], images: torch.Tensor, patch_size: int):
        """layer_tokens: one [B, S, N_p, 2C] tensor per entry of `layers`, images [B, S, 3, H, W] in [0, 1]
        -> depth, confidence [B, S, H, W]."""
        B, S, N, _ = layer_tokens[0].shape
        H, W = images.shape[-2:]
        rows, cols = H // patch_size, W // patch_size
        x = sum(project(tokens) for project, tokens in zip(self.project, layer_tokens))
        x = x.reshape(B * S, rows, cols, -1).permute(0, 3, 1, 2)
        x = self.grid(x)
        for block, scale in zip(self.up, (4, 2)):
            x = block(F.interpolate(x, size=(H // scale, W // scale), mode="bilinear", align_corners=False))
        x = F.interpolate(x, size=(H, W), mode="bilinear", align_corners=False)
        x = self.last(torch.cat((x, self.image_stem(images.reshape(B * S, 3, H, W))), dim=1))
        x = self.out(x).float()
        depth = torch.exp(x[:, 0] + self.log_depth_bias)
        confidence = 1 + torch.exp(x[:, 1].clamp(max=10.0))  # >= 1 (VGGT): hard pixels are never ignored
        return depth.reshape(B, S, H, W), confidence.reshape(B, S, H, W)


class GeometryModel(nn.Module):
    """images [B, S, 3, H, W] in [0, 1] -> {"pose_encoding" [B, S, 9], "depth", "depth_conf" [B, S, H, W]},
    and with camera_rays also "rays" [B, S, N_p, 3] and "camera_encoding" [B, S, 9] (the camera head's own
    encoding, which the camera loss trains; "pose_encoding" takes its rotation from the rays)."""

    def __init__(self, arch: dict, depth_layers: list[int], head_features: int, camera_hidden: int,
                 camera_attention_pool: bool = False, camera_per_view: bool = False, camera_rays: bool = False):
        super().__init__()
        arch = validate_config(dict(arch))
        depth = arch["depth"]
        bad = [i for i in depth_layers if not -depth <= i < depth]
        if bad or not depth_layers:
            raise ValueError(f"depth head layers {depth_layers}: each must index the aggregator's {depth} layers")
        self.arch = arch
        self.depth_layers = [i % depth for i in depth_layers]
        self.head_features, self.camera_hidden = head_features, camera_hidden
        self.camera_attention_pool = camera_attention_pool
        # per_view: each view's camera token gives its pose in a scene frame the model learns, and the
        # relative encoding is computed from them (a fixed scene has such a frame; the composition is exact)
        self.camera_per_view = camera_per_view
        token_dim = 2 * arch["embed_dim"]
        self.aggregator = build_aggregator(arch)
        for module in self.aggregator.modules():  # bf16 training: matmuls in bf16, attention in float32
            if isinstance(module, Attention):
                module.float32_attention = True
        self.camera_head = CameraHead(token_dim, camera_hidden, camera_attention_pool)
        self.depth_head = DepthHead(token_dim, self.depth_layers, head_features)
        self.camera_rays = camera_rays
        self.ray_head = RayHead(token_dim, camera_hidden) if camera_rays else None

    def heads_config(self) -> dict:
        return {"depth_layers": self.depth_layers, "head_features": self.head_features,
                "camera_hidden": self.camera_hidden, "camera_attention_pool": self.camera_attention_pool,
                "camera_per_view": self.camera_per_view, "camera_rays": self.camera_rays}

    def forward_heads(self, layers: list[torch.Tensor], start: int, images: torch.Tensor) -> dict:
        """The heads on aggregator outputs (all layers) of `images`, for callers that ran the aggregator themselves.
        The camera head runs in float32 even under bf16 autocast (it is tiny, and the pose composition wants
        the precision); the depth head's convolutions follow the autocast: 1.7x faster in bf16 here."""
        patch_size = self.aggregator.patch_size
        out = {}
        with torch.autocast(layers[-1].device.type, enabled=False):
            last = layers[-1].float()
            per_view = self.camera_head(last[:, :, 0], last[:, :, start:])
            pose = relative_pose_encoding(per_view) if self.camera_per_view else per_view
            if self.ray_head is not None:
                rays = self.ray_head(last[:, :, start:])
                with torch.no_grad():  # the rays are trained by their own loss, not through the fit
                    camera = camera_ray_directions(per_view[..., 7:], images.shape[-2:], patch_size)
                    rotations = rotation_from_rays(rays, camera)
                out = {"rays": rays, "camera_encoding": pose.float()}
                pose = with_relative_rotations(pose.detach(), rotations)
        depth, confidence = self.depth_head([layers[i][:, :, start:] for i in self.depth_layers], images, patch_size)
        return {"pose_encoding": pose.float(), "depth": depth, "depth_conf": confidence, **out}

    def forward(self, images: torch.Tensor) -> dict:
        layers, start = self.aggregator(images)
        return self.forward_heads(layers, start, images)


def save_geometry_checkpoint(model: GeometryModel, path: str | Path, metadata: dict | None = None,
                             dtype: torch.dtype = torch.float16) -> Path:
    """One .safetensors file in the official layout (aggregator.*, camera_head.*, depth_head.*), tensors in
    `dtype`; the architecture and head settings go into its metadata so `load_geometry_model` can rebuild it.
    Written to a temporary name and renamed: a kill never leaves half a file."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to("cpu", dtype if v.is_floating_point() else v.dtype).contiguous()
             for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "arch": json.dumps(model.arch, sort_keys=True),
            "heads": json.dumps(model.heads_config(), sort_keys=True),
            **{k: json.dumps(v, sort_keys=True, default=str) for k, v in (metadata or {}).items()}}
    tmp = path.with_name(path.name + ".tmp")
    save_file(state, str(tmp), metadata=meta)
    tmp.replace(path)
    return path


def read_checkpoint_metadata(path: str | Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    return {k: (v if k == "format" else json.loads(v)) for k, v in meta.items()}


def load_geometry_model(path: str | Path) -> GeometryModel:
    """Rebuild a GeometryModel (fp32) from a file written by `save_geometry_checkpoint`."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"geometry checkpoint not found: {path} (written by `dvc repro pretrain`)")
    meta = read_checkpoint_metadata(path)
    found = meta.get("format")
    if found != FORMAT:
        what = ("was written for an older design of the heads: regenerate it with `dvc repro -f pretrain`"
                if str(found).startswith("vggtdp-geometry-") else "is not a geometry checkpoint of this project")
        raise ValueError(f"{path} {what} (format {found!r}, expected {FORMAT!r})")
    model = GeometryModel(meta["arch"], **meta["heads"])
    model.load_state_dict({k: v.float() for k, v in load_file(str(path)).items()}, strict=True)
    return model
