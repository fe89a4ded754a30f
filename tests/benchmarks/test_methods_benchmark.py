"""Every method of the default params on this machine, measured in one run: parameter counts, training
samples/s at the default batch size (fp32 as before: per-parameter AdamW and PyTorch's fused attention in
VGGT-DP's projector; fp32 with fused AdamW and the projector's matmul attention; bf16 autocast with both,
on a CPU where bf16 is native (AMX) only),
and the closed-loop policy call at batch 1 (for VGGT-DP this
includes encoding the newest frame with FTR; DP runs its ResNets on the window, DP3 its PointNet).

`scripts/test.sh tests/benchmarks/test_methods_benchmark.py -s` prints the table the issue notes quote.
"""

import dataclasses

import pytest
import torch

from tests.benchmarks import gate
from tests.benchmarks.timing import median_seconds
from tests.conftest import PROJECT_ROOT
from vggtdp.config import load_params
from vggtdp.encoders.tokens import FrameTokenCache, build_frozen_encoder
from vggtdp import methods
from vggtdp.methods.vggt_dp.modeling import _TransformerLayer
from vggtdp.policies.factory import build_policy
from vggtdp.runtime import bf16_is_fast

PARAMS = load_params(PROJECT_ROOT / "params.yaml")
P = PARAMS.policy
SIZE = PARAMS.env.image_size
# Variants measured beside the default methods, levers of results/precision/levers.yaml: the cheaper VGGT-DP step
# of issue 26 item 3 (pool_2_width_64: the patch grid pooled 2 x 2, the projector at half width; prune_875: 8 of
# 64 patches a view kept in training; width_64: the projector at half width alone), and the cost of position_embed
# (a learned embedding per view and token slot).
VARIANTS = {"vggt_dp_pool_2_width_64": ("vggt_dp", {"patch_pool": 2, "width": 64}),
            "vggt_dp_prune_875": ("vggt_dp", {"prune_ratio": 0.875}),
            "vggt_dp_width_64": ("vggt_dp", {"width": 64}),
            "vggt_dp_position_embed": ("vggt_dp", {"position_embed": True})}


def _method_and_params(variant: str):
    """(method, params) of a default method's name or a VARIANTS key."""
    if variant not in VARIANTS:
        return variant, PARAMS
    method, overrides = VARIANTS[variant]
    config = dataclasses.replace(PARAMS.methods[method], **overrides)
    return method, dataclasses.replace(PARAMS, methods={**PARAMS.methods, method: config})


class _Shapes:
    """What `build_encoder` reads from a dataset: the shapes of its arrays."""

    def __init__(self, method, encoder, params=PARAMS):
        views = len(methods.get(method).cameras(params))
        self.arrays = {"tokens": torch.zeros(1, views, encoder.num_tokens, encoder.token_dim),
                       "rgb": torch.zeros(1, views, SIZE, SIZE, 3, dtype=torch.uint8), "state": torch.zeros(1, 39)}


def _obs(method, encoder, batch, views):
    """One observation window per sample, as the dataset (training) or the env runner gives it."""
    obs = {"proprio": torch.randn(batch, P.n_obs_steps, 10), "gripper": torch.rand(batch, P.n_obs_steps, 1),
           "state": torch.randn(batch, P.n_obs_steps, 39)}
    if method == "vggt_dp":
        obs["tokens"] = torch.randn(batch, P.n_obs_steps, views, encoder.num_tokens, encoder.token_dim)
    elif method == "dp":
        obs["rgb"] = torch.randint(0, 256, (batch, P.n_obs_steps, views, SIZE, SIZE, 3), dtype=torch.uint8)
    elif method == "dp3":
        obs["point_cloud"] = torch.randn(batch, P.n_obs_steps, PARAMS.point_cloud.num_points, 3)
    return obs



@pytest.fixture(scope="module")
def encoder():
    e = PARAMS.encoder
    return build_frozen_encoder(e.arch, None, e.seed, image_size=e.image_size, dtype=e.dtype, view_mode=e.view_mode)


def _policy(method, encoder, params=PARAMS):
    views = len(methods.get(method).cameras(params))
    policy = build_policy(method, params, _Shapes(method, encoder, params))
    policy.fit_normalizer({"action": torch.rand(100, 4) * 2 - 1, "proprio": torch.randn(100, 10),
                           "gripper": torch.rand(100, 1), "state": torch.randn(100, 39),
                           "tokens": torch.randn(100, views, encoder.num_tokens, encoder.token_dim).half()})
    train_obs = _obs(method, encoder, PARAMS.train.batch_size, views)
    if "tokens" in train_obs:
        train_obs["tokens"] = train_obs["tokens"].half()  # as the dataset gives them (fp16, as stored)
    return policy, train_obs, views


