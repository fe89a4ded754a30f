"""Where a stage runs: device choice shared by every stage."""

from __future__ import annotations

import torch


def resolve_device(name: str, rank: int = 0) -> torch.device:
    """"auto" -> cuda when available, else cpu; a bare "cuda" picks the process's GPU by rank."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", rank % torch.cuda.device_count())
    return device
