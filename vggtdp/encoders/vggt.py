"""The VGGT aggregator (facebookresearch/vggt, ``vggt/models/aggregator.py``), written compactly.

Only what the aggregator computes is reproduced (no camera/depth/point/track heads), with the
official parameter names so that the ``aggregator.*`` part of the ``facebook/VGGT-1B`` checkpoint
loads as is. Facts the numbers depend on are listed in shared/fixtures/vggt/README.md; the
fixtures there are what the tests check this module against.

Layout of one forward pass, images [B, S, 3, H, W] in [0, 1]:
  ImageNet normalisation -> patch embed per frame (DINOv2 ViT or one conv) -> prepend a camera
  token and R register tokens (slot 0 for the first frame, slot 1 for the others) -> `depth`
  pairs of (frame attention within each frame, global attention across the S frames); each
  pair's two outputs are concatenated into one [B, S, P, 2C] tensor.
"""

from __future__ import annotations

import hashlib
import logging
import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

CHECKPOINT_PARAM = "encoder.checkpoint"  # the params.yaml key that takes a local weight file
AGGREGATOR_PREFIX = "aggregator."

PRESETS: dict[str, dict] = {
    # The official VGGT-1B aggregator: DINOv2 ViT-L/14 with registers + 24 frame/global pairs.
    "vggt-1b": {
        "img_size": 518,
        "patch_size": 14,
        "embed_dim": 1024,
        "depth": 24,
        "num_heads": 16,
        "mlp_ratio": 4.0,
        "num_register_tokens": 4,
        "patch_embed": "dinov2",
        "patch_embed_dim": 1024,
        "patch_embed_depth": 24,
        "patch_embed_heads": 16,
    },
    # A 4.1M-parameter aggregator that a 2-core CPU can pretrain (stage `pretrain`) and run in closed loop:
    # a one-block DINOv2 patch embed (its absolute position embedding is what lets the camera token
    # locate the scene in the image; the conv patch embed has none) + 4 frame/global pairs.
    "cpu-small": {
        "img_size": 112,
        "patch_size": 14,
        "embed_dim": 192,
        "depth": 4,
        "num_heads": 6,
        "mlp_ratio": 4.0,
        "num_register_tokens": 4,
        "patch_embed": "dinov2",
        "patch_embed_dim": 192,
        "patch_embed_depth": 1,
        "patch_embed_heads": 6,
    },
}

_PATCH_EMBEDS = ("dinov2", "conv")
_DINOV2_KEYS = ("patch_embed_dim", "patch_embed_depth", "patch_embed_heads")
_COMMON_KEYS = ("img_size", "embed_dim", "depth", "num_heads", "mlp_ratio", "num_register_tokens",
                "patch_embed")
_OPTIONAL_DEFAULTS = {"patch_size": 14}


class CheckpointMismatchError(ValueError):
    """A checkpoint's aggregator tensors do not match the module's parameters one to one."""


# ----------------------------------------------------------------------------- config


def preset_config(name: str) -> dict:
    """A copy of a preset architecture, so callers may edit it freely."""
    if name not in PRESETS:
        raise ValueError(f"unknown aggregator preset {name!r}; allowed: {sorted(PRESETS)}")
    return dict(PRESETS[name])


