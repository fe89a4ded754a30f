import warnings

import pytest
import torch

from vggtdp.runtime import resolve_dtype

CPU = torch.device("cpu")


@pytest.fixture
def cpu_has_amx(monkeypatch):
    def set_amx(present: bool):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: present, raising=False)
        monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: True)
    return set_amx


def test_auto_takes_bf16_only_where_the_cpu_runs_it_natively(cpu_has_amx):
    cpu_has_amx(True)
    assert resolve_dtype("auto", CPU) == "bf16"
    cpu_has_amx(False)
    assert resolve_dtype("auto", CPU) == "fp32"


def test_bf16_asked_for_where_it_is_emulated_warns_with_the_key_and_the_fix(cpu_has_amx):
    cpu_has_amx(False)
    with pytest.warns(RuntimeWarning, match=r"train.precision is bf16.*emulates.*set train.precision: fp32"):
        assert resolve_dtype("bf16", CPU, key="train.precision") == "bf16"  # kept: slow is not wrong


def test_bf16_where_it_is_native_and_fp32_anywhere_say_nothing(cpu_has_amx):
    cpu_has_amx(True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_dtype("bf16", CPU) == "bf16"
        cpu_has_amx(False)
        assert resolve_dtype("fp32", CPU) == "fp32"


def test_an_unknown_dtype_names_its_key():
    with pytest.raises(ValueError, match=r"pretrain.dtype is 'fp16'; allowed: \['auto', 'bf16', 'fp32'\]"):
        resolve_dtype("fp16", CPU, key="pretrain.dtype")


PARENT = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from vggtdp.runtime import die_with_parent
if __name__ == "__main__":
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=die_with_parent)
    print(pool.submit(os.getpid).result(), flush=True)
    time.sleep(60)
"""


def test_a_worker_dies_with_its_killed_parent(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    for _ in range(100):
        if not os.path.exists(f"/proc/{worker}") or "Z" in open(f"/proc/{worker}/stat").read().split()[2]:
            break
        time.sleep(0.1)
    else:
        os.kill(worker, signal.SIGKILL)
        raise AssertionError(f"worker {worker} outlived its killed parent")
