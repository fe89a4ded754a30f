"""The diagnostics must tell a feature that carries the episode from one that does not, and a policy that
follows the episode from one that replays an average."""

import numpy as np
import pytest
import torch

from tests.training.test_trainer import _setup
from vggtdp.evaluation.first_frames import hidden, marker_pixels
from vggtdp.evaluation.policy_checks import condition_vectors, open_loop
from vggtdp.evaluation.probes import episode_targets, ridge_r2, token_ridge_features
from vggtdp.evaluation.projector_probe import projector_r2
from vggtdp.config import EnvConfig
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.policies.factory import build_policy


def _episodes(n=100, seed=0):
    """States whose object position varies between episodes and whose goal z only jitters, and tokens
    [n, V=2, 1 + 4, 16] where one patch of view 0 encodes the object's x and y under a large static part."""
    rng = np.random.default_rng(seed)
    states = np.zeros((n, 39), np.float32)
    states[:, 4:6] = rng.uniform(-0.1, 0.1, (n, 2))
    states[:, 36:38] = rng.uniform(-0.1, 0.1, (n, 2))  # the goal varies, but no feature shows it
    states[:, 38] = 0.2 + rng.normal(0, 4e-6, n)  # settling jitter, as disassemble's goal height has
    tokens = np.tile(rng.normal(0, 3, (1, 2, 5, 16)), (n, 1, 1, 1)).astype(np.float32)
    tokens += rng.normal(0, 0.001, tokens.shape)
    tokens[:, 0, 2, :2] += 2.0 * states[:, 4:6]
    return states, tokens


def test_targets_are_what_varies_between_episodes():
    states, _ = _episodes()
    targets = episode_targets(states)
    assert targets["object"].shape == (100, 2) and targets["goal"].shape == (100, 2)  # goal z barely moves: dropped


def test_the_ridge_probe_finds_the_object_in_the_tokens_and_nothing_of_the_goal():
    states, tokens = _episodes()
    r2 = ridge_r2(token_ridge_features(tokens, grids=(1, 2)), episode_targets(states), n_train=75)
    assert r2["object"] > 0.9 and r2["goal"] < 0.2


def test_projector_probe_runs_on_raw_and_centred_tokens_and_scores_held_out_episodes():
    states, tokens = _episodes(n=40)
    targets = episode_targets(states)
    for norm in ("none", "center"):
        r2 = projector_r2(tokens, targets, n_train=30, steps=3, width=16, layers=1, heads=2, token_norm=norm)
        assert set(r2) == {"object", "goal"} and all(np.isfinite(v) and v <= 1 for v in r2.values())


def test_open_loop_reports_how_the_first_action_varies_over_episodes(synthetic_task):
    params, data = _setup(synthetic_task)
    torch.manual_seed(0)
    policy = build_policy("vggt_dp", params, data)
    policy.fit_normalizer(data.normalizer_arrays())
    episode_ends = np.array([20, 34])  # the synthetic store's two episodes
    result = open_loop(policy.eval(), data, episode_ends)
    assert len(result["chunk_mae_per_episode"]) == 2 and len(result["first_actions"]) == 2
    assert result["chunk_mae"] > 0 and result["first_action_spread"] >= 0
    demo_first = data.action[[0, 20]].numpy()  # each episode's first action
    assert np.isclose(result["demo_first_action_spread"], demo_first.std(0).mean(), atol=1e-3)
    condition = condition_vectors(policy, {k: v[:, 0] for k, v in data.batch(torch.arange(5))["obs"].items()})
    assert condition.shape == (5, policy.obs_encoder.output_dim)



def test_reachs_goal_marker_shows_in_a_few_pixels_and_is_drawn_again_afterwards():
    env = MetaWorldEnv("reach-v3", EnvConfig(cameras=["corner", "corner2"], image_size=112), depth=False)
    try:
        env.reset(400000)
        before = env.rig.render(env.data, depth=False)
        pixels = marker_pixels(env, "goal")
        assert 0 < pixels["corner"] < 50 and 0 < pixels["corner2"] < 50  # a 4 cm sphere at 112 px
        after = env.rig.render(env.data, depth=False)
        assert all(np.array_equal(before[c].rgb, after[c].rgb) for c in before)
        with pytest.raises(KeyError, match="no site 'target'"):
            marker_pixels(env, "target")
    finally:
        env.close()


def test_a_hidden_marker_gets_its_alpha_back_even_when_the_block_fails():
    rgba = np.array([1.0, 0.0, 0.0, 0.8])
    with pytest.raises(RuntimeError):
        with hidden(rgba):
            assert rgba[3] == 0.0
            raise RuntimeError("render failed")
    assert rgba[3] == 0.8