def validate_config(config: dict) -> dict:
    """Check an architecture dict and return it complete (defaults filled in)."""
    if not isinstance(config, dict):
        raise ValueError(f"aggregator config must be a dict, got {type(config).__name__}")
    allowed = set(_COMMON_KEYS) | set(_DINOV2_KEYS) | set(_OPTIONAL_DEFAULTS)
    unknown = sorted(set(config) - allowed)
    if unknown:
        raise ValueError(f"unknown aggregator config key(s) {unknown}; allowed: {sorted(allowed)}")
    cfg = {**_OPTIONAL_DEFAULTS, **config}

    patch_embed = cfg.get("patch_embed")
    if patch_embed not in _PATCH_EMBEDS:
        raise ValueError(f"aggregator config 'patch_embed' is {patch_embed!r}; allowed: {list(_PATCH_EMBEDS)}")
    required = list(_COMMON_KEYS) + (list(_DINOV2_KEYS) if patch_embed == "dinov2" else [])
    missing = [k for k in required if cfg.get(k) is None]
    if missing:
        raise ValueError(f"aggregator config is missing key(s) {missing} (patch_embed={patch_embed!r})")
    if patch_embed == "conv":
        # A typed config may carry the DINOv2 fields as None; a value would silently do nothing.
        stray = [k for k in _DINOV2_KEYS if cfg.get(k) is not None]
        if stray:
            raise ValueError(f"aggregator config key(s) {stray} only apply to patch_embed 'dinov2', "
                             f"not 'conv'; remove them or set them to null")
        for k in _DINOV2_KEYS:
            cfg.pop(k, None)

    def positive_int(key):
        value = cfg[key]
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"aggregator config {key!r} is {value!r}; allowed: a positive integer")

    for key in ("img_size", "patch_size", "embed_dim", "depth", "num_heads") + (
            _DINOV2_KEYS if patch_embed == "dinov2" else ()):
        positive_int(key)
    r = cfg["num_register_tokens"]
    if isinstance(r, bool) or not isinstance(r, int) or r < 0:
        raise ValueError(f"aggregator config 'num_register_tokens' is {r!r}; allowed: an integer >= 0")
    m = cfg["mlp_ratio"]
    if isinstance(m, bool) or not isinstance(m, (int, float)) or m <= 0:
        raise ValueError(f"aggregator config 'mlp_ratio' is {m!r}; allowed: a positive number")
    cfg["mlp_ratio"] = float(m)
    if cfg["img_size"] % cfg["patch_size"]:
        raise ValueError(f"aggregator config 'img_size' is {cfg['img_size']}; allowed: a multiple of "
                         f"patch_size {cfg['patch_size']}")
    dim, heads = cfg["embed_dim"], cfg["num_heads"]
    # 2D RoPE rotates each half of a head's channels by half-rotation: head_dim must split in four.
    if dim % heads or (dim // heads) % 4:
        raise ValueError(f"aggregator config 'embed_dim' {dim} / 'num_heads' {heads} must give a head "
                         f"dimension that is a multiple of 4 (2D RoPE)")
    if patch_embed == "dinov2":
        if cfg["patch_embed_dim"] != dim:
            # The reference concatenates the ViT's patch tokens with the camera/register tokens
            # directly, with no projection, so the two widths must agree.
            raise ValueError(f"aggregator config 'patch_embed_dim' is {cfg['patch_embed_dim']}; allowed: "
                             f"equal to embed_dim {dim}")
        if cfg["patch_embed_dim"] % cfg["patch_embed_heads"]:
            raise ValueError(f"aggregator config 'patch_embed_heads' {cfg['patch_embed_heads']} must divide "
                             f"patch_embed_dim {cfg['patch_embed_dim']}")
    return cfg


# ----------------------------------------------------------------------------- layers


class LayerScale(nn.Module):
    def __init__(self, dim: int, init_value: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_value)))

    def forward(self, x):
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()  # exact erf GELU, as the reference
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


def _rotate_quarters(x):
    """Rotate-half applied separately to each half of the head dim (rows | columns)."""
    a, b, c, d = x.chunk(4, dim=-1)
    return torch.cat((-b, a, -d, c), dim=-1)


def rope_tables(positions: torch.Tensor, head_dim: int, base: float = 100.0):
    """cos/sin tables [N, head_dim] for 2D RoPE.

    positions: [N, 2] integer (row, column). The first half of the head dim is rotated by the row,
    the second half by the column, each with the frequencies base^(-2i/d) of a d = head_dim/2 RoPE.
    """
    d = head_dim // 2
    inv_freq = 1.0 / (base ** (torch.arange(0, d, 2, device=positions.device).float() / d))
    angles = positions.float()[..., None] * inv_freq  # [N, 2, d/2]
    angles = torch.cat((angles, angles), dim=-1).flatten(-2)  # [N, head_dim]: row(d) | column(d)
    return angles.cos(), angles.sin()


