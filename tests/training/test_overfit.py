"""The whole training path (windows over a store, trainer, EMA, saved policy) can memorise one demo."""

import dataclasses

import torch

from tests.conftest import TINY_AGGREGATOR, write_synthetic_demos
from vggtdp.config import PROJECT_PARAMS, parse_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import precompute_tokens
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.policies.diffusion import load_policy
from vggtdp import methods
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import FINAL_POLICY, train_policy
from tests.training.test_trainer import SMALL


def test_one_demo_is_memorised(tmp_path):
    demos = open_demo_store(write_synthetic_demos(tmp_path / "demos" / "reach-v3.zarr", lengths=(24,)))
    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    precompute_tokens(encoder, demos, ["corner2"], tmp_path / "tokens.zarr", batch_size=8, progress=False)
    params = parse_params({**SMALL, "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "prune_ratio": 0.0}}},
                          defaults=PROJECT_PARAMS)
    p = params.policy
    data = WindowDataset(demos, methods.get("vggt_dp").obs_keys, horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                         n_action_steps=p.n_action_steps, tokens_path=tmp_path / "tokens.zarr")
    torch.manual_seed(0)
    losses = []
    cfg = dataclasses.replace(params.train, epochs=100, batch_size=8, lr=2e-3, warmup_steps=10, checkpoint_every=100)
    train_policy(build_policy("vggt_dp", params, data), data, cfg, tmp_path / "model", data_identity={},
                 progress=False, log_metrics=lambda m, s: losses.append(m["epoch/diffusion"]) if "epoch/diffusion" in m else None)
    assert losses[-1] < 0.2 * losses[0]

    policy = load_policy(tmp_path / "model" / FINAL_POLICY)  # the EMA weights, as evaluation sees them
    batch = data.batch(torch.arange(len(data)))
    predicted = policy.predict_action(batch["obs"], generator=torch.Generator().manual_seed(0))["action"]
    start = p.n_obs_steps - 1
    expert = batch["action"][:, start:start + p.n_action_steps]
    # Actions span [-1, 1]: a mean error of 0.1 is 5% of the range; always predicting the mean action
    # of the demo is several times worse (checked below), so the policy follows the demo step by step.
    error = (predicted - expert).abs().mean()
    baseline = (expert - expert.mean(dim=(0, 1))).abs().mean()
    assert error < 0.1 and baseline > 3 * error
