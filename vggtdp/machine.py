"""The machine a figure was measured on: a wall time or a speed means something only beside its CPU (an
AVX2-only CPU emulates bf16, 12-35x slower, and trains VGGT-DP's default about 2x slower than an AMX one)."""

from __future__ import annotations

import functools
import os
from pathlib import Path


@functools.cache
def describe() -> dict:
    """{"cpu": lscpu's model name, "amx": whether it has AMX tiles, "cpu_capability": torch's kernels, "cores"}."""
    import torch

    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), None)
    return {"cpu": model, "amx": " amx_bf16" in info, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cores": os.cpu_count()}


def cpu_name() -> str:
    """The model name, with AMX when the CPU has it."""
    cpu = describe()
    return f"{cpu['cpu'] or '?'}{' with AMX' if cpu['amx'] else ''}"
