"""Where a stage runs and how it saves: device choice and atomic checkpoint writes, shared by every stage."""

from __future__ import annotations

import os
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


def save_atomic(obj, path: Path) -> None:
    """torch.save to a temporary name, then rename: a kill mid-save leaves the previous file intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
