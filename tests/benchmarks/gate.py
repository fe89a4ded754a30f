"""The benchmark gate: figures that do not depend on the machine, compared with a committed reference.

Each figure is a ratio of two measurements made side by side in one run (FTR's speed-up, cached tokens
against encoding on the fly, fast against default rendering, a method's training samples/s against the
state method's, the share of a batch-1 policy call spent in the U-Net), so a faster or slower machine
moves both sides; higher is better for every one. A benchmark calls `check(benchmark, name, value)`: the
figure goes into its pytest-benchmark record (`extra_info["gate"]`) and the test fails when the figure
is under its limit, printing figure / reference / now / limit.

The reference (tests/benchmarks/reference.json) holds, per CPU kind (`torch.backends.cpu.get_cpu_capability()`
with "+AMX" where the CPU has AMX tiles: AVX512+AMX, AVX512 and AVX2 here), each figure's clean runs, their
median (the reference) and the limit: median x (1 - margin), margin = 2 x (max - min) / median of the
runs, i.e. twice the spread seen on clean reruns, kept between MIN_MARGIN and MAX_MARGIN. A CPU kind with
no clean runs of its own is not gated (its noise is unknown, and bf16 alone differs 12-35x between the
kinds): the table shows another kind's reference beside the figure and says "not gated". Rebuild the
reference from saved runs (each a pytest-benchmark JSON under .benchmarks/) with

    .venv/bin/python -m tests.benchmarks.gate .benchmarks/<cpu>/<run>.json ...
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

from vggtdp import machine
from vggtdp.machine import cpu_name  # noqa: F401  (tests/conftest.py names the .benchmarks folder by it)

REFERENCE = Path(__file__).with_name("reference.json")
MIN_MARGIN = 0.15  # no limit closer to the reference than this, however quiet the clean runs were
MAX_MARGIN = 0.5  # nor further than this: a limit at or under zero (DP's ratio on an AVX2 CPU spread 0.29-0.55) could never fail


def cpu_kind() -> str:
    """The reference's key: torch's CPU capability, and "+AMX" where the CPU has AMX tiles. The capability alone
    is not enough: an AVX512 AMD EPYC without AMX trains VGGT-DP at 0.16x the state method's samples/s where
    the AVX512 Xeon with AMX gives 0.26x (2026-12-21), a difference of the CPU, not a regression."""
    described = machine.describe()
    return described["cpu_capability"] + ("+AMX" if described["amx"] else "")


def _reference() -> dict:
    return json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {"cpu_kinds": {}}


def limit_for(name: str, kind: str | None = None, reference: dict | None = None) -> tuple[float, float | None, str] | None:
    """(reference value, limit, where they come from) of a figure on this CPU kind: with no clean runs on this
    kind, another kind's reference and no limit; None if never measured."""
    kinds = (reference or _reference())["cpu_kinds"]
    kind = kind or cpu_kind()
    if name in kinds.get(kind, {}).get("figures", {}):
        figure = kinds[kind]["figures"][name]
        return figure["reference"], figure["limit"], kind
    for other, entry in kinds.items():
        if name in entry.get("figures", {}):
            return entry["figures"][name]["reference"], None, f"{other}; none on {kind}: not gated"
    return None


ROWS: list[dict] = []  # this session's figures, for the summary table (conftest.py prints it)


def table(rows: list[dict]) -> str:
    lines = [f"{'figure':40} {'reference':>10} {'now':>8} {'limit':>8}  result  (reference from)"]
    for r in rows:
        ref = "-" if r["reference"] is None else f"{r['reference']:.3f}"
        limit = "-" if r["limit"] is None else f"{r['limit']:.3f}"
        lines.append(f"{r['figure']:40} {ref:>10} {r['now']:8.3f} {limit:>8}  {r['result']:6}  ({r['source']})")
    return "\n".join(lines)


def check(benchmark, name: str, value: float, measure_again=None) -> None:
    """Record a figure of this run and fail if it fell under its limit. With `measure_again` (a callable giving
    the figure anew), a figure under its limit is measured once more and the better of the two counts: a
    moment of another tenant's load on a shared machine fails one measurement, a regression fails both
    (a CI run of 2026-12-18 measured DP's ratio at 0.231 against a limit of 0.288, and 0.334 alone right after)."""
    found = limit_for(name)
    reference, limit, source = found if found else (None, None, "no reference yet")
    first = float(value)
    if limit is not None and value < limit and measure_again is not None:
        value = max(first, float(measure_again()))
        source += f"; measured again after {first:.3f}"
    benchmark.extra_info.setdefault("gate", {})[name] = round(float(value), 4)
    benchmark.extra_info["cpu_kind"], benchmark.extra_info["cpu"] = cpu_kind(), cpu_name()
    row = {"figure": name, "reference": reference, "now": float(value), "limit": limit, "source": source,
           "result": "-" if limit is None else "ok" if value >= limit else "FAIL"}
    ROWS.append(row)
    assert row["result"] != "FAIL", f"benchmark gate: {name} regressed beyond the noise of clean runs\n{table([row])}"


def build_reference(runs: list[Path]) -> dict:
    """The reference from saved pytest-benchmark runs: per CPU kind, each figure's values, median and limit."""
    values: dict[str, dict[str, list[float]]] = {}
    about: dict[str, dict] = {}
    for path in runs:
        saved = json.loads(path.read_text())
        for bench in saved["benchmarks"]:
            info = bench.get("extra_info", {})
            if "gate" not in info:
                continue
            kind = info["cpu_kind"]
            about.setdefault(kind, {"cpu": info["cpu"], "commits": set(), "runs": set()})
            about[kind]["commits"].add(saved.get("commit_info", {}).get("id", "?"))
            about[kind]["runs"].add(path.name)
            for name, value in info["gate"].items():
                values.setdefault(kind, {}).setdefault(name, []).append(value)
    kinds = {}
    for kind, figures in values.items():
        entry = {"cpu": about[kind]["cpu"], "commits": sorted(about[kind]["commits"]),
                 "runs": sorted(about[kind]["runs"]), "figures": {}}
        for name, vals in sorted(figures.items()):
            median = statistics.median(vals)
            margin = min(MAX_MARGIN, max(MIN_MARGIN, 2 * (max(vals) - min(vals)) / median))
            entry["figures"][name] = {"runs": vals, "reference": round(median, 4),
                                      "limit": round(median * (1 - margin), 4)}
        kinds[kind] = entry
    return {"about": __doc__.split("\n\n")[0], "min_margin": MIN_MARGIN, "max_margin": MAX_MARGIN, "cpu_kinds": kinds}


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    reference = _reference()
    built = build_reference([Path(p) for p in sys.argv[1:]])
    reference["cpu_kinds"].update(built["cpu_kinds"])  # a rebuild on one kind keeps the other kinds' references
    reference.update({k: v for k, v in built.items() if k != "cpu_kinds"})
    REFERENCE.write_text(json.dumps(reference, indent=2) + "\n")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(f"{REFERENCE} rebuilt from {len(sys.argv) - 1} runs (HEAD {head}): {sorted(built['cpu_kinds'])}")