# the trained methods: a lookup (VINN) takes no training step, and its call is a nearest-neighbour search
TRAINED = [m for m in sorted(PARAMS.methods) if methods.get(m).policy_class() is None]


@pytest.mark.benchmark(group="methods")
@pytest.mark.parametrize("variant", TRAINED + sorted(VARIANTS))
def test_method_speed_at_the_default_params(benchmark, variant, encoder, monkeypatch):
    torch.set_num_threads(PARAMS.train.threads)
    method, params = _method_and_params(variant)
    policy, train_obs, views = _policy(method, encoder, params)
    batch = PARAMS.train.batch_size
    action = torch.rand(batch, P.horizon, 4) * 2 - 1

    def train_step_seconds(precision, fused, fused_attention=False, policy=policy, train_obs=train_obs):
        if fused_attention:  # the projector's attention as it was: nn.TransformerEncoderLayer's own
            monkeypatch.setattr(_TransformerLayer, "_sa_block", torch.nn.TransformerEncoderLayer._sa_block)
        else:
            monkeypatch.undo()
        optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, fused=fused)

        def train_step():
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
                loss = policy.compute_loss({"obs": train_obs, "action": action})["total"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        return median_seconds(train_step)

    policy.train()
    # one run, side by side: the previous path (fp32, per-parameter AdamW, PyTorch attention), fused AdamW, bf16 with it
    step_s = {"fp32": train_step_seconds("fp32", False, fused_attention=True), "fp32_fused": train_step_seconds("fp32", True)}
    if bf16_is_fast(torch.device("cpu")):  # emulated elsewhere (12-35x slower, docs/diagnostics.md): minutes, no news
        step_s["bf16_fused"] = train_step_seconds("bf16", True)
    if method != "state":  # the state method's step beside it: the ratio holds on any machine
        state, state_obs, _ = _policy("state", encoder)
        state.train()
        state_s = train_step_seconds("fp32", True, policy=state, train_obs=state_obs)
    policy.eval()
    call_obs = _obs(method, encoder, 1, views)
    cache = FrameTokenCache(encoder, n_obs_steps=P.n_obs_steps, batch_size=1)
    frame = torch.randint(0, 256, (1, views, PARAMS.encoder.image_size, PARAMS.encoder.image_size, 3),
                          dtype=torch.uint8)
    cache.push(frame)

    def call():
        if method == "vggt_dp":  # the closed loop encodes the newest frame, the cache holds the rest
            call_obs["tokens"] = cache.push(frame)
        with torch.no_grad():
            return policy.predict_action(call_obs)["action"]

    call_s = median_seconds(call)
    counts = policy.parameter_counts()
    samples_per_s = {k: batch / v for k, v in step_s.items()}
    benchmark.extra_info.update(method=variant, parameters=counts, train_batch=batch, policy_call_ms=1000 * call_s,
                                views=views, train_samples_per_s=samples_per_s["fp32_fused"],
                                **{f"train_samples_per_s_{k}": v for k, v in samples_per_s.items()},
                                bf16_speedup_over_fp32=step_s["fp32"] / step_s["bf16_fused"] if "bf16_fused" in step_s
                                else None)
    benchmark.pedantic(call, rounds=3, warmup_rounds=0)
    print(f"\n{variant}: {counts['total'] / 1e6:.2f}M parameters (encoder {counts['obs_encoder'] / 1e6:.2f}M), "
          f"training samples/s at batch {batch}: " + ", ".join(f"{k} {v:.1f}" for k, v in samples_per_s.items())
          + (f" (bf16 {step_s['fp32'] / step_s['bf16_fused']:.2f}x fp32)" if "bf16_fused" in step_s
             else " (bf16 not measured: emulated on this CPU)") + f", policy call {1000 * call_s:.1f} ms at batch 1")
    assert call().shape == (1, P.n_action_steps, 4)
    if method != "state":
        def ratio_again():
            policy.train()  # as measured: training mode (VGGT-DP prunes only there)
            return train_step_seconds("fp32", True, policy=state, train_obs=state_obs) / train_step_seconds("fp32", True)

        gate.check(benchmark, f"train_speed_vs_state.{variant}", state_s / step_s["fp32_fused"], measure_again=ratio_again)
