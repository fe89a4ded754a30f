"""Diffusion Policy's 1D temporal U-Net: denoises an action sequence [B, T, A] given the diffusion
step and a global condition vector (the encoded observation window), injected by FiLM in every
residual block (Chi et al. 2023, "CNN-based" policy).

Layout with down_dims (d0, d1, d2): levels at d0, d1, d2, each two FiLM residual blocks; all but the
last level halve T (strided conv), so T must be a multiple of 2 ** (len(down_dims) - 1)
(horizon 16 with 3 levels: 16 -> 8 -> 4). The way up mirrors it with skip connections.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sin/cos features of the (integer) diffusion step."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2 or dim < 4:
            raise ValueError(f"diffusion step embedding dim must be even and >= 4, got {dim}")
        self.dim = dim

    def forward(self, steps: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=steps.device) * (-math.log(10000.0) / (half - 1)))
        angles = steps.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; between them the condition sets a per-channel scale and bias (FiLM)."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual = (nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels
                         else nn.Identity())

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:  # x [B, C, T], cond [B, cond_dim]
        h = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(scale * h + bias)
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim: int, global_cond_dim: int, diffusion_step_embed_dim: int = 128,
                 down_dims: tuple[int, ...] = (64, 128, 256), kernel_size: int = 5, n_groups: int = 8):
        super().__init__()
        down_dims = tuple(int(d) for d in down_dims)
        if not down_dims:
            raise ValueError("down_dims must list at least one level")
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(f"down_dims {down_dims}: every width must be divisible by n_groups={n_groups}")
        self.input_dim = input_dim
        self.global_cond_dim = global_cond_dim
        self.n_downsamplings = len(down_dims) - 1

        dsed = diffusion_step_embed_dim
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed))
        cond_dim = dsed + global_cond_dim

        def block(c_in, c_out):
            return FiLMResidualBlock(c_in, c_out, cond_dim, kernel_size, n_groups)

        widths = (input_dim,) + down_dims
        self.down = nn.ModuleList()
        for level, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:])):
            last = level == len(down_dims) - 1
            self.down.append(nn.ModuleList([
                block(c_in, c_out), block(c_out, c_out),
                nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(list(zip(down_dims[:-1], down_dims[1:]))):
            # input: x concatenated with the down path's output at the same (coarser) resolution
            self.up.append(nn.ModuleList([
                block(2 * c_in, c_out), block(c_out, c_out),
                nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, sample: Tensor, timestep: Tensor | int, global_cond: Tensor) -> Tensor:
        """sample [B, T, input_dim], timestep int / 0-d / [B], global_cond [B, global_cond_dim]."""
        if sample.ndim != 3 or sample.shape[-1] != self.input_dim:
            raise ValueError(f"sample must be [B, T, {self.input_dim}], got {tuple(sample.shape)}")
        batch, horizon = sample.shape[:2]
        if horizon % (2 ** self.n_downsamplings):
            raise ValueError(f"horizon {horizon} must be a multiple of {2 ** self.n_downsamplings} "
                             f"for {self.n_downsamplings} downsamplings")
        if global_cond.shape != (batch, self.global_cond_dim):
            raise ValueError(f"global_cond must be [{batch}, {self.global_cond_dim}], "
                             f"got {tuple(global_cond.shape)}")
        steps = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(batch)
        cond = torch.cat([self.step_encoder(steps), global_cond], dim=-1)

        x = sample.transpose(1, 2)  # convolve over time: [B, C, T]
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for blk in self.mid:
            x = blk(x, cond)
        # Each up level joins x with the skip at x's resolution, then upsamples; as in Diffusion
        # Policy the finest level's skip is left unused (only the final conv runs after it).
        for block1, block2, upsample in self.up:
            x = block2(block1(torch.cat([x, skips.pop()], dim=1), cond), cond)
            x = upsample(x)
        return self.final(x).transpose(1, 2)
