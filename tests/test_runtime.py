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