class Attention(nn.Module):
    # Under bf16 autocast, compute the attention itself in float32: on CPU the bf16 flash-attention
    # backward is about 6x slower than the float32 one (set by training code; inference keeps bf16).
    float32_attention = False

    def __init__(self, dim: int, num_heads: int, qk_norm: bool):
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.q_norm = nn.LayerNorm(self.head_dim) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(self.head_dim) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim)

    def forward(self, x, rope=None):
        B, N, C = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k = self.q_norm(q), self.k_norm(k)
        if rope is not None:
            cos, sin = (t.to(q.dtype) for t in rope)
            q = q * cos + _rotate_quarters(q) * sin
            k = k * cos + _rotate_quarters(k) * sin
        if self.float32_attention:
            with torch.autocast(x.device.type, enabled=False):
                x = F.scaled_dot_product_attention(q.float(), k.float(), v.float())
        else:
            if q.dtype != v.dtype:  # under autocast the LayerNorm output stays float32
                q, k = q.to(v.dtype), k.to(v.dtype)
            x = F.scaled_dot_product_attention(q, k, v)
        return self.proj(x.transpose(1, 2).reshape(B, N, C))


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale (DINOv2 and VGGT share this layout)."""

    def __init__(self, dim, num_heads, mlp_ratio, *, norm_eps, init_value, qk_norm):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = Attention(dim, num_heads, qk_norm)
        self.ls1 = LayerScale(dim, init_value)
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim, init_value)

    def forward(self, x, rope=None):
        x = x + self.ls1(self.attn(self.norm1(x), rope))
        return x + self.ls2(self.mlp(self.norm2(x)))


class ConvPatchEmbed(nn.Module):
    """One Conv2d patch x patch, stride patch: [N, 3, H, W] -> [N, (H/p)(W/p), C]."""

    def __init__(self, patch_size: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class DinoV2PatchEmbed(nn.Module):
    """DINOv2 ViT with register tokens; returns only its final-normed patch tokens."""

    def __init__(self, img_size, patch_size, dim, depth, num_heads, num_register_tokens):
        super().__init__()
        self.patch_size = patch_size
        grid = img_size // patch_size
        self.patch_embed = ConvPatchEmbed(patch_size, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + grid * grid, dim))
        # Absent (not empty) without registers, as in DINOv2, so state_dict keys match.
        self.register_tokens = nn.Parameter(torch.zeros(1, num_register_tokens, dim)) if num_register_tokens else None
        self.mask_token = nn.Parameter(torch.zeros(1, dim), requires_grad=False)  # unused at inference
        self.blocks = nn.ModuleList(
            Block(dim, num_heads, 4.0, norm_eps=1e-6, init_value=1.0, qk_norm=False) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6)

    def _pos_embed(self, rows: int, cols: int, dtype):
        n = self.pos_embed.shape[1] - 1
        if rows * cols == n and rows == cols:
            return self.pos_embed
        side = math.isqrt(n)
        grid = self.pos_embed[:, 1:].float().reshape(1, side, side, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, size=(rows, cols), mode="bicubic", antialias=True)
        grid = grid.permute(0, 2, 3, 1).reshape(1, rows * cols, -1)
        return torch.cat((self.pos_embed[:, :1].float(), grid), dim=1).to(dtype)

    def forward(self, x):
        rows, cols = x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size
        x = self.patch_embed(x)
        x = torch.cat((self.cls_token.expand(x.shape[0], -1, -1), x), dim=1)
        x = x + self._pos_embed(rows, cols, x.dtype)
        r = 0
        if self.register_tokens is not None:
            r = self.register_tokens.shape[1]
            x = torch.cat((x[:, :1], self.register_tokens.expand(x.shape[0], -1, -1), x[:, 1:]), dim=1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)[:, 1 + r:]


def _first_and_others(token: torch.Tensor, B: int, S: int):
    """[1, 2, X, C] -> [B*S, X, C]: slot 0 for each sequence's first frame, slot 1 for the rest."""
    first = token[:, :1].expand(B, 1, *token.shape[2:])
    others = token[:, 1:].expand(B, S - 1, *token.shape[2:])
    return torch.cat((first, others), dim=1).reshape(B * S, *token.shape[2:])


