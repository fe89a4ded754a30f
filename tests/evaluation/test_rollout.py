import gymnasium as gym
import numpy as np
import pytest
import torch

from tests.conftest import TINY_AGGREGATOR
from vggtdp.config import EnvConfig
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.evaluation.protocol import aggregate_seeds, intervals_overlap, rate_summary, seed_score, wilson_interval
from vggtdp.evaluation.rollout import make_vector_env, run_episodes
from vggtdp.policies.diffusion import DiffusionPolicy
from vggtdp.methods.state.modeling import LowDimEncoder
from vggtdp.methods.vggt_dp.modeling import VGGTDPEncoder


def _policy(encoder, n_action_steps=4, **arrays):
    policy = DiffusionPolicy(encoder, horizon=8, n_obs_steps=2, n_action_steps=n_action_steps, down_dims=(16, 32),
                             diffusion_step_embed_dim=16)
    policy.fit_normalizer({"action": torch.rand(50, 4) * 2 - 1, "proprio": torch.randn(50, 10),
                           "gripper": torch.rand(50, 1), **arrays})
    return policy


class SucceedsAtStep(gym.Env):
    """Reports success at a fixed step, whatever the actions: it tests the loop, not a policy."""

    def __init__(self, success_at: dict[int, int], max_steps: int = 20):
        self.success_at, self.max_steps = success_at, max_steps
        self.observation_space = gym.spaces.Dict({
            "proprio": gym.spaces.Box(-1, 1, (10,), np.float32), "gripper": gym.spaces.Box(0, 1, (1,), np.float32),
            "rgb": gym.spaces.Box(0, 255, (1, 28, 28, 3), np.uint8)})
        self.action_space = gym.spaces.Box(-1, 1, (4,), np.float32)

    def _obs(self):
        return {"proprio": np.full(10, self.t / 10, np.float32), "gripper": np.zeros(1, np.float32),
                "rgb": np.zeros((1, 28, 28, 3), np.uint8)}

    def reset(self, *, seed=None, options=None):
        self.t, self.seed_now = 0, seed
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        success = self.t == self.success_at.get(self.seed_now, -1)
        return self._obs(), 0.0, success, self.t >= self.max_steps, {"success": success}


