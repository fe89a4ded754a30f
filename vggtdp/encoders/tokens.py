"""Frozen VGGT features for the policy, and frame-wise token reuse (FTR) for closed-loop control.

Token layout: each camera view of a frame gives its camera token followed by its N_p patch tokens
(optionally with the R register tokens between them), each 2C wide (frame-attention output
concatenated with global-attention output of one aggregator layer).

When FTR saves compute
----------------------
A policy observing the latest T = n_obs_steps frames is queried every n_action_steps env steps.
Without FTR each query encodes its T frames. With FTR each frame is encoded once, when it arrives
(`FrameTokenCache.push`), and a query only waits for the newest frame: its latency drops from T
encodes to one. The total work drops only when windows of consecutive queries overlap, i.e. when
n_action_steps < n_obs_steps (e.g. a query every step). With the paper's n_obs_steps 2 and
n_action_steps 8 the windows do not overlap: pushing every frame costs 8 encodes per query, so
push only the T frames that precede each query (the window then still holds consecutive frames)
to keep the work at T encodes per query and the latency at one.
The cache's window is "the latest T pushed frames": push consecutive frames, or it is not the
window the policy was trained on.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vggtdp.encoders.vggt import (
    build_aggregator,
    file_sha256,
    load_official_checkpoint,
    preset_config,
    resolve_checkpoint,
    validate_config,
)
from vggtdp.runtime import DTYPES, resolve_dtype

logger = logging.getLogger(__name__)

VIEW_MODES = ("joint", "separate")
FINGERPRINT_VERSION = 1


def _as_frames(images, device) -> torch.Tensor:
    """[N, V, H, W, 3] uint8 (as stored) or [N, V, 3, H, W] float in [0, 1] -> float [N, V, 3, H, W]."""
    if not isinstance(images, torch.Tensor):
        images = torch.from_numpy(np.ascontiguousarray(images))  # numpy or zarr arrays
    images = images.to(device)  # before the float conversion: uint8 moves 4x fewer bytes to a GPU
    if images.ndim != 5:
        raise ValueError(f"images must be [N, V, H, W, 3] uint8 or [N, V, 3, H, W] float, got {tuple(images.shape)}")
    if images.dtype == torch.uint8:
        if images.shape[-1] != 3:
            raise ValueError(f"uint8 images must be channels-last [N, V, H, W, 3], got {tuple(images.shape)}")
        return images.permute(0, 1, 4, 2, 3).float() / 255.0
    if not images.is_floating_point() or images.shape[2] != 3:
        raise ValueError(f"float images must be [N, V, 3, H, W] in [0, 1], got {tuple(images.shape)} {images.dtype}")
    return images.float()


class FrozenVGGTEncoder(nn.Module):
    """A VGGT aggregator used as a fixed feature extractor: [N, V, ...] images -> [N, V, N_tok, 2C].

    weights: identity of the weights for the fingerprint ("sha256:<hex>" or "random-seed-<n>").
    layer: which block pair's output (python index, -1 = last).
    keep_register_tokens: False -> camera + N_p patch tokens; True -> camera + R registers + patches.
    view_mode: "joint" encodes the V views of a frame as the S frames of one aggregator call (global
        attention spans the views, as in the paper); "separate" encodes each view alone (S = 1).
    image_size: square side the images are resized to (bilinear) when they differ; default the
        architecture's img_size; a multiple of the patch size.
    dtype: "fp32", "bf16" (autocast) or "auto" (see `resolve_dtype`).
    """

    def __init__(self, aggregator: nn.Module, *, weights: str, layer: int = -1, keep_register_tokens: bool = False,
                 view_mode: str = "joint", image_size: int | None = None, dtype: str = "fp32"):
        super().__init__()
        config = aggregator.config
        depth, patch = config["depth"], config["patch_size"]
        if isinstance(layer, bool) or not isinstance(layer, int) or not -depth <= layer < depth:
            raise ValueError(f"encoder layer is {layer!r}; allowed: an integer in [{-depth}, {depth - 1}]")
        if view_mode not in VIEW_MODES:
            raise ValueError(f"encoder view_mode is {view_mode!r}; allowed: {list(VIEW_MODES)}")
        if dtype not in DTYPES:
            raise ValueError(f"encoder dtype is {dtype!r}; allowed: {list(DTYPES)}")
        image_size = config["img_size"] if image_size is None else image_size
        if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size <= 0 or image_size % patch:
            raise ValueError(f"encoder image_size is {image_size!r}; allowed: a positive multiple of {patch}")
        self.aggregator = aggregator
        self.weights = str(weights)
        self.layer = layer % depth  # -1 and depth-1 are the same tokens: one fingerprint
        self.keep_register_tokens = bool(keep_register_tokens)
        self.view_mode = view_mode
        self.image_size = image_size
        self.dtype = dtype
        self.requires_grad_(False)
        super().train(False)

    def train(self, mode: bool = True):
        # Frozen means eval: a policy's .train() must not switch the encoder's mode.
        return super().train(False)

    @property
    def device(self) -> torch.device:
        return next(self.aggregator.parameters()).device

    @property
    def token_dim(self) -> int:
        return 2 * self.aggregator.config["embed_dim"]

    @property
    def num_tokens(self) -> int:
        """Tokens per view: camera (+ registers) + patches."""
        config = self.aggregator.config
        patches = (self.image_size // config["patch_size"]) ** 2
        return 1 + (config["num_register_tokens"] if self.keep_register_tokens else 0) + patches

    def resolved_dtype(self) -> str:
        return resolve_dtype(self.dtype, self.device, key="encoder.dtype")

    @torch.no_grad()
    def forward(self, images) -> torch.Tensor:
        frames = _as_frames(images, self.device)
        N, V, _, H, W = frames.shape
        size = self.image_size
        if (H, W) != (size, size):
            frames = F.interpolate(frames.reshape(N * V, 3, H, W), size=(size, size), mode="bilinear",
                                   align_corners=False, antialias=True).reshape(N, V, 3, size, size)
        if self.view_mode == "separate":
            frames = frames.reshape(N * V, 1, 3, size, size)
        bf16 = self.resolved_dtype() == "bf16"
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            layers, start = self.aggregator(frames, num_layers=self.layer + 1, last_only=True)
        out = layers[-1]
        if not self.keep_register_tokens:
            out = torch.cat((out[..., :1, :], out[..., start:, :]), dim=-2)
        return out.reshape(N, V, *out.shape[-2:]).float()

    def encode_for_storage(self, images, dtype: torch.dtype = torch.float16) -> torch.Tensor:
        """Tokens in a compact storage dtype (the token store keeps fp16)."""
        return self(images).to(dtype)

    def fingerprint(self) -> dict:
        """Everything that changes the tokens; equal fingerprints mean interchangeable token stores."""
        return {
            "version": FINGERPRINT_VERSION,
            "encoder": "vggt-aggregator",
            "arch": dict(self.aggregator.config),
            "weights": self.weights,
            "image_size": self.image_size,
            "resize": "bilinear-antialias",
            "layer": self.layer,
            "tokens": "camera+registers+patches" if self.keep_register_tokens else "camera+patches",
            "view_mode": self.view_mode,
            "dtype": self.resolved_dtype(),
        }

    def fingerprint_hash(self, length: int = 16) -> str:
        blob = json.dumps(self.fingerprint(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:length]


@functools.lru_cache(maxsize=8)
def _cached_sha256(path: str, size: int, mtime_ns: int) -> str:
    return file_sha256(path)  # size/mtime only key the cache: a rewritten file is hashed again


def _weights_file(checkpoint: str) -> Path:
    # "hf://<org>/<repo>/<file>" downloads from the hub; anything else is a local path.
    if checkpoint.startswith("hf://"):
        parts = checkpoint[len("hf://"):].split("/")
        if len(parts) < 3:
            raise ValueError(f"encoder checkpoint {checkpoint!r}: expected hf://<org>/<repo>/<file>")
        return resolve_checkpoint(None, repo_id="/".join(parts[:2]), filename="/".join(parts[2:]))
    return resolve_checkpoint(checkpoint)


def build_frozen_encoder(arch: dict | str, checkpoint: str | None = None, seed: int = 0,
                         **options) -> FrozenVGGTEncoder:
    """Build a frozen encoder: a preset name or architecture dict, weights from `checkpoint`
    (local path or hf://org/repo/file) or, without one, a random init seeded with `seed`.
    `options` go to FrozenVGGTEncoder (layer, keep_register_tokens, view_mode, image_size, dtype)."""
    config = preset_config(arch) if isinstance(arch, str) else validate_config(dict(arch))
    if checkpoint:
        path = _weights_file(str(checkpoint))
        # Skip the random init (seconds for 909M parameters): allocate only, then the strict
        # loader overwrites every parameter or raises.
        with torch.device("meta"):
            aggregator = build_aggregator(config)
        aggregator.to_empty(device="cpu")
        aggregator.reset_buffers()
        load_official_checkpoint(aggregator, path)
        stat = os.stat(path)
        weights = "sha256:" + _cached_sha256(str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)
    else:
        with torch.random.fork_rng(devices=[]):  # leave the caller's RNG stream alone
            torch.manual_seed(seed)
            aggregator = build_aggregator(config)
        weights = f"random-seed-{seed}"
        logger.warning("!!! VGGT ENCODER HAS RANDOM WEIGHTS (%s): no checkpoint was given, so its tokens carry "
                       "no pretrained geometry. Set encoder.checkpoint in params.yaml to a weight file. !!!",
                       weights)
    return FrozenVGGTEncoder(aggregator, weights=weights, **options)


def encoder_from_config(cfg, *, random_weights: bool = False) -> FrozenVGGTEncoder:
    """The frozen encoder params.yaml's `encoder` section describes (an EncoderConfig), on the CPU;
    `random_weights`: the same architecture without its checkpoint (the probes' baseline)."""
    return build_frozen_encoder(cfg.arch, None if random_weights else cfg.checkpoint, cfg.seed, layer=cfg.layer,
                                keep_register_tokens=cfg.keep_register_tokens, view_mode=cfg.view_mode,
                                image_size=cfg.image_size, dtype=cfg.dtype)


# ----------------------------------------------------------------------------- frame-wise token reuse


def encode_windows(encoder: FrozenVGGTEncoder, windows) -> torch.Tensor:
    """Without FTR: encode every frame of each window. [b, T, V, H, W, 3] (or [b, T, V, 3, H, W] float)
    -> [b, T, V, N_tok, 2C]."""
    if not isinstance(windows, torch.Tensor):
        windows = torch.from_numpy(np.ascontiguousarray(windows))
    if windows.ndim != 6:
        raise ValueError(f"windows must be [b, T, V, H, W, 3] or [b, T, V, 3, H, W], got {tuple(windows.shape)}")
    b, T = windows.shape[:2]
    tokens = encoder(windows.reshape(b * T, *windows.shape[2:]))
    return tokens.reshape(b, T, *tokens.shape[1:])


class FrameTokenCache:
    """Frame-wise token reuse for B parallel environments, each with a window of its latest T frames.

    `push` encodes only the new frame of each given env and returns the windows [b, T, V, N_tok, 2C],
    equal to `encode_windows` on the same frames. After `reset` an env's window is padded by
    repeating its first frame, as Diffusion Policy pads at episode start. Envs are independent:
    any subset may be pushed or reset at any step. With `offload_to_cpu` the cached tokens live in
    CPU memory between calls (for a GPU encoder with many envs); returned windows are on the
    encoder's device.
    """

    def __init__(self, encoder: FrozenVGGTEncoder, n_obs_steps: int, batch_size: int, offload_to_cpu: bool = False):
        if n_obs_steps < 1 or batch_size < 1:
            raise ValueError(f"n_obs_steps ({n_obs_steps}) and batch_size ({batch_size}) must be >= 1")
        self.encoder = encoder
        self.n_obs_steps = n_obs_steps
        self.batch_size = batch_size
        self.offload_to_cpu = offload_to_cpu
        self._windows: torch.Tensor | None = None  # [B, T, V, N_tok, 2C], allocated at the first push
        self.frames_seen = torch.zeros(batch_size, dtype=torch.long)  # per env, since its last reset

    def _indices(self, env_indices) -> torch.Tensor:
        if env_indices is None:
            return torch.arange(self.batch_size)
        idx = torch.as_tensor(env_indices, dtype=torch.long).reshape(-1)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.batch_size):
            raise ValueError(f"env_indices {idx.tolist()} out of range for batch_size {self.batch_size}")
        if len(idx.unique()) != len(idx):
            raise ValueError(f"env_indices {idx.tolist()} has duplicates")
        return idx

    def reset(self, env_indices=None) -> None:
        """Forget the frames of these envs (all by default), e.g. at an episode reset."""
        self.frames_seen[self._indices(env_indices)] = 0

    def push(self, frames, env_indices=None) -> torch.Tensor:
        """Encode the newest frame [b, V, H, W, 3] of each env in `env_indices` (default all B, in
        order) and return their windows [b, T, V, N_tok, 2C], oldest frame first."""
        idx = self._indices(env_indices)
        if len(frames) != len(idx):
            raise ValueError(f"got {len(frames)} frames for {len(idx)} envs")
        new = self.encoder(frames)  # [b, V, N_tok, 2C]: the only encoder call
        store = torch.device("cpu") if self.offload_to_cpu else new.device
        if self._windows is None or self._windows.device != store:
            self._windows = torch.zeros(self.batch_size, self.n_obs_steps, *new.shape[1:], dtype=new.dtype,
                                        device=store)
            self.frames_seen.zero_()  # nothing valid was cached on another device
        elif self._windows.shape[2:] != new.shape[1:]:
            raise ValueError(f"frames give tokens {tuple(new.shape[1:])}, the cache holds "
                             f"{tuple(self._windows.shape[2:])}: views or image size changed")
        new = new.to(store)[:, None]  # [b, 1, V, N, D]
        fresh = (self.frames_seen[idx] == 0).to(store).view(-1, 1, 1, 1, 1)
        shifted = torch.cat((self._windows[idx.to(store)][:, 1:], new), dim=1)
        windows = torch.where(fresh, new.expand_as(shifted), shifted)
        self._windows[idx.to(store)] = windows
        self.frames_seen[idx] += 1
        return windows.to(self.encoder.device)

    def window(self, env_indices=None) -> torch.Tensor:
        """The current windows without encoding anything; every env must have a frame."""
        idx = self._indices(env_indices)
        empty = idx[self.frames_seen[idx] == 0].tolist()
        if self._windows is None or empty:
            raise RuntimeError(f"envs {empty or idx.tolist()} have no frame since their reset: push one first")
        return self._windows[idx.to(self._windows.device)].to(self.encoder.device)
