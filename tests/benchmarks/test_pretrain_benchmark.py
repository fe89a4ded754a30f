"""Where a geometry-pretraining step spends its time, at the default `pretrain:` params, measured in one run:
the whole step (forward, losses, backward, AdamW) in float32 and in bf16 (where the CPU has it natively), the
step at the low-resolution size of the first `low_res_fraction` of the steps, the aggregator alone (forward and
backward) and the two heads alone on frozen tokens. Issue 7's targets are compute-bound (the 20-minute
budget buys about 3,000 steps), so this is the figure to move; synthetic images, as the timing does not
depend on them.

`scripts/test.sh tests/benchmarks/test_pretrain_benchmark.py -s` prints the split.
"""

import pytest
import torch

from tests.benchmarks.timing import median_seconds
from tests.conftest import PROJECT_ROOT
from vggtdp.config import load_params
from vggtdp.runtime import bf16_is_fast, resolve_dtype
from vggtdp.pretraining.run import _fresh_model
from vggtdp.pretraining.trainer import geometry_losses

CFG = load_params(PROJECT_ROOT / "params.yaml").pretrain


def _batch(views: int, size: int = CFG.image_size):
    """One step's batch: cfg.batch_size scenes of `views` views, with targets of the right kinds."""
    B, H = CFG.batch_size, size
    images = torch.rand(B, views, 3, H, H)
    depth = torch.rand(B, views, H, H) * 1.5 + 0.5
    rays = torch.randn(B, views, (H // 14) ** 2, 3)
    target = {"pose_encoding": torch.randn(B, views, 9) * 0.1, "depth": depth, "valid": depth < 1.8,
              "rays": rays / rays.norm(dim=-1, keepdim=True)}
    return images, target


@pytest.mark.benchmark(group="pretrain")
def test_pretrain_step_time_and_its_split(benchmark):
    torch.set_num_threads(CFG.threads)
    model = _fresh_model(CFG)
    optimizer = torch.optim.AdamW(model.parameters(), lr=CFG.lr, weight_decay=CFG.weight_decay, fused=True)
    views = (CFG.min_views + CFG.views_per_scene) // 2  # the mean view count of a training step
    images, target = _batch(views)
    low_res = _batch(views, CFG.low_res_size)
    model.train()

    def step(bf16=resolve_dtype(CFG.dtype, torch.device("cpu")) == "bf16", batch=(images, target)):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):  # as the trainer does
            pred = model(batch[0])
        losses = geometry_losses(pred, batch[1], CFG)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        return losses

    def aggregator_only():
        layers, _ = model.aggregator(images)
        sum(layer.float().mean() for layer in layers).backward()

    layers, start = model.aggregator(images)
    frozen = [layer.detach() for layer in layers]

    def heads_only():
        geometry_losses(model.forward_heads(frozen, start, images), target, CFG)["total"].backward()

    # the same step in float32, in bf16 (where it is native or the params ask for it) and at the low
    # resolution in the schedule's dtype, one after the other: their ratios are the figures
    cpu = torch.device("cpu")
    schedule_bf16 = resolve_dtype(CFG.dtype, cpu) == "bf16"
    emulated = not bf16_is_fast(cpu)
    rounds = 1 if schedule_bf16 and emulated else 3  # an emulated bf16 step takes 10-20 s: once is enough to read
    fp32_s = median_seconds(lambda: step(False))
    bf16_s = median_seconds(lambda: step(True), rounds) if schedule_bf16 or not emulated else None
    full_s = bf16_s if schedule_bf16 else fp32_s
    low_res_s = median_seconds(lambda: step(schedule_bf16, low_res), rounds)
    aggregator_s, heads_s = median_seconds(aggregator_only), median_seconds(heads_only)
    f = CFG.low_res_fraction
    schedule_s = f * low_res_s + (1 - f) * full_s  # the mean step of the default schedule
    dtype = "bf16" if schedule_bf16 else "fp32"
    benchmark.extra_info.update(batch_scenes=CFG.batch_size, views=views, schedule_dtype=dtype, fp32_step_ms=1000 * fp32_s,
                                bf16_step_ms=1000 * bf16_s if bf16_s else None,
                                bf16_speedup=fp32_s / bf16_s if bf16_s else None,
                                low_res_step_ms=1000 * low_res_s, low_res_ratio=low_res_s / full_s,
                                fp32_aggregator_fwd_bwd_ms=1000 * aggregator_s, fp32_heads_fwd_bwd_ms=1000 * heads_s,
                                fp32_steps_in_20_min=int(1200 / fp32_s), schedule_steps_in_20_min=int(1200 / schedule_s))
    losses = benchmark.pedantic(step, rounds=rounds, warmup_rounds=0)
    bf16 = (f"bf16 {1000 * bf16_s:.0f} ms ({fp32_s / bf16_s:.2f}x)" if bf16_s
            else "bf16 not measured (emulated on this CPU)")
    print(f"\npretrain step ({CFG.batch_size} scenes x {views} views, {CFG.image_size} px, {CFG.threads} threads): "
          f"fp32 {1000 * fp32_s:.0f} ms (aggregator forward+backward {1000 * aggregator_s:.0f} ms, heads "
          f"{1000 * heads_s:.0f} ms); {bf16}; {dtype} at {CFG.low_res_size} px {1000 * low_res_s:.0f} ms "
          f"({low_res_s / full_s:.2f} of the full size); the default schedule ({f:.0%} at {CFG.low_res_size} px) fits "
          f"{int(1200 / schedule_s)} steps in 20 min")
    assert torch.isfinite(losses["total"])
