import torch

from vggtdp import machine


def test_a_figure_is_named_with_the_cpu_model_its_amx_and_torchs_kernels():
    described = machine.describe()
    assert set(described) == {"cpu", "amx", "cpu_capability", "cores"}
    assert described["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert described["cores"] >= 1 and isinstance(described["amx"], bool)
    assert machine.cpu_name().startswith(described["cpu"] or "?")
    assert machine.cpu_name().endswith(" with AMX") == described["amx"]
