"""Where a stage runs and how it saves: device and precision choice and atomic checkpoint writes, shared
by every stage."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import torch


def resolve_device(name: str, rank: int = 0) -> torch.device:
    """"auto" -> cuda when available, else cpu; a bare "cuda" picks the process's GPU by rank."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", rank % torch.cuda.device_count())
    return device


DTYPES = ("auto", "bf16", "fp32")


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bfloat16 runs natively: CUDA with bf16, or a CPU with AMX tiles. Elsewhere (an AVX2-only
    CPU) PyTorch emulates it: a training step measured 12-35x slower than fp32 (docs/diagnostics.md)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    amx = getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    return torch.backends.mkldnn.is_available() and amx()


def resolve_dtype(dtype: str, device: torch.device, key: str = "dtype") -> str:
    """"auto" -> "bf16" where it is fast (`bf16_is_fast`), else "fp32". An explicit "bf16" where it is
    emulated is kept, with a warning naming `key` (the params key that chose it)."""
    if dtype not in DTYPES:
        raise ValueError(f"{key} is {dtype!r}; allowed: {list(DTYPES)}")
    if dtype == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    if dtype == "bf16" and not bf16_is_fast(device):
        warnings.warn(f"{key} is bf16, which this {device.type} emulates (no AMX): measured 12-35x slower "
                      f"than fp32 on an AVX2 CPU; set {key}: fp32", RuntimeWarning, stacklevel=2)
    return dtype


def save_atomic(obj, path: Path) -> None:
    """torch.save to a temporary name, then rename: a kill mid-save leaves the previous file intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
