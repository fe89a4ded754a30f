"""Where a training step's time goes (issue 26, item 3): FLOPs and wall time per part of one training step
(forward, backward and optimizer step) of every method at the default params, side by side in one run on one
torch thread, with VGGT-DP's encoder as it was (commit BEFORE, loaded from git) beside today's.

    .venv/bin/python results/2026-12-17-step-cost/step_cost.py              # about 4 minutes on 2 cores
    .venv/bin/python results/2026-12-17-step-cost/step_cost.py --rounds 3   # a quick look

Writes step_cost.json and README.md beside this file.

How it measures. Each method's step is written out as a chain of parts (`*_parts` below) that computes what
`DiffusionPolicy.compute_loss` computes: from the same seed the chain's loss and every parameter's gradient
must equal the policy's own (checked before anything is timed). One pass of the chain records each part's
inputs and, in the backward, the gradient of its outputs; a part is then rerun alone, its inputs detached,
as forward plus backward with those gradients (timed sub-calls). FLOPs: torch.utils.flop_counter.FlopCounterMode
over that sub-call (matmuls, convolutions and attention; elementwise work counts 0). Wall time: the rounds
interleave every method, every part and every whole step (compute_loss, backward, fused AdamW step, as
tests/benchmarks/test_methods_benchmark.py), so a background load slows them alike; the tables give each
part's minimum and median over the rounds, the ratios use the whole steps' minima (medians beside them).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import subprocess
import time
import types
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils._pytree import tree_leaves, tree_map
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count

from vggtdp.config import load_params
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.policies.diffusion import policy_from_hparams
from vggtdp.policies.methods import METHODS, build_policy
from vggtdp.policies.obs_encoders import _state

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
BEFORE = "614956b1b22471c7c81ce9b1b5ef61c187a3af20"  # the last commit that changed VGGTDPEncoder before issue 26
ENCODER_FILE = "vggtdp/policies/obs_encoders.py"
aten = torch.ops.aten


# ---- FLOPs ---------------------------------------------------------------------------------------------
def _cpu_sdpa(query, key, value, *args, **kwargs):
    return sdpa_flop_count(query, key, value)


def _cpu_sdpa_backward(grad_out, query, key, value, *args, **kwargs):
    return sdpa_backward_flop_count(grad_out, query, key, value)


def flop_counter() -> FlopCounterMode:
    # FlopCounterMode knows the GPU attention kernels only; the CPU one would count 0
    return FlopCounterMode(display=False, custom_mapping={
        aten._scaled_dot_product_flash_attention_for_cpu: _cpu_sdpa,
        aten._scaled_dot_product_flash_attention_for_cpu_backward: _cpu_sdpa_backward})


# ---- a step as parts -----------------------------------------------------------------------------------
class Parts:
    """`part(name, fn, *args)` runs fn(*args). While recording it keeps the arguments and hooks the outputs
    that need a gradient, so that after the step's backward every part can be rerun alone (`rerun`)."""

    def __init__(self, record: bool):
        self.record, self.entries = record, []

    def __call__(self, name, fn, *args):
        out = fn(*args)
        if self.record:
            entry = {"name": name, "fn": fn, "args": args, "grads": {}}
            for i, leaf in enumerate(tree_leaves(out)):
                if isinstance(leaf, torch.Tensor) and leaf.requires_grad:
                    leaf.register_hook(lambda grad, i=i, entry=entry: entry["grads"].__setitem__(i, grad))
            self.entries.append(entry)
        return out


def rerun(entry) -> None:
    """One part alone: forward from detached copies of its inputs, then backward from its outputs' gradients."""
    args = tree_map(lambda t: t.detach().requires_grad_(t.requires_grad) if isinstance(t, torch.Tensor) else t,
                    entry["args"])
    leaves = tree_leaves(entry["fn"](*args))
    pairs = [(leaves[i], grad) for i, grad in entry["grads"].items()]
    if pairs:
        torch.autograd.backward([p[0] for p in pairs], [p[1] for p in pairs])


def _normalise(policy, batch):
    return policy._prepare_obs(batch["obs"]), policy.normalizer.normalize("action", batch["action"])


