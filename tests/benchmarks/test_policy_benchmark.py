"""Policy-side speed on this CPU, at the default params: one closed-loop policy call, and training steps
on cached tokens against the same step with the frozen encoder run on the fly (ratio in one run)."""

import pytest
import torch

from vggtdp.config import load_params
from vggtdp.encoders.tokens import FrameTokenCache, build_frozen_encoder
from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp import methods
from tests.benchmarks import gate
from tests.benchmarks.timing import median_seconds
from tests.conftest import PROJECT_ROOT

PARAMS = load_params(PROJECT_ROOT / "params.yaml")
VIEWS, SIZE = len(PARAMS.encoder_cameras), PARAMS.encoder.image_size


class _Tokens:  # what build_encoder reads from a dataset: the token array's shape
    def __init__(self, encoder):
        self.arrays = {"tokens": torch.zeros(1, VIEWS, encoder.num_tokens, encoder.token_dim)}


@pytest.fixture(scope="module")
def encoder():
    e = PARAMS.encoder
    return build_frozen_encoder(e.arch, None, e.seed, image_size=SIZE, dtype=e.dtype, view_mode=e.view_mode)


@pytest.fixture(scope="module")
def policy(encoder):
    p = PARAMS.policy
    obs_encoder = methods.get("vggt_dp").encoder_class().from_config(PARAMS.methods["vggt_dp"], p.n_obs_steps, _Tokens(encoder))
    policy = DiffusionPolicy(obs_encoder, horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                             n_action_steps=p.n_action_steps, down_dims=tuple(p.down_dims),
                             num_inference_steps=p.num_inference_steps, prediction_type=p.prediction_type)
    policy.fit_normalizer({"action": torch.rand(100, 4) * 2 - 1, "proprio": torch.randn(100, 10),
                           "gripper": torch.rand(100, 1),  # tokens: for token_norm "center"
                           "tokens": torch.randn(100, VIEWS, encoder.num_tokens, encoder.token_dim).half()})
    return policy



@pytest.mark.benchmark(group="policy-call")
def test_policy_call_latency_at_batch_1(benchmark, encoder, policy):
    """Closed loop: encode the newest frame (FTR), then projector + 10 DDIM steps of the U-Net."""
    p = PARAMS.policy
    cache = FrameTokenCache(encoder, n_obs_steps=p.n_obs_steps, batch_size=1)
    frame = torch.randint(0, 256, (1, VIEWS, SIZE, SIZE, 3), dtype=torch.uint8)
    cache.push(frame)
    state = {"proprio": torch.randn(1, p.n_obs_steps, 10), "gripper": torch.rand(1, p.n_obs_steps, 1)}
    policy.eval()

    def call():
        return policy.predict_action({"tokens": cache.push(frame), **state})["action"]

    action = benchmark.pedantic(call, rounds=5, warmup_rounds=1)
    benchmark.extra_info.update(preset=PARAMS.encoder.arch, views=VIEWS, image_size=SIZE,
                                ddim_steps=p.num_inference_steps, parameters=policy.parameter_counts())
    assert action.shape == (1, p.n_action_steps, 4)
    # The share of the call in its DDIM steps' U-Net forwards, measured side by side: overhead added
    # around the U-Net (encoding, scheduler, normaliser) lowers it.
    cond = policy.obs_encoder(policy._prepare_obs({"tokens": cache.push(frame), **state}))
    traj, t = torch.randn(1, p.horizon, 4), policy.noise_scheduler.timesteps[0]

    def unet_and_call_seconds():
        with torch.no_grad():
            unet_s = median_seconds(lambda: policy.unet(traj, t, cond), rounds=9)
        return unet_s, median_seconds(call, rounds=5)

    def share(seconds):
        return p.num_inference_steps * seconds[0] / seconds[1]

    unet_s, call_s = unet_and_call_seconds()
    benchmark.extra_info.update(unet_forward_ms=1000 * unet_s, call_ms=1000 * call_s)
    gate.check(benchmark, "unet_share_of_policy_call", share((unet_s, call_s)),
               measure_again=lambda: share(unet_and_call_seconds()))


@pytest.mark.benchmark(group="training-step")
def test_training_on_cached_tokens_against_encoding_on_the_fly(benchmark, encoder, policy):
    p, batch = PARAMS.policy, 8
    images = torch.randint(0, 256, (batch, p.n_obs_steps, VIEWS, SIZE, SIZE, 3), dtype=torch.uint8)
    cached = encoder(images.flatten(0, 1)).unflatten(0, (batch, p.n_obs_steps))
    rest = {"proprio": torch.randn(batch, p.n_obs_steps, 10), "gripper": torch.rand(batch, p.n_obs_steps, 1)}
    action = torch.rand(batch, p.horizon, 4) * 2 - 1
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    policy.train()

    def step(tokens):
        loss = policy.compute_loss({"obs": {"tokens": tokens, **rest}, "action": action})["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def cached_and_on_the_fly_seconds():
        return (median_seconds(lambda: step(cached)),
                median_seconds(lambda: step(encoder(images.flatten(0, 1)).unflatten(0, (batch, p.n_obs_steps)))))

    on_cached, on_the_fly = cached_and_on_the_fly_seconds()
    benchmark.extra_info.update(batch=batch, cached_samples_per_s=batch / on_cached,
                                on_the_fly_samples_per_s=batch / on_the_fly, speedup=on_the_fly / on_cached)
    benchmark.pedantic(step, args=(cached,), rounds=3, warmup_rounds=1)
    print(f"\ntraining samples/s: cached tokens {batch / on_cached:.1f}, encoder on the fly {batch / on_the_fly:.1f} "
          f"({on_the_fly / on_cached:.1f}x)")
    gate.check(benchmark, "cached_tokens_speedup", on_the_fly / on_cached,  # the frozen encoder off the step
               measure_again=lambda: (lambda s: s[1] / s[0])(cached_and_on_the_fly_seconds()))
