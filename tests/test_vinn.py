"""VINN, the nearest-neighbour reference: a lookup of the demo frames run by the one trainer and evaluator."""

import numpy as np
import pytest
import torch

from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.config import ConfigError
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.methods.vinn.configuration import VINNConfig
from vggtdp.methods.vinn.modeling import VINNPolicy
from vggtdp.policies.diffusion import load_policy
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import FINAL_POLICY, snapshot_path, train_policy

VINN_PARAMS = {"methods": {**SMALL["methods"], "vinn": {"k": 1, "distance": "euclidean", "temperature": 1.0},
                           "vinn_state": {"k": 1, "distance": "euclidean", "temperature": 1.0}}}


class Windows:
    """A stand-in for a WindowDataset: windows of random token frames and action chunks, in a given order."""

    def __init__(self, tokens: torch.Tensor, chunks: torch.Tensor):
        self.tokens, self.chunks = tokens, chunks

    def __len__(self):
        return len(self.tokens)

    def batch(self, indices, augment=False):
        return {"obs": {"tokens": self.tokens[indices]}, "action": self.chunks[indices]}


def _windows(n=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    # [N, To=2, V=2, 1 + 4 patches, D=6] tokens, [N, horizon=8, 4] chunks
    return Windows(torch.randn(n, 2, 2, 5, 6, generator=g), torch.randn(n, 8, 4, generator=g))


def _lookup(data, k=1, distance="euclidean"):
    policy = VINNPolicy.from_config(VINNConfig(k=k, distance=distance), SMALL_POLICY, data)
    policy.remember(data)
    return policy.eval()


class SMALL_POLICY:
    horizon, n_obs_steps, n_action_steps = 8, 2, 4


@pytest.mark.parametrize("distance", ["euclidean", "cosine"])
def test_with_k_1_a_demo_frame_gets_that_frames_own_chunk(distance):
    data = _windows()
    policy = _lookup(data, k=1, distance=distance)
    out = policy.predict_action({"tokens": data.tokens})
    torch.testing.assert_close(out["action_pred"], data.chunks)
    torch.testing.assert_close(out["action"], data.chunks[:, 1:5])  # executed from the current frame on


def test_the_lookup_does_not_depend_on_the_order_of_the_demos():
    data = _windows()
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(1))
    shuffled = Windows(data.tokens[order], data.chunks[order])
    queries = {"tokens": _windows(n=10, seed=2).tokens}
    torch.testing.assert_close(_lookup(data, k=5).predict_action(queries)["action_pred"],
                               _lookup(shuffled, k=5).predict_action(queries)["action_pred"])


def test_the_chunk_is_the_softmax_weighted_mean_of_the_k_nearest():
    data = _windows()
    policy = _lookup(data, k=3)
    query = _windows(n=1, seed=3).tokens
    features = (query[:, 1, :, 1:].mean(2).flatten(1) - policy.feature_mean) / policy.feature_scale
    distance = torch.cdist(features, policy.features)[0]
    nearest = distance.argsort()[:3]
    weights = torch.softmax(-distance[nearest], 0)
    expected = (weights[:, None, None] * data.chunks[nearest]).sum(0)
    torch.testing.assert_close(policy.predict_action({"tokens": query})["action_pred"][0], expected)


def test_bad_lookup_params_are_named():
    with pytest.raises(ConfigError, match="methods.vinn.k"):
        _params({**SMALL, "methods": {"vinn": {"k": 0, "distance": "euclidean", "temperature": 1.0}}})
    with pytest.raises(ConfigError, match="methods.vinn_state.distance"):
        _params({**SMALL, "methods": {"vinn_state": {"k": 3, "distance": "manhattan", "temperature": 1.0}}})


def test_vinn_trains_as_any_method_and_its_snapshots_are_the_one_lookup(synthetic_task, tmp_path):
    demos, tokens = synthetic_task
    params = _params({**SMALL, **VINN_PARAMS})
    data = WindowDataset(open_demo_store(demos), methods.get("vinn").obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps,
                         tokens_path=tokens)
    policy = build_policy("vinn", params, data)
    assert isinstance(policy, VINNPolicy) and policy.parameter_counts()["total"] == 0
    result = train_policy(policy, data, params.train, tmp_path, data_identity={"task": "reach-v3"},
                          snapshot_epochs=[2, 4], progress=False)
    assert result.steps == 0
    loaded = load_policy(tmp_path / FINAL_POLICY)
    assert loaded.method == "vinn" and loaded.parameter_counts()["remembered_frames"] == len(data)
    for epoch in (2, 4):
        torch.testing.assert_close(load_policy(snapshot_path(tmp_path, epoch)).features, loaded.features)
    # a demo window's own current frame gives back its chunk (k = 1)
    batch = data.batch(torch.arange(len(data)))
    torch.testing.assert_close(loaded.predict_action(batch["obs"])["action_pred"], batch["action"].float())


def test_vinn_on_the_state_runs_in_metaworld_through_the_evaluator(synthetic_task, tmp_path):
    from vggtdp.evaluation.evaluate import Evaluator

    demos, _ = synthetic_task
    params = _params({**SMALL, **VINN_PARAMS, "pipeline": {"token_methods": [], "demo_methods": ["vinn_state"]},
                      "viewpoint": {"task": "reach-v3", "method": "vinn_state"},
                      "env": {"cameras": ["corner2"], "image_size": 28},
                      "eval": {"n_envs": 2, "max_steps": 10, "demo_episodes": 1, "check_episodes": 0}})
    data = WindowDataset(open_demo_store(demos), methods.get("vinn_state").obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps)
    train_policy(build_policy("vinn_state", params, data), data, params.train, tmp_path,
                 data_identity={"task": "reach-v3"}, progress=False)
    evaluator = Evaluator(params, "vinn_state", "reach-v3")
    try:
        summary = evaluator.evaluate(tmp_path / FINAL_POLICY, [100000, 100001])
    finally:
        evaluator.close()
    assert [e.seed for e in summary.episodes] == [100000, 100001] and summary.env_steps > 0
    assert np.isfinite(summary.success_rate)
