"""VGGT-DP's goal estimator (methods.vggt_dp.goal_estimator): a ridge from frozen tokens to the goal's position (and,
with estimate_object, the object's), fitted on the goal_frames stage's frames of new episodes (or on the demos, the
control), fixed, in the condition."""

import zarr
import numpy as np
import pytest
import torch

import vggtdp.envs  # noqa: F401
from tests.conftest import TINY_AGGREGATOR
from tests.test_keypoints import CAMERAS, SIZE, reach  # noqa: F401  (the module's demo and token stores)
from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.checks import ConfigError
from vggtdp.config import EnvConfig
from vggtdp.data.goal_frames import GoalFramesError, load_goal_frames, write_goal_frames
from vggtdp.data.labels import GOAL, OBJECT
from vggtdp.data.sequence import WindowDataset
from vggtdp.encoders.tokens import build_frozen_encoder
from vggtdp.evaluation.first_frames import moving_frames
from vggtdp.evaluation.policy_checks import goal_estimate_errors
from vggtdp.evaluation.probes import encode_frames
from vggtdp.methods.vggt_dp.modeling import GoalEstimator, VGGTDPEncoder, goal_features
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import train_policy

ENV = EnvConfig(cameras=CAMERAS, image_size=SIZE)


def _encoder():
    return build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")


@pytest.mark.parametrize("overlap", [{"demos": {"seed": 2_999_990}}, {"eval": {"seed": 3_000_001}},
                                     {"eval": {"check_seed": 2_999_999}}, {"diagnose": {"seed": 3_000_003}}])
def test_goal_frame_seeds_must_differ_from_demo_evaluation_and_diagnose_seeds(overlap):
    with pytest.raises(ConfigError, match="goal_frames.seed"):
        _params({**SMALL, "goal_frames": {"episodes": 8, "seed": 3_000_000}, **overlap})


