"""Where a stage runs: device and precision choice, shared by every stage. (`save_atomic` lives in
vggtdp.outputs with the writer locks; it is imported here for the modules that still look for it.)"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import warnings

import torch

from vggtdp.outputs import save_atomic  # noqa: F401  (vggtdp.pretraining imports it from here)

PR_SET_PDEATHSIG = 1  # prctl option, <linux/prctl.h>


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


def die_with_parent() -> None:
    """In a worker process: have the kernel kill it when its parent dies (Linux), so a killed stage
    leaves no render or env worker behind, hung on a pipe nobody reads."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before the call: nobody would kill us
            os._exit(1)