def test_success_reached_mid_chunk_is_counted_at_that_step():
    vec = gym.vector.SyncVectorEnv([lambda: SucceedsAtStep({1: 3, 2: 6, 3: 0})] * 2,
                                   autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    policy = _policy(LowDimEncoder.of(n_obs_steps=2))
    summary = run_episodes(policy, ("proprio", "gripper"), vec, seeds=[1, 2, 3])
    by_seed = {e.seed: e for e in summary.episodes}
    assert by_seed[1].success and by_seed[1].success_step == 3 and by_seed[1].length == 3  # inside chunk 1 of 4
    assert by_seed[2].success and by_seed[2].success_step == 6  # inside the second chunk
    assert not by_seed[3].success and by_seed[3].length == 20  # never succeeds: runs to max_steps
    assert summary.success_rate == 2 / 3 and summary.env_steps == 3 + 6 + 20


def test_replanning_more_often_calls_the_policy_more_often_with_the_same_weights():
    vec = gym.vector.SyncVectorEnv([lambda: SucceedsAtStep({})] * 2, autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    policy = _policy(LowDimEncoder.of(n_obs_steps=2), n_action_steps=4)
    weights = {k: v.clone() for k, v in policy.state_dict().items()}
    calls = {}
    for every in (4, 2, 1):
        calls[every] = run_episodes(policy.replan_every(every), ("proprio", "gripper"), vec, seeds=[1, 2]).policy_calls
    assert calls == {4: 20 // 4, 2: 20 // 2, 1: 20}  # 20-step episodes, both envs in one batched call
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in weights.items())
    with pytest.raises(ValueError, match=r"n_action_steps 8 must be in \[1, horizon - n_obs_steps \+ 1 = 7\]"):
        policy.replan_every(8)


def test_a_short_real_rollout_through_the_eval_code_path():
    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    obs_encoder = VGGTDPEncoder.of(token_dim=encoder.token_dim, n_views=2, n_obs_steps=2,
                                n_patch_tokens=encoder.num_tokens - 1, width=16, layers=1, heads=2,
                                condition_dim=8, proprio_dim=8)
    # the training tokens the default centred tokens are fitted on
    policy = _policy(obs_encoder, tokens=torch.randn(50, 2, encoder.num_tokens, encoder.token_dim))
    vec = make_vector_env("reach-v3", EnvConfig(image_size=28), ["corner2", "topview"], n_envs=2, max_steps=10)
    try:
        paths = {False: [], True: []}
        runs = {every: run_episodes(policy, ("tokens", "proprio", "gripper"), vec, seeds=[100, 101, 102],
                                    encoder=encoder, render_every_step=every,
                                    on_step=lambda env, obs, every=every: paths[every].append((env, obs["proprio"])))
                for every in (False, True)}
    finally:
        vec.close()
    summary = runs[False]
    # rendering only the frames the queries read changes nothing: the arm moves exactly as when every
    # frame is rendered (its moves come from actions, which come from the encoded frames)
    assert runs[True].episodes == summary.episodes and runs[True].frames_encoded == summary.frames_encoded
    assert len(paths[False]) == len(paths[True])
    for (env_a, a), (env_b, b) in zip(paths[False], paths[True]):
        assert env_a == env_b and np.array_equal(a, b)
    assert [e.seed for e in summary.episodes] == [100, 101, 102]
    assert all(e.length == 10 or e.success for e in summary.episodes)
    assert summary.env_steps == sum(e.length for e in summary.episodes)
    # FTR: only the 2 frames before each replanning are encoded, each once (chunks of 4 actions)
    assert summary.frames_encoded <= summary.policy_calls * 2 * 2
    assert summary.frames_encoded < summary.env_steps


def test_protocol_scores_the_top_k_per_seed_then_averages_seeds():
    first = seed_score({10: 0.2, 20: 0.6, 30: 0.4, 40: 0.5}, top_k=2, n_episodes=10)
    assert first["top_k_mean"] == 0.55 and first["best_epochs"] == [20, 40] and first["last"] == 0.5
    assert (first["top_k_successes"], first["top_k_episodes"]) == (11, 20)
    second = seed_score({10: 0.1, 20: 0.3}, top_k=5, n_episodes=10)  # fewer evaluations than k: all of them
    assert second["k"] == 2 and abs(second["top_k_mean"] - 0.2) < 1e-9
    total = aggregate_seeds({0: first, 1: second})
    assert abs(total["success_mean"] - 0.375) < 1e-9 and abs(total["success_std"] - 0.175) < 1e-9
    assert (total["successes"], total["episodes"]) == (15, 40)
    assert total["ci95"] == wilson_interval(15, 40)


def test_wilson_interval_matches_the_textbook_values_and_stays_inside_0_1():
    low, high = wilson_interval(7, 20)  # 35 %: about 18-57 % (REFERENCE.md)
    assert abs(low - 0.1812) < 1e-3 and abs(high - 0.5671) < 1e-3
    assert wilson_interval(0, 20)[0] == 0.0 and 0.15 < wilson_interval(0, 20)[1] < 0.17
    assert wilson_interval(20, 20)[1] == 1.0 and 0.83 < wilson_interval(20, 20)[0] < 0.85
    assert wilson_interval(50, 100)[1] - wilson_interval(50, 100)[0] < wilson_interval(10, 20)[1] - wilson_interval(10, 20)[0]
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_rates_are_told_apart_only_when_their_intervals_do_not_overlap():
    assert intervals_overlap(rate_summary(7, 20)["ci95"], rate_summary(2, 20)["ci95"])  # 35 % vs 10 %: noise
    assert not intervals_overlap(rate_summary(18, 20)["ci95"], rate_summary(3, 20)["ci95"])


def test_a_policy_is_refused_tokens_of_another_encoder_than_it_was_trained_on(tmp_path):
    from vggtdp.data.token_store import TokenStoreError
    from vggtdp.evaluation.evaluate import require_same_encoder
    from vggtdp.policies.diffusion import load_policy, save_policy

    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    other = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32", layer=0)
    policy = _policy(LowDimEncoder.of(n_obs_steps=2, state_dim=10, feature_dim=8, keys=("proprio",)))
    policy.provenance = {"data": {"tokens": encoder.fingerprint_hash()}}
    save_policy(policy, tmp_path / "policy.pt")
    saved = load_policy(tmp_path / "policy.pt")
    require_same_encoder(saved, encoder, tmp_path / "policy.pt")  # its own encoder: accepted
    with pytest.raises(TokenStoreError, match=rf"trained on tokens of encoder {encoder.fingerprint_hash()}, but "
                                              rf"the params' encoder is {other.fingerprint_hash()}"):
        require_same_encoder(saved, other, tmp_path / "policy.pt")


def test_a_damaged_policy_file_is_named_with_the_fix(tmp_path):
    from vggtdp.policies.diffusion import load_policy, save_policy

    path = tmp_path / "policy.pt"
    save_policy(_policy(LowDimEncoder.of(n_obs_steps=2, state_dim=10, feature_dim=8, keys=("proprio",))), path)
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(ValueError, match=rf"policy file {path} is damaged .*delete it and rerun its train stage"):
        load_policy(path)


def test_episodes_carry_their_phases_and_recorded_ones_come_back_as_videos(tmp_path):
    from vggtdp.evaluation.evaluate import phase_table, write_videos

    policy = _policy(LowDimEncoder.of(n_obs_steps=2))
    vec = make_vector_env("pick-out-of-hole-v3", EnvConfig(image_size=28), ["corner2", "topview"], n_envs=2,
                          max_steps=12)
    try:
        summary = run_episodes(policy, ("proprio", "gripper"), vec, seeds=[100, 101, 102], record={101})
    finally:
        vec.close()
    for episode in summary.episodes:
        assert set(episode.phases) == {"near_object", "grasp_success", "object_moved_m", "min_obj_to_target_m",
                                       "final_obj_to_target_m"}
        assert episode.phases["min_obj_to_target_m"] <= episode.phases["final_obj_to_target_m"]
    assert list(summary.videos) == [101]
    assert summary.videos[101].shape == (summary.episodes[1].length + 1, 28, 2 * 28, 3)  # both views side by side
    table = phase_table(summary.episodes)
    assert table["all"]["episodes"] == 3 and table["failures"]["episodes"] == 3 - sum(e.success for e in summary.episodes)
    assert "final_to_goal_cm" in table["all"]
    (path,) = write_videos(summary, tmp_path, "epoch_00001")
    assert path.name.startswith("epoch_00001_seed101_") and path.stat().st_size > 0