def _noise(policy, action):
    noise = torch.randn_like(action)
    steps = torch.randint(0, policy.noise_scheduler.config.num_train_timesteps, (action.shape[0],),
                          device=action.device)
    target = noise if policy.prediction_type == "epsilon" else action
    return policy.noise_scheduler.add_noise(action, noise, steps), steps, target


def _loss(policy, pred, target, proprio_loss=None):
    diffusion = F.mse_loss(pred, target)
    return diffusion if proprio_loss is None else diffusion + policy.proprio_loss_weight * proprio_loss


def _concat(first, *rest):
    return torch.cat([first, *rest], dim=-1).flatten(1)


def _tail(policy, action, cond, part, proprio_loss=None):
    """compute_loss after the encoder: noised actions, the U-Net, the loss."""
    noisy, steps, target = part("action noising", _noise, policy, action)
    pred = part("U-Net", policy.unet, noisy, steps, cond)
    return part("loss", _loss, policy, pred, target, proprio_loss)


def vggt_dp_parts(policy, batch, part, tokens_fn, embed_fn):
    enc = policy.obs_encoder
    obs, action = part("normalise obs and actions", _normalise, policy, batch)
    x = part(tokens_fn.label, tokens_fn, obs["tokens"])
    x = part("input projection + embeddings", embed_fn, x)
    for i, layer in enumerate(enc.transformer.layers):
        x = part(f"transformer layer {i}", layer, x)
    pool = enc.attention_pool if enc.pool == "attention" else (lambda x: x.mean(dim=1))
    pooled = part("final norm + pooling", lambda x: pool(enc.transformer.norm(x)), x)
    visual = part("condition MLP", lambda p: enc.condition_mlp(p).unflatten(0, (-1, enc.n_obs_steps)), pooled)
    state = _state(obs, enc.normalized_keys, enc.n_obs_steps, enc.proprio_input_dim)
    feature = part("proprio MLP", enc.proprio_mlp, state)
    proprio_loss = part("proprio decoder + its loss", lambda v, s: F.mse_loss(enc.proprio_decoder(v), s), visual, state)
    cond = part("condition concat", _concat, visual, feature)
    return _tail(policy, action, cond, part, proprio_loss)


def dp_parts(policy, batch, part):
    enc = policy.obs_encoder
    obs, action = part("normalise obs and actions", _normalise, policy, batch)
    images = part("crop + normalise images", enc.preprocess, obs["rgb"])
    n_obs = images.shape[1]
    features = []
    for v, camera in enumerate([enc.cameras[0]] * enc.n_views if enc.share_backbone else enc.cameras):
        x = images[:, :, v].flatten(0, 1)
        x = part(f"ResNet stem, camera {v}", camera.backbone.stem, x)
        for s, stage in enumerate(camera.backbone.stages):
            x = part(f"ResNet stage {s + 1}, camera {v}", stage, x)
        features.append(part(f"spatial softmax + head, camera {v}",
                             lambda x, c=camera: c.head(c.pool(x)).unflatten(0, (-1, n_obs)), x))
    state = _state(obs, enc.normalized_keys, enc.n_obs_steps, enc.state_dim)
    return _tail(policy, action, part("condition concat", _concat, *features, state), part)


def dp3_parts(policy, batch, part):
    enc = policy.obs_encoder
    obs, action = part("normalise obs and actions", _normalise, policy, batch)
    points = obs["point_cloud"][..., :enc.point_dim]
    x = part("PointNet per-point MLP", enc.point_mlp, points)
    x = part("max over points + projection", lambda x: enc.projection(x.amax(dim=2)), x)
    state = _state(obs, ("proprio", "gripper"), enc.n_obs_steps, enc.state_dim)
    return _tail(policy, action, part("state MLP + concat", lambda x, s: _concat(x, enc.state_mlp(s)), x, state), part)


def state_parts(policy, batch, part):
    enc = policy.obs_encoder
    obs, action = part("normalise obs and actions", _normalise, policy, batch)
    state = _state(obs, enc.keys, enc.n_obs_steps, enc.state_dim)
    return _tail(policy, action, part("state MLP", lambda s: enc.state_mlp(s).flatten(1), state), part)


