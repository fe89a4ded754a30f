"""The benchmark gate's table at the end of a run (tests/benchmarks/gate.py)."""

from tests.benchmarks import gate


def pytest_terminal_summary(terminalreporter):
    if gate.ROWS:
        terminalreporter.section(f"benchmark gate ({gate.cpu_name()}, {gate.cpu_kind()})")
        terminalreporter.write_line(gate.table(gate.ROWS))