def test_a_frames_estimator_without_goal_frames_is_refused_by_name():
    frames = {**SMALL, "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "goal_estimator": "frames"}}}
    with pytest.raises(ConfigError, match="goal_frames.episodes"):
        _params({**frames, "goal_frames": {"episodes": 0}})
    with pytest.raises(ConfigError, match="methods.vggt_dp.goal_estimator"):
        _params({**SMALL, "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "goal_estimator": "pixels"}}})
    with pytest.raises(ConfigError, match="goal_frames.random_steps"):
        _params({**SMALL, "goal_frames": {"frames_per_episode": 60, "random_steps": 10}})  # 600 steps > 500


def test_an_evaluation_longer_than_metaworlds_episode_is_refused():
    with pytest.raises(ConfigError, match="eval.max_steps"):
        _params({**SMALL, "eval": {"max_steps": 501}})


@pytest.fixture(scope="module")
def frames():
    return moving_frames("reach-v3", ENV, [3_000_000, 3_000_001], CAMERAS, frames_per_episode=3, random_steps=5,
                         progress=False)


def test_goal_frames_move_the_arm_under_one_goal_per_episode_and_repeat_on_a_rerun(frames):
    assert frames["rgb"].shape == (6, 2, SIZE, SIZE, 3) and frames["episode"].tolist() == [0, 0, 0, 1, 1, 1]
    hand, goal = frames["state"][:, :3], frames["state"][:, GOAL]
    assert np.linalg.norm(hand[1] - hand[0]) > 1e-3 and np.linalg.norm(hand[2] - hand[1]) > 1e-3  # the arm moved
    assert np.allclose(goal[:3], goal[0]) and np.allclose(goal[3:], goal[3])  # one goal per episode ...
    assert np.linalg.norm(goal[0] - goal[3]) > 1e-3  # ... drawn anew for the next
    again = moving_frames("reach-v3", ENV, [3_000_000], CAMERAS, frames_per_episode=3, random_steps=5, progress=False)
    np.testing.assert_array_equal(again["rgb"], frames["rgb"][:3])


def test_the_estimator_recovers_a_goal_the_tokens_carry_and_has_nothing_to_train():
    torch.manual_seed(0)
    n, views, patches, dim = 240, 2, 4, 8
    goals = torch.rand(n, 3) * 0.2
    tokens = torch.randn(n, views, 1 + patches, dim) * 0.02
    tokens[:, 0, 0, :3] += goals * 10  # the camera token of view 0 holds the goal, linearly
    estimator = GoalEstimator(goal_features(tokens[:1]).shape[-1])
    estimator.fit(tokens.half(), goals)
    error = (estimator.metres(estimator(tokens.half())) - goals).norm(dim=1)
    assert error.median() < 0.01 < goals.std(0).norm()  # under a centimetre, where the goals spread by 10
    assert float(estimator.validation_error_m) < 0.01
    assert list(estimator.parameters()) == []  # buffers only: the policy's loss cannot move it


def test_with_the_object_the_estimator_recovers_both_positions_and_records_each_ones_error():
    torch.manual_seed(0)
    n, views, patches, dim = 240, 2, 4, 8
    labels = torch.rand(n, 6) * 0.2  # goal, then object
    tokens = torch.randn(n, views, 1 + patches, dim) * 0.02
    tokens[:, 0, 0, :6] += labels * 10  # the camera token of view 0 holds both, linearly
    estimator = GoalEstimator(goal_features(tokens[:1]).shape[-1], n_outputs=6)
    estimator.fit(tokens.half(), labels)
    estimate = estimator.metres(estimator(tokens.half()))
    assert estimate.shape == (n, 6)
    for columns in (slice(0, 3), slice(3, 6)):
        assert (estimate[:, columns] - labels[:, columns]).norm(dim=1).median() < 0.01
    assert float(estimator.validation_error_m) < 0.01 and float(estimator.object_validation_error_m) < 0.01
    assert "object_validation_error_m" not in GoalEstimator(4).state_dict()  # the goal alone: as before


def test_the_object_estimate_needs_a_goal_estimator():
    with pytest.raises(ConfigError, match="estimate_object.*needs methods.vggt_dp.goal_estimator"):
        methods.get("vggt_dp").config(estimate_object=True)


def test_goal_frames_are_refused_for_another_task_another_encoder_or_when_empty(tmp_path):
    path = tmp_path / "reach-v3.npz"
    tokens, states = np.zeros((2, 1, 5, 4), np.float16), np.zeros((2, 39))
    write_goal_frames(path, tokens=tokens, states=states, episode=np.zeros(2), seeds=[7], task="reach-v3",
                      fingerprint_hash="abc")
    assert load_goal_frames(path, task="reach-v3", fingerprint_hash="abc")["seeds"].tolist() == [7]
    with pytest.raises(GoalFramesError, match="holds goal frames of reach-v3"):
        load_goal_frames(path, task="stick-pull-v3", fingerprint_hash="abc")
    with pytest.raises(GoalFramesError, match="goal_frames@reach-v3"):
        load_goal_frames(path, task="reach-v3", fingerprint_hash="other")
    write_goal_frames(path, tokens=tokens[:0], states=states[:0], episode=np.zeros(0), seeds=[], task="reach-v3",
                      fingerprint_hash="abc")
    with pytest.raises(GoalFramesError, match="goal_frames.episodes > 0"):
        load_goal_frames(path, task="reach-v3", fingerprint_hash="abc")
    import numpy  # a file of older code, without the object's label, is named with its fix

    with open(path, "wb") as f:
        numpy.savez(f, tokens=tokens, goal=np.zeros((2, 3)), episode=np.zeros(2), seeds=[7], task="reach-v3",
                    fingerprint_hash="abc")
    with pytest.raises(GoalFramesError, match="before goal frames held the object's position: rerun"):
        load_goal_frames(path, task="reach-v3", fingerprint_hash="abc")


def _policy(reach, estimator, **options):  # noqa: F811
    store, tokens = reach
    params = _params({**SMALL, "env": {"cameras": CAMERAS, "image_size": SIZE},
                      "methods": {"vggt_dp": {**SMALL["methods"]["vggt_dp"], "goal_estimator": estimator, **options}},
                      "goal_frames": {"episodes": 2}, "pipeline": {"token_methods": ["vggt_dp"], "demo_methods": []},
                      "train": {**SMALL["train"], "epochs": 2}})
    spec, p = methods.get("vggt_dp"), params.policy
    data = WindowDataset(store, spec.keys(params.method("vggt_dp"), training=True), horizon=p.horizon,
                         n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps, tokens_path=tokens, cameras=CAMERAS)
    return params, spec, data


def test_vggt_dp_fits_its_estimator_on_the_goal_frames_keeps_it_fixed_and_acts_without_them(
        reach, frames, tmp_path):  # noqa: F811
    params, spec, data = _policy(reach, "frames")
    assert spec.reads_goal_frames(params.method("vggt_dp")) and "goal" not in spec.keys(params.method("vggt_dp"), training=True)
    encoder = _encoder()
    fingerprint = zarr.open_group(reach[1], mode="r").attrs["fingerprint_hash"]
    assert fingerprint == encoder.fingerprint_hash()
    write_goal_frames(tmp_path / "reach-v3.npz", tokens=encode_frames(encoder, frames["rgb"]), states=frames["state"],
                      episode=frames["episode"], seeds=[3_000_000, 3_000_001], task="reach-v3",
                      fingerprint_hash=fingerprint)
    goal_frames = load_goal_frames(tmp_path / "reach-v3.npz", task="reach-v3", fingerprint_hash=fingerprint)
    # the estimator's frames come from episodes no demo was recorded on
    assert not set(goal_frames["seeds"].tolist()) & set(reach[0]["meta/episode_seeds"][:].tolist())
    data.fit_arrays |= {"goal_frame_tokens": torch.from_numpy(goal_frames["tokens"]),
                        "goal_frame_goals": torch.from_numpy(goal_frames["goal"])}
    policy = build_policy("vggt_dp", params, data)
    goal = policy.obs_encoder.goal
    assert policy.obs_encoder.output_dim == params.policy.n_obs_steps * (16 + 16 + 3)
    train_policy(policy, data, params.train, tmp_path / "seed_0", data_identity={}, progress=False)
    torch.testing.assert_close(goal.goal_mean, torch.from_numpy(frames["state"][:, GOAL]).float().mean(0))
    fitted = goal.weight.clone()
    train_policy(policy, data, params.train, tmp_path / "again", data_identity={}, progress=False)
    assert torch.equal(goal.weight, fitted)  # refitted on the same frames, never trained
    policy.eval()
    batch = data.batch(torch.arange(3))["obs"]
    actions = policy.predict_action({k: batch[k] for k in spec.keys(params.method("vggt_dp"))})["action"]
    assert actions.shape[0] == 3 and torch.isfinite(actions).all()
    error = goal_estimate_errors(policy, encoder, "reach-v3", params.env, CAMERAS, [300000, 300001])
    assert error["frames"] == 2 and np.isfinite(error["median_cm"]) and np.isfinite(error["validation_cm"])


def test_the_object_estimate_joins_the_condition_fitted_on_the_goal_frames_objects(reach, frames, tmp_path):  # noqa: F811
    params, spec, data = _policy(reach, "frames", estimate_object=True, token_condition=False)
    encoder = _encoder()
    fingerprint = zarr.open_group(reach[1], mode="r").attrs["fingerprint_hash"]
    write_goal_frames(tmp_path / "reach-v3.npz", tokens=encode_frames(encoder, frames["rgb"]), states=frames["state"],
                      episode=frames["episode"], seeds=[3_000_000, 3_000_001], task="reach-v3",
                      fingerprint_hash=fingerprint)
    goal_frames = load_goal_frames(tmp_path / "reach-v3.npz", task="reach-v3", fingerprint_hash=fingerprint)
    np.testing.assert_array_equal(goal_frames["object"], frames["state"][:, OBJECT].astype(np.float32))
    data.fit_arrays |= {"goal_frame_tokens": torch.from_numpy(goal_frames["tokens"]),
                        "goal_frame_goals": torch.from_numpy(goal_frames["goal"]),
                        "goal_frame_objects": torch.from_numpy(goal_frames["object"])}
    policy = build_policy("vggt_dp", params, data)
    assert policy.obs_encoder.output_dim == params.policy.n_obs_steps * (6 + 16)  # goal and object, the state feature
    train_policy(policy, data, params.train, tmp_path / "seed_0", data_identity={}, progress=False)
    goal = policy.obs_encoder.goal
    labels = np.concatenate([frames["state"][:, GOAL], frames["state"][:, OBJECT]], axis=1)
    torch.testing.assert_close(goal.goal_mean, torch.from_numpy(labels).float().mean(0))
    error = goal_estimate_errors(policy, encoder, "reach-v3", params.env, CAMERAS, [300000, 300001])
    assert error["frames"] == error["object"]["frames"] == 2 and np.isfinite(error["object"]["median_cm"])


def test_the_demos_estimator_fits_on_the_demos_own_goals(reach):  # noqa: F811
    params, spec, data = _policy(reach, "demos")
    config = params.method("vggt_dp")
    assert "goal" in spec.keys(config, training=True) and "goal" not in spec.keys(config)  # a label, not an input
    assert not spec.reads_goal_frames(config)
    policy = build_policy("vggt_dp", params, data)
    policy.fit_normalizer(data.normalizer_arrays())
    goal = policy.obs_encoder.goal
    demo_goals = data.arrays["goal"]
    torch.testing.assert_close(demo_goals, torch.from_numpy(reach[0]["data/state"][:, GOAL]))
    torch.testing.assert_close(goal.goal_mean, demo_goals.float().mean(0))
    estimate = goal.metres(goal(data.arrays["tokens"]))
    assert (estimate - demo_goals).norm(dim=1).median() < demo_goals.std(0).norm()
    with_object, _, _ = _policy(reach, "demos", estimate_object=True)
    assert "object" in spec.keys(with_object.method("vggt_dp"), training=True)


def test_without_the_token_condition_the_policy_sees_the_views_only_through_the_goal_estimate(reach, tmp_path):  # noqa: F811
    with pytest.raises(ConfigError, match="token_condition"):  # nothing would see a view
        methods.get("vggt_dp").config(token_condition=False)
    params, spec, data = _policy(reach, "demos", token_condition=False)
    policy = build_policy("vggt_dp", params, data)
    encoder = policy.obs_encoder
    assert not hasattr(encoder, "transformer") and not hasattr(encoder, "proprio_decoder")
    assert encoder.output_dim == params.policy.n_obs_steps * (3 + 16)  # the estimate and the state feature
    result = train_policy(policy, data, params.train, tmp_path, data_identity={}, progress=False)
    assert result.final_losses["proprio"] == 0  # no C_t: nothing to reconstruct the proprioception from
    policy.eval()
    obs = policy._prepare_obs({k: v for k, v in data.batch(torch.arange(3))["obs"].items()
                               if k in spec.keys(params.method("vggt_dp"))})
    with torch.no_grad():
        condition = encoder.encode(obs, with_aux=False)[0].view(3, params.policy.n_obs_steps, -1)
        estimate = encoder.goal(obs["tokens"])
    torch.testing.assert_close(condition[..., :3], estimate)
    torch.testing.assert_close(condition[..., 3:], encoder.proprio_mlp(
        torch.cat([obs["proprio"], obs["gripper"]], dim=-1)))


def test_without_a_goal_estimator_vggt_dp_is_the_papers_encoder():
    shapes = dict(token_dim=16, n_views=2, n_obs_steps=2, n_patch_tokens=4)
    torch.manual_seed(0)
    paper = VGGTDPEncoder.of(**shapes, width=32, heads=2)
    torch.manual_seed(0)
    off = VGGTDPEncoder.of(**shapes, width=32, heads=2, goal_estimator="none")
    assert off.goal is None and off.output_dim == paper.output_dim and off.fit_keys == ("tokens",)
    for key, value in paper.state_dict().items():
        assert torch.equal(off.state_dict()[key], value), key
    assert off.state_dict().keys() == paper.state_dict().keys()