class Aggregator(nn.Module):
    """VGGT's alternating frame/global attention aggregator. Build it with `build_aggregator`."""

    def __init__(self, config: dict):
        super().__init__()
        cfg = validate_config(config)
        self.config = cfg
        self.patch_size = cfg["patch_size"]
        dim, R = cfg["embed_dim"], cfg["num_register_tokens"]
        if cfg["patch_embed"] == "conv":
            self.patch_embed = ConvPatchEmbed(self.patch_size, dim)
        else:
            self.patch_embed = DinoV2PatchEmbed(cfg["img_size"], self.patch_size, cfg["patch_embed_dim"],
                                                cfg["patch_embed_depth"], cfg["patch_embed_heads"], R)

        def block():
            return Block(dim, cfg["num_heads"], cfg["mlp_ratio"], norm_eps=1e-5, init_value=0.01, qk_norm=True)

        self.frame_blocks = nn.ModuleList(block() for _ in range(cfg["depth"]))
        self.global_blocks = nn.ModuleList(block() for _ in range(cfg["depth"]))
        self.camera_token = nn.Parameter(torch.zeros(1, 2, 1, dim))
        self.register_token = nn.Parameter(torch.zeros(1, 2, R, dim))
        nn.init.normal_(self.camera_token, std=1e-6)
        nn.init.normal_(self.register_token, std=1e-6)
        self.patch_start_idx = 1 + R
        self.head_dim = dim // cfg["num_heads"]
        self.rope_base = 100.0
        # Non-persistent: the official checkpoint does not hold them.
        self.register_buffer("_resnet_mean", torch.empty(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_resnet_std", torch.empty(1, 1, 3, 1, 1), persistent=False)
        self.reset_buffers()

    def reset_buffers(self):
        """Fill the normalisation buffers; needed after `to_empty`, since no checkpoint holds them."""
        if self._resnet_mean.device.type != "meta":
            with torch.no_grad():
                self._resnet_mean.copy_(torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1))
                self._resnet_std.copy_(torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1))

    def _positions(self, rows: int, cols: int, device):
        # Patches at (row+1, col+1); camera and register tokens all at (0, 0).
        r, c = torch.meshgrid(torch.arange(rows, device=device), torch.arange(cols, device=device), indexing="ij")
        patches = torch.stack((r.flatten(), c.flatten()), dim=-1) + 1
        special = torch.zeros(self.patch_start_idx, 2, dtype=patches.dtype, device=device)
        return torch.cat((special, patches), dim=0)

    def forward(self, images: torch.Tensor, num_layers: int | None = None, last_only: bool = False):
        """images [B, S, 3, H, W] in [0, 1] -> (one [B, S, P, 2C] tensor per block pair, patch_start_idx).

        Two options the reference lacks, for feature extraction (the numbers are the same):
        `num_layers` stops after that many block pairs; `last_only` keeps only the last output
        (all 24 layers of VGGT-1B at 518 px take ~270 MB per frame).
        """
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be [B, S, 3, H, W], got {tuple(images.shape)}")
        B, S, _, H, W = images.shape
        p = self.patch_size
        if H % p or W % p:
            raise ValueError(f"image height and width must be multiples of the patch size {p}, "
                             f"got H={H}, W={W} (resize, e.g. to {max(p, H // p * p)}x{max(p, W // p * p)})")
        depth = len(self.frame_blocks)
        n = depth if num_layers is None else num_layers
        if not 1 <= n <= depth:
            raise ValueError(f"num_layers is {num_layers}; allowed: 1..{depth}")

        x = ((images - self._resnet_mean) / self._resnet_std).reshape(B * S, 3, H, W)
        patches = self.patch_embed(x)
        tokens = torch.cat((_first_and_others(self.camera_token, B, S),
                            _first_and_others(self.register_token, B, S), patches), dim=1)
        P, C = tokens.shape[1:]
        # RoPE tables once per forward: every block and both attention kinds use the same positions.
        cos, sin = rope_tables(self._positions(H // p, W // p, images.device), self.head_dim, self.rope_base)
        frame_rope = (cos, sin)
        global_rope = (cos.repeat(S, 1), sin.repeat(S, 1))

        outputs = []
        for i in range(n):
            tokens = self.frame_blocks[i](tokens.reshape(B * S, P, C), frame_rope)
            frame_out = tokens.reshape(B, S, P, C)
            tokens = self.global_blocks[i](tokens.reshape(B, S * P, C), global_rope)
            if not last_only or i == n - 1:
                outputs.append(torch.cat((frame_out, tokens.reshape(B, S, P, C)), dim=-1))
        return outputs, self.patch_start_idx


def build_aggregator(config: dict) -> Aggregator:
    """Build an aggregator from an architecture dict (see PRESETS for the names)."""
    return Aggregator(config)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ----------------------------------------------------------------------------- checkpoints


def _missing_file_error(path) -> FileNotFoundError:
    return FileNotFoundError(f"VGGT checkpoint not found: {path}. `{CHECKPOINT_PARAM}` in params.yaml takes "
                             f"a local file (.pt/.pth state_dict or .safetensors, official layout)")


def _read_state_dict(path: Path) -> dict:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file
        return load_file(str(path), device="cpu")
    if path.suffix in (".pt", ".pth"):
        # mmap keeps the 5 GB official file off the heap; only aggregator tensors get copied.
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        if not isinstance(state, dict):
            raise CheckpointMismatchError(f"{path}: expected a raw state_dict, got {type(state).__name__}")
        return state
    raise ValueError(f"unsupported checkpoint file type {path.suffix!r} ({path}); allowed: .pt, .pth, .safetensors")


def load_official_checkpoint(module: nn.Module, path) -> dict:
    """Load the `aggregator.*` tensors of an official-layout checkpoint into `module`, strictly.

    Every other key (camera_head.*, depth_head.*, point_head.*, track_head.*) is skipped. Every
    aggregator tensor must be used and every parameter filled with the same shape; otherwise a
    CheckpointMismatchError lists the missing, unexpected and mis-shaped keys.
    Returns {"path", "loaded", "skipped"}.
    """
    path = Path(path)
    if not path.is_file():
        raise _missing_file_error(path)
    state = _read_state_dict(path)
    ours = {k: v for k, v in state.items() if k.startswith(AGGREGATOR_PREFIX)}
    skipped = len(state) - len(ours)
    ours = {k[len(AGGREGATOR_PREFIX):]: v for k, v in ours.items()}
    expected = module.state_dict()

    missing = sorted(set(expected) - set(ours))
    unexpected = sorted(set(ours) - set(expected))
    misshaped = sorted(k for k in set(ours) & set(expected) if tuple(ours[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or misshaped:
        lines = [f"checkpoint {path} does not match the aggregator "
                 f"({len(ours)} '{AGGREGATOR_PREFIX}*' tensors in the file, {len(expected)} expected):"]
        if missing:
            lines.append("  missing: " + ", ".join(AGGREGATOR_PREFIX + k for k in missing))
        if unexpected:
            lines.append("  unexpected: " + ", ".join(AGGREGATOR_PREFIX + k for k in unexpected))
        for k in misshaped:
            lines.append(f"  shape mismatch: {AGGREGATOR_PREFIX}{k}: checkpoint {tuple(ours[k].shape)} "
                         f"vs model {tuple(expected[k].shape)}")
        raise CheckpointMismatchError("\n".join(lines))
    module.load_state_dict(ours, strict=True)
    logger.info("loaded %d aggregator tensors from %s (%d other keys skipped)", len(ours), path, skipped)
    return {"path": str(path), "loaded": len(ours), "skipped": skipped}


def resolve_checkpoint(path: str | None, repo_id: str = "facebook/VGGT-1B", filename: str = "model.pt") -> Path:
    """A local checkpoint path if given (it must exist), else the file fetched from the Hugging Face hub."""
    if path is not None:
        local = Path(path).expanduser()
        if not local.is_file():
            raise _missing_file_error(local)
        return local
    try:
        from huggingface_hub import hf_hub_download
        return Path(hf_hub_download(repo_id=repo_id, filename=filename))
    except Exception as err:  # offline, DNS, HTTP, missing cache: all mean "no weights from the hub"
        raise RuntimeError(f"could not download {filename} of {repo_id} from the Hugging Face hub: this machine "
                           f"could not reach the hub ({type(err).__name__}: {err}). Download the file elsewhere "
                           f"and set `{CHECKPOINT_PARAM}` in params.yaml to its local file path.") from err


def file_sha256(path, chunk_size: int = 1 << 22) -> str:
    """Hex sha256 of a file, read in chunks (weight files are gigabytes)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(chunk_size):
            digest.update(chunk)
    return digest.hexdigest()
