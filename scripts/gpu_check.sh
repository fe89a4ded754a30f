#!/usr/bin/env bash
# For the day a GPU is lent: is the CUDA path real? Checks, in order, and prints one line each:
#   1. a CUDA build of torch sees a GPU (bootstrap with TORCH_INDEX_URL=https://download.pytorch.org/whl/cu126);
#   2. one training step of the paper-size U-Net (down_dims [512, 1024, 2048], ~255M parameters,
#      batch 128) and its DDIM policy call, timed on the GPU;
#   3. a forward of the VGGT-1B aggregator (random weights, 909M parameters) on 1, 2 and 4 frames at 518 px;
#   4. the smoke pipeline (the tiny params of tests/test_pipeline.py) with every device set to cuda.
# Writes gpu_check.json (figures) in the working directory. Usage: scripts/gpu_check.sh [--skip-smoke]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3

"$PY" - <<'EOF'
import json, time, torch
assert torch.cuda.is_available(), f"torch {torch.__version__} sees no CUDA GPU: bootstrap a CUDA build (README, GPU)"
device = torch.device("cuda")
out = {"torch": torch.__version__, "gpu": torch.cuda.get_device_name(0),
       "memory_gib": round(torch.cuda.get_device_properties(0).total_memory / 2**30, 1)}
print(f"1. {out['gpu']} ({out['memory_gib']} GiB), torch {out['torch']}")

def timed(fn, repeats=5):
    fn(); torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    torch.cuda.synchronize()
    return (time.perf_counter() - start) / repeats

from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp.methods.state.modeling import LowDimEncoder
policy = DiffusionPolicy(LowDimEncoder.of(n_obs_steps=2, state_dim=11, feature_dim=64), down_dims=(512, 1024, 2048),
                         prediction_type="sample").to(device)
policy.fit_normalizer({"action": torch.rand(100, 4) * 2 - 1, "proprio": torch.randn(100, 10), "gripper": torch.rand(100, 1)})
optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, fused=True)
batch = {"obs": {"proprio": torch.randn(128, 2, 10, device=device), "gripper": torch.rand(128, 2, 1, device=device)},
         "action": torch.rand(128, 16, 4, device=device) * 2 - 1}
def step():
    with torch.autocast("cuda", dtype=torch.bfloat16):
        loss = policy.compute_loss(batch)["total"]
    optimizer.zero_grad(); loss.backward(); optimizer.step()
out["unet_parameters_m"] = round(sum(p.numel() for p in policy.unet.parameters()) / 1e6, 1)
out["unet_train_step_ms_batch128_bf16"] = round(1000 * timed(step), 1)
policy.eval()
obs1 = {k: v[:1] for k, v in batch["obs"].items()}
out["policy_call_ms_batch1"] = round(1000 * timed(lambda: policy.predict_action(obs1)), 1)
print(f"2. U-Net {out['unet_parameters_m']}M: train step {out['unet_train_step_ms_batch128_bf16']} ms (batch 128, bf16), "
      f"policy call {out['policy_call_ms_batch1']} ms (batch 1, 10 DDIM steps)")

from vggtdp.encoders.vggt import build_aggregator, preset_config
aggregator = build_aggregator(preset_config("vggt-1b")).to(device).eval()
for frames in (1, 2, 4):
    images = torch.rand(1, frames, 3, 518, 518, device=device)
    with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16):
        ms = 1000 * timed(lambda: aggregator(images, last_only=True), repeats=3)
    out[f"vggt1b_forward_ms_{frames}_frames"] = round(ms, 1)
print("3. VGGT-1B aggregator forward (518 px, bf16): " + ", ".join(
    f"{f} frames {out[f'vggt1b_forward_ms_{f}_frames']} ms" for f in (1, 2, 4)) + " (paper, H100: 40 / 50 / 70 ms)")
json.dump(out, open("gpu_check.json", "w"), indent=2)
EOF

if [ "${1:-}" != "--skip-smoke" ]; then
  # the smoke pipeline on cuda: tests/test_pipeline.py with every device set to cuda
  VGGTDP_SMOKE_DEVICE=cuda "$PY" -m pytest -q -x tests/test_pipeline.py -k "runs_the_pipeline" -p no:cacheprovider
  echo "4. the smoke pipeline ran with every device on cuda"
fi
