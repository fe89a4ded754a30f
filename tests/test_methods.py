"""A method is one folder (tests/toy_method/ here, laid out as vggtdp/methods/<name>/ is): a toy one trains
with the one trainer and is evaluated in MetaWorld by the one evaluator, with nothing else to edit."""

import importlib
import sys

import pytest

from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import FINAL_POLICY, train_policy


@pytest.fixture
def toy_method():
    for module in ("tests.toy_method.configuration", "tests.toy_method.modeling"):
        sys.modules.pop(module, None)  # a fresh import registers it, as a folder in vggtdp/methods is found
    importlib.import_module("tests.toy_method.configuration")
    yield "gripper_only"
    methods.unregister("gripper_only")


def test_a_new_method_is_one_folder_plus_its_params_entry(toy_method, synthetic_task, tmp_path):
    from vggtdp.evaluation.evaluate import Evaluator

    demos, _ = synthetic_task
    params = _params({**SMALL, "methods": {toy_method: {"feature_dim": 8}},
                      "pipeline": {"token_methods": [], "demo_methods": [toy_method]},
                      "viewpoint": {"task": "reach-v3", "method": toy_method},
                      "env": {"cameras": ["corner2"], "image_size": 28},
                      "eval": {"n_envs": 2, "max_steps": 10, "demo_episodes": 1, "check_episodes": 0},
                      "train": {**SMALL["train"], "epochs": 1}})
    assert params.method(toy_method).feature_dim == 8
    method = methods.get(toy_method)
    data = WindowDataset(open_demo_store(demos), method.obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps)
    policy = build_policy(toy_method, params, data)
    assert type(policy.obs_encoder).__module__ == "tests.toy_method.modeling"
    train_policy(policy, data, params.train, tmp_path, data_identity={}, progress=False)
    evaluator = Evaluator(params, toy_method, "reach-v3")
    try:
        summary = evaluator.evaluate(tmp_path / FINAL_POLICY, [100000, 100001])
    finally:
        evaluator.close()
    assert [e.seed for e in summary.episodes] == [100000, 100001] and summary.env_steps > 0


def test_a_method_in_the_wrong_stage_family_is_named(toy_method):
    from vggtdp.config import ConfigError

    with pytest.raises(ConfigError, match=r"`pipeline.token_methods` = 'gripper_only'.*does not read the token store: "
                                          r"list it under pipeline.demo_methods"):
        _params({**SMALL, "methods": {toy_method: {"feature_dim": 8}}, "pipeline": {"token_methods": [toy_method], "demo_methods": []},
                 "viewpoint": {"task": "reach-v3", "method": toy_method}})


def test_a_method_configured_but_in_no_stage_family_does_not_run(toy_method):
    params = _params({**SMALL, "methods": {toy_method: {"feature_dim": 8}, "state": {}},
                      "pipeline": {"token_methods": [], "demo_methods": ["state"]},
                      "viewpoint": {"task": "reach-v3", "method": "state"}})
    assert params.run_methods == ["state"] and params.method(toy_method).feature_dim == 8