# ---- VGGT-DP's encoder at BEFORE, and its visual_condition split at the same points as today's ----------
def before_encoder_class():
    source = subprocess.run(["git", "show", f"{BEFORE}:{ENCODER_FILE}"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    module = types.ModuleType("obs_encoders_before")
    exec(compile(source, f"{BEFORE[:7]}:{ENCODER_FILE}", "exec"), module.__dict__)
    return module.VGGTDPEncoder


def before_tokens(enc):
    def tokens(tokens):  # every token converted and centred, then pruned (BEFORE's visual_condition)
        if enc.token_norm == "center":
            tokens = (tokens.float() - enc.token_mean) / enc.token_scale
        return enc.prune(tokens)
    tokens.label = "tokens: centre all, then prune"
    return tokens


def before_embed(enc):
    def embed(tokens):
        x = enc.input_proj(tokens.to(enc.view_embed.dtype))
        token_type = torch.ones(x.shape[-2], dtype=torch.long)
        token_type[0] = 0
        x = x + enc.view_embed[:, None, :] + enc.type_embed[token_type]
        return x.flatten(2, 3).flatten(0, 1)
    return embed


def now_tokens(enc):
    def tokens(tokens):
        return enc.projector_input(tokens)
    tokens.label = "tokens: prune, then centre the kept"
    return tokens


# ---- policies at the default params --------------------------------------------------------------------
class _Shapes:
    """What `build_policy` reads from a dataset: its arrays' shapes."""

    def __init__(self, arrays):
        self.arrays = arrays


def setup(params):
    """{name: (policy, batch, parts function)}: the four methods, VGGT-DP's encoder at BEFORE, and VGGT-DP
    variants that change the model (FLOPs and whole steps only)."""
    e, p, b = params.encoder, params.policy, params.train.batch_size
    frozen = build_frozen_encoder(e.arch, None, e.seed, image_size=e.image_size, dtype=e.dtype, view_mode=e.view_mode)
    n_tokens, size, g = frozen.num_tokens, params.env.image_size, torch.Generator().manual_seed(0)

    def batch_for(method, tokens_shape):
        views = len(METHODS[method].cameras(params))
        arrays = {"tokens": torch.zeros(1, views, *tokens_shape), "rgb": torch.zeros(1, views, size, size, 3),
                  "state": torch.zeros(1, 39)}
        obs = {"proprio": torch.randn(b, p.n_obs_steps, 10, generator=g),
               "gripper": torch.rand(b, p.n_obs_steps, 1, generator=g),
               "state": torch.randn(b, p.n_obs_steps, 39, generator=g),
               "tokens": torch.randn(b, p.n_obs_steps, views, *tokens_shape, generator=g).half(),  # fp16, as stored
               "rgb": torch.randint(0, 256, (b, p.n_obs_steps, views, size, size, 3), generator=g, dtype=torch.uint8),
               "point_cloud": torch.randn(b, p.n_obs_steps, params.point_cloud.num_points, 3, generator=g)}
        fit = {"action": torch.rand(100, 4, generator=g) * 2 - 1, "proprio": torch.randn(100, 10, generator=g),
               "gripper": torch.rand(100, 1, generator=g), "state": torch.randn(100, 39, generator=g),
               "tokens": torch.randn(100, views, *tokens_shape, generator=g).half()}
        batch = {"obs": {k: obs[k] for k in METHODS[method].obs_keys},
                 "action": torch.rand(b, p.horizon, 4, generator=g) * 2 - 1}
        return _Shapes(arrays), fit, batch

    runs = {}
    for method, parts in (("vggt_dp", None), ("dp", dp_parts), ("dp3", dp3_parts), ("state", state_parts)):
        shapes, fit, batch = batch_for(method, (n_tokens, frozen.token_dim))
        torch.manual_seed(0)
        policy = build_policy(method, params, shapes)
        policy.fit_normalizer(fit)
        if method == "vggt_dp":
            before = copy.deepcopy(policy)
            before.obs_encoder = before_encoder_class()(**policy.obs_encoder.hparams)
            before.obs_encoder.load_state_dict(policy.obs_encoder.state_dict())  # the same state_dict keys
            runs["vggt_dp (before)"] = (before, batch, lambda pol, bat, part: vggt_dp_parts(
                pol, bat, part, before_tokens(pol.obs_encoder), before_embed(pol.obs_encoder)))
            runs["vggt_dp"] = (policy, batch, lambda pol, bat, part: vggt_dp_parts(
                pol, bat, part, now_tokens(pol.obs_encoder), pol.obs_encoder.embed))
            runs.update(variants(policy, fit, batch))
        else:
            runs[method] = (policy, batch, parts)
    return runs


VARIANTS = {  # model changes, not made: each needs training runs to show success unchanged
    "prune_ratio 0.75 (16 of 64 patches kept)": dict(prune_ratio=0.75),
    "prune_ratio 0.875 (8 of 64 patches kept)": dict(prune_ratio=0.875),
    "patches pooled 2x2 in the token store (8 of 16 kept)": dict(pooled=2),
    "width 64": dict(width=64),
    "1 transformer layer": dict(layers=1),
    "patches pooled 2x2 + width 64": dict(pooled=2, width=64),
}
BF16 = "bf16 autocast (train.precision bf16; other numerics)"


def variants(policy, fit, batch):
    """VGGT-DP with its encoder's hyper-parameters changed. 'pooled' k: the token store's 8 x 8 patch grid
    pooled k x k, which changes only how many patch tokens the projector reads (here the first ones stand in
    for the pooled: the values do not change FLOPs or time)."""
    out = {}
    for name, change in VARIANTS.items():
        change, hparams = dict(change), copy.deepcopy(policy.hparams)
        kwargs = hparams["obs_encoder"]["kwargs"]
        pooled = change.pop("pooled", 1)
        kwargs.update(change, n_patch_tokens=kwargs["n_patch_tokens"] // pooled ** 2)
        variant = policy_from_hparams(hparams)
        slots = kwargs["n_patch_tokens"] + 1
        variant.fit_normalizer({**fit, "tokens": fit["tokens"][:, :, :slots]})
        variant_batch = {"obs": {**batch["obs"], "tokens": batch["obs"]["tokens"][..., :slots, :].contiguous()},
                         "action": batch["action"]}
        out[f"vggt_dp, {name}"] = (variant, variant_batch, None)
    out[f"vggt_dp, {BF16}"] = (policy, batch, "bf16")
    return out


# ---- measuring -----------------------------------------------------------------------------------------
def make_step(policy, batch, precision="fp32"):
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, fused=True)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            loss = policy.compute_loss(batch)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return step, optimizer


def gradients(policy):
    return {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}


def relative_difference(a: dict, b: dict) -> float:
    """max over tensors of max |a - b| / max |b|: each gradient against its own scale."""
    assert a.keys() == b.keys(), set(a) ^ set(b)
    return max(float((a[k] - b[k]).abs().max() / b[k].abs().max().clamp_min(1e-30)) for k in a)


def record(policy, batch, parts_fn, optimizer):
    """The chain's parts, checked against the policy's own compute_loss from the same seed."""
    policy.train()
    torch.manual_seed(1)
    policy.zero_grad(set_to_none=True)
    loss = policy.compute_loss(batch)["total"]
    loss.backward()
    reference = gradients(policy)
    torch.manual_seed(1)
    policy.zero_grad(set_to_none=True)
    parts = Parts(record=True)
    chained = parts_fn(policy, batch, parts)
    chained.backward()
    check = {"loss": float(loss), "chain_loss_difference": float((chained - loss).detach().abs()),
             "chain_gradient_difference": relative_difference(gradients(policy), reference)}
    assert check["chain_loss_difference"] <= 1e-6 * abs(check["loss"]), check
    assert check["chain_gradient_difference"] < 1e-5, check
    grads = {p: p.grad for p in policy.parameters()}
    parts(f"optimizer step (fused AdamW, {sum(p.numel() for p in policy.parameters()) / 1e6:.2f}M parameters)",
          optimizer.step)
    parts.entries[-1]["param_grads"] = grads  # the optimizer step reads the step's gradients
    return parts.entries, check


def time_call(fn):
    """(wall seconds, this thread's CPU seconds): their ratio says how much of the wall time it had a core."""
    wall, cpu = time.perf_counter(), time.thread_time()
    fn()
    return time.perf_counter() - wall, time.thread_time() - cpu


def prepare(policy, entry):
    """Before a part runs alone: no gradients (as after zero_grad), or the step's own for the optimizer."""
    for p in policy.parameters():
        p.grad = entry.get("param_grads", {}).get(p)


def cpu_info():
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((line.split(":", 1)[1].strip() for line in lscpu.splitlines() if line.startswith("Model name")), "?")
    flags = next((line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("flags")), [])
    return {"model_name": model, "amx_flags": sorted(f for f in flags if f.startswith("amx")),
            "avx512": "avx512f" in flags, "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "logical_cpus": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version()}


def git_state():
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", ENCODER_FILE], cwd=ROOT, capture_output=True,
                           text=True).stdout.strip()
    return {"head": head, "encoder_file_uncommitted": bool(dirty), "before": BEFORE}


def summary(times):
    walls = [w for w, _ in times]
    return {"ms_min": 1e3 * min(walls), "ms_median": 1e3 * statistics.median(walls),
            "cpu_share_median": statistics.median(c / w for w, c in times)}


def measure(params, rounds):
    torch.set_num_threads(1)
    runs = setup(params)
    steps, entries, checks, flops = {}, {}, {}, {}
    for name, (policy, batch, parts_fn) in runs.items():
        steps[name], optimizer = make_step(policy, batch, "bf16" if parts_fn == "bf16" else "fp32")
        policy.train()
        with flop_counter() as counter:
            steps[name]()
        flops[name] = counter.get_total_flops()
        if callable(parts_fn):
            entries[name], checks[name] = record(policy, batch, parts_fn, optimizer)
    checks["vggt_dp against before"] = against_before(runs["vggt_dp"][0], runs["vggt_dp (before)"][0],
                                                      runs["vggt_dp"][1])
    part_flops = {}
    for name, parts in entries.items():
        for entry in parts:
            prepare(runs[name][0], entry)
            with flop_counter() as counter:
                rerun(entry)
            part_flops[name, entry["name"]] = counter.get_total_flops()

    # this core's float32 matmul rate, the ceiling for the projector's matmuls
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    steps[PEAK] = lambda: a @ b
    load = {"loadavg_start": os.getloadavg()}
    step_times = {name: [] for name in steps}
    part_times = {key: [] for key in part_flops}
    for r in range(rounds + 1):  # round 0 warms up and is dropped
        for name, step in steps.items():
            step_times[name].append(time_call(step))
            for entry in entries.get(name, []):
                prepare(runs[name][0], entry)
                part_times[name, entry["name"]].append(time_call(lambda: rerun(entry)))
        print(f"round {r}/{rounds}: " + ", ".join(f"{n} {1e3 * t[-1][0]:.0f} ms" for n, t in step_times.items()),
              flush=True)
    load["loadavg_end"] = os.getloadavg()

    batch_size = params.train.batch_size
    enc = runs["vggt_dp"][0].obs_encoder
    projector_rows = batch_size * enc.n_obs_steps * enc.n_views * enc.n_tokens_per_view  # tokens per step
    peak = summary(step_times.pop(PEAK)[1:])
    out = {"batch_size": batch_size, "rounds": rounds, "torch_threads": torch.get_num_threads(), "cpu": cpu_info(),
           "git": git_state(), "load": load, "checks": checks, "projector_rows": projector_rows,
           "n_obs_steps": params.policy.n_obs_steps, "n_points": params.point_cloud.num_points,
           "matmul_2048_gflop_per_s": 2 * 2048 ** 3 / peak["ms_min"] / 1e6, "methods": {}}
    for name, times in step_times.items():
        whole = summary(times[1:])
        whole.update(gflop=flops[name] / 1e9, samples_per_s=1e3 * batch_size / whole["ms_min"],
                     samples_per_s_median=1e3 * batch_size / whole["ms_median"])
        parts = [{"part": e["name"], "gflop": part_flops[name, e["name"]] / 1e9,
                  **summary(part_times[name, e["name"]][1:])} for e in entries.get(name, [])]
        out["methods"][name] = {"step": whole, "parts": parts}
    state = out["methods"]["state"]["step"]
    for method in out["methods"].values():
        method["step"]["vs_state"] = state["ms_min"] / method["step"]["ms_min"]
        method["step"]["vs_state_median"] = state["ms_median"] / method["step"]["ms_median"]
    return out


def against_before(now, before, batch):
    """Today's VGGT-DP against BEFORE's from the same parameters and seed: loss and gradients."""
    before.load_state_dict(now.state_dict())  # strict: the state_dict keys are BEFORE's
    losses, grads = [], []
    for policy in (now, before):
        torch.manual_seed(2)
        policy.zero_grad(set_to_none=True)
        loss = policy.compute_loss(batch)["total"]
        loss.backward()
        losses.append(loss.detach())
        grads.append(gradients(policy))
    return {"loss_difference": float((losses[0] - losses[1]).abs()),
            "gradient_difference": relative_difference(*grads)}


# ---- writing -------------------------------------------------------------------------------------------
PEAK = "float32 matmul 2048 x 2048"
MAIN = ("vggt_dp (before)", "vggt_dp", "dp", "dp3", "state")


def table(parts):
    total_ms, total_flop = sum(p["ms_min"] for p in parts), sum(p["gflop"] for p in parts)
    lines = ["| part | GFLOP | ms (min) | ms (median) | share of time | share of FLOPs | GFLOP/s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for p in parts:
        rate = f"{p['gflop'] / p['ms_min'] * 1e3:.0f}" if p["gflop"] else "-"
        lines.append(f"| {p['part']} | {p['gflop']:.3f} | {p['ms_min']:.1f} | {p['ms_median']:.1f} | "
                     f"{100 * p['ms_min'] / total_ms:.1f} % | {100 * p['gflop'] / total_flop:.1f} % | {rate} |")
    lines.append(f"| **sum of parts** | **{total_flop:.2f}** | **{total_ms:.1f}** | | 100 % | 100 % | "
                 f"{total_flop / total_ms * 1e3:.0f} |")
    return lines


def part_sum(method, prefixes, key="ms_min"):
    return sum(p[key] for p in method["parts"] if p["part"].startswith(prefixes))


def shares(method, prefixes):
    """'x % of the time and y % of the FLOPs (ms, GFLOP/s)' of the parts named with these prefixes."""
    ms, gflop = part_sum(method, prefixes), part_sum(method, prefixes, "gflop")
    time_share, flop_share = ms / part_sum(method, ""), gflop / part_sum(method, "", "gflop")
    rate = f", {gflop / ms * 1e3:.0f} GFLOP/s" if gflop else ""
    return f"{100 * time_share:.0f} % of the time and {100 * flop_share:.1f} % of the FLOPs ({ms:.0f} ms{rate})"


PROJECTOR = ("tokens", "input projection", "transformer", "final norm", "condition MLP")


def findings(out):
    m, peak = out["methods"], out["matmul_2048_gflop_per_s"]
    now, before, state = m["vggt_dp"], m["vggt_dp (before)"], m["state"]
    projector_gflop = part_sum(now, PROJECTOR, "gflop")
    rest = part_sum(now, "") - part_sum(now, PROJECTOR)  # U-Net, heads, loss, optimizer: what state also pays
    budget = 2 * state["step"]["ms_min"] - rest  # what the projector may take at 0.5x
    layer_rate = part_sum(now, "transformer", "gflop") / part_sum(now, "transformer") * 1e3
    points = out["batch_size"] * out["n_obs_steps"] * out["n_points"]
    unet_rates = [part_sum(m[n], "U-Net", "gflop") / part_sum(m[n], "U-Net") * 1e3 for n in MAIN]
    return [
        "## Time against FLOPs", "",
        f"- **VGGT-DP**: the projector does {projector_gflop / part_sum(now, 'U-Net', 'gflop'):.1f}x the U-Net's "
        f"FLOPs; its two transformer layers take {shares(now, 'transformer')}. Before, the token preparation "
        f"(every token converted from fp16 and centred, then pruned by advanced indexing) took "
        f"{part_sum(before, 'tokens'):.0f} ms, now {part_sum(now, 'tokens'):.0f} ms; input projection + "
        f"embeddings {part_sum(before, 'input'):.0f} -> {part_sum(now, 'input'):.0f} ms; the layers "
        f"{part_sum(before, 'transformer'):.0f} -> {part_sum(now, 'transformer'):.0f} ms (fused attention).",
        f"- **Why exactly equivalent changes cannot reach 0.5x**: at 0.5x the state method's samples/s the step may "
        f"take {2 * state['step']['ms_min']:.0f} ms (twice the state step). The U-Net, heads, loss and optimizer "
        f"take {rest:.0f} ms of it (their parts), which leaves {budget:.0f} ms for the projector's "
        f"{projector_gflop:.1f} GFLOP: {projector_gflop / budget * 1e3:.0f} GFLOP/s, against {peak:.0f} GFLOP/s "
        f"for a large float32 matmul on this core and {layer_rate:.0f} GFLOP/s in the layers (matmuls of "
        f"{out['projector_rows']:,} rows by 128 x 128-512, with LayerNorm, GELU, the attention and residual adds "
        "between them). Only computing less, or in bf16, gets there (next section).",
        f"- **DP**: the ResNet takes {shares(m['dp'], 'ResNet')}; its stem (a 7x7 convolution of 3 channels at full "
        f"resolution, GroupNorm, max-pool) {shares(m['dp'], 'ResNet stem')}, stage 4 "
        f"{shares(m['dp'], 'ResNet stage 4')}: the FLOPs per second rise from the stem's few channels on large "
        f"images to the last stage's many on small ones. Cropping and normalising the uint8 images (no FLOPs) take "
        f"{100 * part_sum(m['dp'], 'crop') / part_sum(m['dp'], ''):.0f} % of the time; the U-Net "
        f"{shares(m['dp'], 'U-Net')}.",
        f"- **DP3**: the per-point MLP (Linear, LayerNorm, ReLU at 64, 128, 256 channels over "
        f"{points:,} points) takes {shares(m['dp3'], 'PointNet')}: LayerNorm and ReLU, forward and backward, "
        "over activations of up to 256 values per point, and a first Linear with 3 inputs. The max over points "
        f"and the projection take {shares(m['dp3'], 'max')}: the max's backward builds a mask as large as the "
        f"activations ({points * 256 / 1e6:.1f}M values: a comparison, a float copy, a count of ties and a "
        "product, each a pass over them).",
        f"- **state**: the U-Net, {shares(state, 'U-Net')}; every method pays it ({min(unet_rates):.0f}-"
        f"{max(unet_rates):.0f} GFLOP/s: convolutions over 4-16 steps).", ""]


def readme(out):
    cpu, git, load, methods, peak = out["cpu"], out["git"], out["load"], out["methods"], out["matmul_2048_gflop_per_s"]
    dirty = f" with uncommitted changes to `{ENCODER_FILE}`" if git["encoder_file_uncommitted"] else ""
    check, now = out["checks"]["vggt_dp against before"], methods["vggt_dp"]
    spread = [100 * (methods[n]["step"]["ms_median"] / methods[n]["step"]["ms_min"] - 1) for n in MAIN]
    lines = [
        "# Where a training step's time goes, per method and per part (issue 26, item 3)", "",
        "Written by `step_cost.py` (its docstring says how it measures); every figure is also in "
        "[step_cost.json](step_cost.json).", "",
        f"- Code: HEAD {git['head'][:7]}{dirty}. `vggt_dp (before)` is `{ENCODER_FILE}` at {git['before'][:7]}, "
        "loaded from git, with the same parameters (today's state_dict loads into it, strict).",
        f"- CPU: {cpu['model_name']}, {cpu['logical_cpus']} logical CPUs; AMX flags: "
        f"{', '.join(cpu['amx_flags']) or 'none'}; torch {cpu['torch']}, `torch.backends.cpu.get_cpu_capability()`"
        f" = {cpu['torch_cpu_capability']}; one torch thread. A 2048 x 2048 float32 matmul runs at {peak:.0f} "
        "GFLOP/s. (The issue's 129 against 476 samples/s, 0.27x, were 2 threads on an AVX2-only CPU.)",
        f"- Load: another process's training and evaluation jobs ran on the 2 cores throughout (load average "
        f"{load['loadavg_start'][0]:.1f} at the start, {load['loadavg_end'][0]:.1f} at the end). The column 'had a "
        "core' is the median of this thread's CPU time over wall time per step (the rest it waited); the steps' "
        f"medians run {min(spread):.0f}-{max(spread):.0f} % above their minima. Absolute times are inflated by the "
        "load; the interleaved minima and their ratios much less.",
        f"- Batch {out['batch_size']}, the default params; {out['rounds']} interleaved rounds after a warm-up.", "",
        "## Whole steps, side by side", "",
        "| run | GFLOP per step | ms (min) | ms (median) | samples/s (min) | ÷ state's samples/s (min) | (median) "
        "| had a core |",
        "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name in MAIN:
        s = methods[name]["step"]
        lines.append(f"| {name} | {s['gflop']:.2f} | {s['ms_min']:.0f} | {s['ms_median']:.0f} | "
                     f"{s['samples_per_s']:.0f} | **{s['vs_state']:.3f}** | {s['vs_state_median']:.3f} | "
                     f"{100 * s['cpu_share_median']:.0f} % |")
    lines += [
        "", f"Today's VGGT-DP against its encoder at {git['before'][:7]}, same parameters and seed: the loss differs "
        f"by {check['loss_difference']:.1e}, every gradient by at most {check['gradient_difference']:.1e} of its "
        "largest entry. Each part chain below reproduced its policy's loss and gradients before it was timed "
        "(`checks` in step_cost.json).", "", *findings(out),
        "## Model changes that would (not made: each needs training runs to show success unchanged)", "",
        "| VGGT-DP variant | GFLOP per step | FLOPs saved | ms (min) | ÷ state's samples/s (min) | (median) |",
        "|---|---:|---:|---:|---:|---:|"]
    for name in ["vggt_dp"] + [n for n in methods if n.startswith("vggt_dp, ")]:
        s = methods[name]["step"]
        saved = "- (same model)" if name.endswith(BF16) else f"{100 * (1 - s['gflop'] / now['step']['gflop']):.0f} %"
        label = "the default, today's code" if name == "vggt_dp" else name.removeprefix("vggt_dp, ")
        lines.append(f"| {label} | {s['gflop']:.2f} | {saved} | {s['ms_min']:.0f} | **{s['vs_state']:.3f}** | "
                     f"{s['vs_state_median']:.3f} |")
    lines += ["", "## Per part", "",
              "GFLOP: FlopCounterMode over the part's forward and backward (matmuls, convolutions, attention; "
              "elementwise work, gathers and the optimizer count 0). ms: the part run alone (its inputs detached, "
              "backward from its outputs' recorded gradients), so the parts' sum differs a little from the whole "
              "step (caches, allocation). Today's attention is PyTorch's fused kernel, whose backward recomputes "
              "the scores: its FLOP count is 0.3 GFLOP above the matmul attention's per layer.", ""]
    for name in MAIN:
        m = methods[name]
        lines += [f"### {name}", "", *table(m["parts"]), "",
                  f"Whole step: {m['step']['ms_min']:.1f} ms (min), {m['step']['gflop']:.2f} GFLOP.", ""]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args()
    out = measure(load_params(ROOT / "params.yaml"), args.rounds)
    (HERE / "step_cost.json").write_text(json.dumps(out, indent=1) + "\n")
    (HERE / "README.md").write_text(readme(out) + "\n")


if __name__ == "__main__":
    main()
