"""Per-dimension min-max normalisation to [-1, 1], fitted on the training data and stored as buffers,
so it is saved and loaded with the policy's state_dict.

A (near) constant dimension (range < range_eps) is only shifted, to 0 at its value: scaling it up
would turn tiny noise into large inputs, and keeping scale 1 keeps unnormalize the exact inverse
(Diffusion Policy does the same; REFERENCE.md notes it helped on MetaWorld demos).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

_STATS = ("scale", "offset", "data_min", "data_max")


class NotFittedError(RuntimeError):
    pass


class MinMaxNormalizer(nn.Module):
    """x_norm = x * scale + offset, per last-axis dimension."""

    def __init__(self, range_eps: float = 1e-4):
        super().__init__()
        self.range_eps = range_eps
        # Empty until fit; their shape then follows the data (and a loaded state_dict, see below).
        for name in _STATS:
            self.register_buffer(name, torch.empty(0))

    @property
    def is_fitted(self) -> bool:
        return self.scale.numel() > 0

    @property
    def dim(self) -> int:
        return self.scale.numel()

    @torch.no_grad()
    def fit(self, data: Tensor | np.ndarray) -> MinMaxNormalizer:
        """Fit on data [..., D]: every leading axis is a sample axis."""
        data = torch.as_tensor(data).detach()
        if data.ndim == 0 or data.numel() == 0:
            raise ValueError(f"cannot fit a normalizer on data of shape {tuple(data.shape)}: "
                             "need non-empty [..., D]")
        flat = data.reshape(-1, data.shape[-1]).to(torch.float64)
        if not torch.isfinite(flat).all():
            raise ValueError("cannot fit a normalizer on data with NaN or inf values")
        lo, hi = flat.min(dim=0).values, flat.max(dim=0).values
        span = hi - lo
        constant = span < self.range_eps
        scale = torch.where(constant, torch.ones_like(span), 2.0 / span)
        offset = torch.where(constant, -lo, -1.0 - scale * lo)
        device = self.scale.device
        for name, value in zip(_STATS, (scale, offset, lo, hi)):
            setattr(self, name, value.to(device=device, dtype=torch.float32))
        return self

    def _check(self, x: Tensor) -> None:
        if not self.is_fitted:
            raise NotFittedError("normalizer used before fit(): fit it on the training data first "
                                 "(DiffusionPolicy.fit_normalizer) or load a fitted state_dict")
        if x.shape[-1] != self.dim:
            raise ValueError(f"normalizer was fitted on {self.dim} dims, got input of shape {tuple(x.shape)}")

    def normalize(self, x: Tensor) -> Tensor:
        self._check(x)
        return x * self.scale + self.offset

    def unnormalize(self, x: Tensor) -> Tensor:
        self._check(x)
        return (x - self.offset) / self.scale

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # An unfitted normalizer has empty buffers: take the saved shapes so loading just works.
        for name in _STATS:
            saved = state_dict.get(prefix + name)
            if saved is not None and saved.shape != getattr(self, name).shape:
                setattr(self, name, torch.empty_like(saved, device=getattr(self, name).device))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return f"dim={self.dim}" if self.is_fitted else "not fitted"


class NormalizerDict(nn.ModuleDict):
    """One MinMaxNormalizer per data field ("action", "proprio", "gripper", ...)."""

    def fit(self, arrays: Mapping[str, Tensor | np.ndarray]) -> NormalizerDict:
        for key, data in arrays.items():
            self[key] = MinMaxNormalizer().fit(data)
        return self

    def field(self, key: str) -> MinMaxNormalizer:
        if key not in self:
            raise NotFittedError(f"normalizer has no field {key!r} (fitted fields: {sorted(self.keys())}); "
                                 "fit it on the training data first")
        return self[key]

    def normalize(self, key: str, x: Tensor) -> Tensor:
        return self.field(key).normalize(x)

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        return self.field(key).unnormalize(x)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Fields are created by fit; when loading into a fresh policy, create the saved ones first
        # (torch then loads each child from its own prefix).
        for key in state_dict:
            if key.startswith(prefix):
                field = key[len(prefix):].split(".")[0]
                if field not in self:
                    self[field] = MinMaxNormalizer()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
