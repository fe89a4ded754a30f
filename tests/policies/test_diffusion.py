"""The diffusion policy trains on dataset-unit batches, predicts dataset-unit action chunks from the
right frames, memorises a demo it is overfitted on, and comes back identical from a checkpoint."""

import math

import pytest
import torch

from vggtdp.policies.diffusion import (
    DiffusionPolicy,
    load_policy,
    policy_from_checkpoint_dict,
    save_policy,
)
from vggtdp.policies.normalizer import NotFittedError
from vggtdp.methods.state.modeling import LowDimEncoder
from vggtdp.methods.vggt_dp.modeling import VGGTDPEncoder

H, TO, TA, V, NP, D = 16, 2, 8, 2, 8, 16


def demo(length=40, seed=0):
    """One smooth demo whose actions are a fixed function of the robot state (proprio + gripper) and
    whose tokens encode that state, cut into training windows like Diffusion Policy's sampler
    (edges padded by repetition)."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, length)[:, None]
    proprio = torch.cat([torch.sin(math.pi * s * (k + 1) / 3 + k) for k in range(10)], dim=-1)
    gripper = (s > 0.5).float()
    mixing = torch.randn(11, 4, generator=g)
    action = torch.tanh(0.7 * torch.cat([proprio, gripper], dim=-1) @ mixing)  # in (-1, 1)
    # stand-in VGGT tokens that, like real ones, carry the robot's state (plus per-token noise)
    seen = torch.cat([proprio, gripper], dim=-1) @ torch.randn(11, D, generator=g)
    tokens = seen[:, None, None, :] + 0.3 * torch.randn(length, V, NP + 1, D, generator=g)

    def frames(start, n):
        return torch.arange(start, start + n).clamp(0, length - 1)

    starts = range(-(TO - 1), length - H + TA)
    windows = {
        "obs": {"proprio": torch.stack([proprio[frames(i, TO)] for i in starts]),
                "gripper": torch.stack([gripper[frames(i, TO)] for i in starts]),
                "tokens": torch.stack([tokens[frames(i, TO)] for i in starts])},
        "action": torch.stack([action[frames(i, H)] for i in starts]),
    }
    # the training arrays a WindowDataset gives the normalizer (tokens: for the default centred tokens)
    arrays = {"action": action, "proprio": proprio, "gripper": gripper, "tokens": tokens}
    return windows, arrays


def tiny_vggt_dp_policy(proprio_loss_weight=1.0, **overrides):
    torch.manual_seed(0)
    enc = VGGTDPEncoder.of(token_dim=D, n_views=V, n_obs_steps=TO, n_patch_tokens=NP, width=32, layers=1,
                           heads=2, condition_dim=16, proprio_dim=16, proprio_loss_weight=proprio_loss_weight)
    kwargs = dict(horizon=H, n_obs_steps=TO, n_action_steps=TA, down_dims=(32, 64), diffusion_step_embed_dim=32)
    kwargs.update(overrides)
    return DiffusionPolicy(enc, **kwargs)


def tiny_state_policy(**overrides):
    torch.manual_seed(0)
    kwargs = dict(horizon=H, n_obs_steps=TO, n_action_steps=TA, down_dims=(32, 64), diffusion_step_embed_dim=32)
    kwargs.update(overrides)
    return DiffusionPolicy(LowDimEncoder.of(n_obs_steps=TO, feature_dim=32), **kwargs)


def batch_of(windows, n):
    return {"obs": {k: v[:n] for k, v in windows["obs"].items()}, "action": windows["action"][:n]}


class TestLoss:
    def test_total_is_diffusion_plus_weighted_proprio(self):
        windows, arrays = demo()
        policy = tiny_vggt_dp_policy(proprio_loss_weight=0.5)
        policy.fit_normalizer(arrays)
        losses = policy.compute_loss(batch_of(windows, 4))
        assert set(losses) == {"diffusion", "proprio", "total"}
        assert all(torch.isfinite(v) and v.ndim == 0 for v in losses.values())
        assert losses["proprio"] > 0
        torch.testing.assert_close(losses["total"], losses["diffusion"] + 0.5 * losses["proprio"])

    def test_an_encoder_without_auxiliary_loss_gives_a_zero_proprio_loss(self):
        windows, arrays = demo()
        policy = tiny_state_policy()
        policy.fit_normalizer(arrays)
        losses = policy.compute_loss(batch_of(windows, 4))
        assert losses["proprio"].item() == 0.0
        torch.testing.assert_close(losses["total"], losses["diffusion"])

    def test_refuses_to_train_before_the_normalizer_is_fitted(self):
        windows, _ = demo()
        with pytest.raises(NotFittedError):
            tiny_state_policy().compute_loss(batch_of(windows, 2))

    def test_fit_normalizer_names_missing_fields(self):
        _, arrays = demo()
        del arrays["gripper"]
        with pytest.raises(KeyError, match="gripper"):
            tiny_vggt_dp_policy().fit_normalizer(arrays)

    def test_centred_tokens_need_the_training_tokens_to_fit(self):
        windows, arrays = demo()
        arrays.pop("tokens")
        policy = DiffusionPolicy(VGGTDPEncoder.of(token_dim=D, n_views=V, n_obs_steps=TO, n_patch_tokens=NP, width=32,
                                               layers=1, heads=2, token_norm="center"),
                                 horizon=H, n_obs_steps=TO, n_action_steps=TA, down_dims=(32, 64))
        with pytest.raises(KeyError, match=r"missing \['tokens'\].*token_norm 'center'.*methods.vggt_dp.token_norm: none"):
            policy.fit_normalizer(arrays)
        assert len(policy.normalizer) == 0  # checked before anything was fitted

        policy.fit_normalizer(arrays | {"tokens": windows["obs"]["tokens"][:, 0]})
        assert set(policy.normalizer) == {"action", "proprio", "gripper"}
        assert policy.obs_encoder.token_mean.abs().sum() > 0

    def test_a_few_steps_lower_both_losses_of_vggt_dp(self):
        windows, arrays = demo()
        policy = tiny_vggt_dp_policy()
        policy.fit_normalizer(arrays)
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
        history = []
        for _ in range(60):
            losses = policy.compute_loss(windows)
            opt.zero_grad()
            losses["total"].backward()
            opt.step()
            history.append({k: v.item() for k, v in losses.items()})
        for key in ("diffusion", "proprio"):
            first = sum(h[key] for h in history[:10]) / 10
            last = sum(h[key] for h in history[-10:]) / 10
            assert last < 0.6 * first, key


class TestPrediction:
    def test_returns_chunks_in_dataset_units_starting_at_the_last_observed_frame(self):
        windows, arrays = demo()
        policy = tiny_vggt_dp_policy().eval()
        policy.fit_normalizer(arrays)
        out = policy.predict_action(batch_of(windows, 3)["obs"], generator=torch.Generator().manual_seed(0))
        assert out["action_pred"].shape == (3, H, 4)
        assert out["action"].shape == (3, TA, 4)
        assert torch.equal(out["action"], out["action_pred"][:, TO - 1:TO - 1 + TA])
        # clip_sample keeps normalised actions in [-1, 1]: dataset units stay within the data range
        lo, hi = arrays["action"].min(0).values, arrays["action"].max(0).values
        assert ((out["action_pred"] >= lo - 1e-5) & (out["action_pred"] <= hi + 1e-5)).all()

    def test_conditions_only_on_the_first_n_obs_steps_frames(self):
        windows, arrays = demo()
        policy = tiny_vggt_dp_policy().eval()
        policy.fit_normalizer(arrays)
        obs = batch_of(windows, 2)["obs"]
        longer = {k: torch.cat([v, torch.randn_like(v[:, :1])], dim=1) for k, v in obs.items()}
        a = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))["action_pred"]
        b = policy.predict_action(longer, generator=torch.Generator().manual_seed(1))["action_pred"]
        torch.testing.assert_close(a, b)

    def test_the_generator_makes_sampling_reproducible(self):
        windows, arrays = demo()
        policy = tiny_state_policy().eval()
        policy.fit_normalizer(arrays)
        obs = batch_of(windows, 2)["obs"]
        sample = [policy.predict_action(obs, generator=torch.Generator().manual_seed(s))["action_pred"]
                  for s in (3, 3, 4)]
        assert torch.equal(sample[0], sample[1])
        assert not torch.equal(sample[0], sample[2])

    def test_refuses_to_predict_before_the_normalizer_is_fitted(self):
        windows, _ = demo()
        with pytest.raises(NotFittedError):
            tiny_state_policy().predict_action(batch_of(windows, 1)["obs"])


class TestConstruction:
    @pytest.mark.parametrize("overrides, message", [
        (dict(n_action_steps=16), "n_action_steps"),
        (dict(horizon=15), "multiple of 2"),
        (dict(prediction_type="v_prediction"), "prediction_type"),
        (dict(num_inference_steps=200), "num_inference_steps"),
    ])
    def test_refuses_inconsistent_settings(self, overrides, message):
        with pytest.raises(ValueError, match=message):
            tiny_state_policy(**overrides)

    def test_refuses_an_encoder_built_for_another_window(self):
        with pytest.raises(ValueError, match="n_obs_steps"):
            DiffusionPolicy(LowDimEncoder.of(n_obs_steps=3), n_obs_steps=2)

    def test_parameter_counts_add_up(self):
        counts = tiny_vggt_dp_policy().parameter_counts()
        assert counts["total"] == counts["obs_encoder"] + counts["unet"]
        parts = sum(v for k, v in counts.items() if k.startswith("obs_encoder."))
        assert parts == counts["obs_encoder"]


class TestCheckpoint:
    def test_a_saved_policy_predicts_exactly_the_same_actions(self, tmp_path):
        windows, arrays = demo()
        policy = tiny_vggt_dp_policy(prediction_type="sample", num_inference_steps=5)
        policy.fit_normalizer(arrays)
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
        for _ in range(3):  # move the weights off their initialisation
            loss = policy.compute_loss(batch_of(windows, 8))["total"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        policy.eval()
        save_policy(policy, tmp_path / "policy.pt")
        restored = load_policy(tmp_path / "policy.pt")
        assert restored.hparams == policy.hparams
        assert dict(restored.noise_scheduler.config) == dict(policy.noise_scheduler.config)
        obs = batch_of(windows, 4)["obs"]
        expected = policy.predict_action(obs, generator=torch.Generator().manual_seed(7))
        actual = restored.predict_action(obs, generator=torch.Generator().manual_seed(7))
        assert torch.equal(expected["action_pred"], actual["action_pred"])

    def test_the_checkpoint_dict_holds_the_normalizer_and_refuses_foreign_dicts(self):
        _, arrays = demo()
        policy = tiny_state_policy()
        policy.fit_normalizer(arrays)
        d = policy.checkpoint_dict()
        assert {"normalizer.action.scale", "normalizer.proprio.offset"} <= set(d["state_dict"])
        assert d["hparams"]["obs_encoder"] == {"name": "state", "kwargs": policy.obs_encoder.hparams}
        with pytest.raises(ValueError, match="not a policy checkpoint"):
            policy_from_checkpoint_dict({"state_dict": d["state_dict"]})


def test_overfits_one_demo_and_reproduces_its_actions():
    """200 AdamW steps on one 40-step demo: the loss falls > 5x and DDIM (10 steps) gives back the
    demo's action chunks with a mean absolute error < 0.1, 5% of the [-1, 1] action range; always
    predicting the demo's mean action scores about 0.7. prediction_type "sample" (the public VGGT-DP
    code's choice) memorises in a few hundred steps; "epsilon" needs ~3x more to reach the same
    error, too slow for this test."""
    windows, arrays = demo()
    policy = tiny_state_policy(prediction_type="sample")
    policy.fit_normalizer(arrays)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=1e-6)
    history = []
    for _ in range(200):
        loss = policy.compute_loss(windows)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(loss.item())
    assert sum(history[-20:]) < sum(history[:20]) / 5

    policy.eval()
    out = policy.predict_action(windows["obs"], generator=torch.Generator().manual_seed(0))
    executed = windows["action"][:, TO - 1:TO - 1 + TA]
    mean_action_error = (windows["action"] - arrays["action"].mean(0)).abs().mean()
    assert mean_action_error > 0.5
    assert (out["action"] - executed).abs().mean() < 0.1
