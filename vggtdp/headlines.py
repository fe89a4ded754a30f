"""The few figures each stage shows DVC (`dvc metrics show`, `dvc exp show`); the full record goes beside them.

Every stage writes its whole record to details/<stage>/... (read by the report, the viewpoint stage and
the campaign) and these headline figures to metrics/<stage>/..., so `dvc exp show` after the default run
is a table a person reads in a terminal: the default pipeline's metrics hold at most 60 values
(tests/test_headlines.py counts them from params.yaml; the smoke run counts what `dvc metrics show` prints). Intervals and counts are strings ("15-52 %", "7/10"): DVC shows
them as they read, and they count as one value each.
"""

from __future__ import annotations

from pathlib import Path

from vggtdp.outputs import write_json


def _interval(low: float, high: float) -> str:
    return f"{100 * low:.0f}-{100 * high:.0f} %"


def _fraction(pooled: dict) -> str:
    return f"{pooled['successes']}/{pooled['episodes']}"


def demos(summary: dict) -> dict:
    return {"expert_success_rate": round(summary["expert_success_rate"], 3)}


def tokens(summary: dict) -> dict:
    return {"frames_per_s": round(summary["frames_per_s"], 1)}


def probe(result: dict) -> dict:
    """Ridge R^2 of the frozen tokens for the episode's targets (mean over targets), on held-out episodes."""
    scores = list(result["ridge"]["tokens"].values())
    return {"tokens_r2": round(sum(scores) / len(scores), 3) if scores else None}


def train(summary: dict) -> dict:
    """Samples/s, averaged over the training seeds (the losses are in MLflow, per step, and in the record:
    with them the default's metrics would hold 63 values)."""
    runs = list(summary["seeds"].values())
    return {"samples_per_s": round(sum(r["samples_per_s"] for r in runs) / len(runs), 1)}


def evaluation(result: dict) -> dict:
    """The protocol's success (top-k mean) with the pooled episodes' 95 % interval, and the shipped
    snapshot's rate on its demo seeds and on check seeds nothing was chosen on."""
    out = {"success": round(result["success_mean"], 3),
           "ci95": f"{_interval(*result['ci95'])} of {result['episodes']}"}
    for kind in ("demo_seeds", "check_seeds"):
        if kind in result:
            out[kind] = _fraction(result[kind])
    return out


def viewpoint(curve: list[dict]) -> dict:
    """Each point's success: per-step noise as success_<d>deg, fixed offsets as success_offset_<d>deg."""
    return {f"success_{'offset_' if point.get('mode') == 'offset' else ''}{point['degrees']:g}deg": round(point["success"], 3)
            for point in curve}


def pretrain(report: dict) -> dict:
    """Held-out depth error and camera rotation error of the pretrained encoder, and its linear probe."""
    pretrained = report["pretrained"]
    return {"depth_abs_rel": round(pretrained["depth_abs_rel"], 4),
            "rotation_error_deg": round(pretrained["rotation_error_deg_median"], 2),
            "probe_r2": round(report["probe"]["pretrained"]["mean_r2"], 3)}


def bench(records: list[dict], n_obs_steps: int) -> dict:
    """FTR's speed-up at batch 1 (the closed loop's case) for the policy's observation frames and the most."""
    batch_one = {r["n_obs_steps"]: r["speedup"] for r in records if r["batch_size"] == 1}
    return {f"ftr_speedup_T{t}_b1": round(batch_one[t], 3) for t in sorted({n_obs_steps, max(batch_one)}) if t in batch_one}


def write(record, headline: dict, *, details: str | Path, metrics: str | Path) -> None:
    """The full record to `details`, its headline figures to `metrics` (both atomically)."""
    write_json(details, record)
    write_json(metrics, headline)
