"""A killed evaluation resumes from the rollouts it finished: each is kept in the rollout cache under a key of
everything it depends on, read back equal, and dropped once the stage's outputs are written."""

import os
import subprocess
import sys

import numpy as np
import pytest

from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.evaluation import evaluate
from vggtdp.evaluation.rollout import EpisodeResult, RolloutSummary
from vggtdp.evaluation.rollout_cache import RolloutCache
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import FINAL_POLICY, train_policy


def _summary(seeds=(5, 6)) -> RolloutSummary:
    episodes = [EpisodeResult(s, s == 5, 7 if s == 5 else None, 10, {"near_object": 1.0, "object_moved_m": 0.1 / 3})
                for s in seeds]
    frames = np.random.default_rng(0).integers(0, 255, (3, 4, 8, 3), dtype=np.uint8)
    return RolloutSummary(episodes, 0.5, 20, 1.25, 16.0, 4, 8, videos={5: frames})


def test_a_kept_rollout_reads_back_equal_and_clear_drops_it(tmp_path):
    cache = RolloutCache(tmp_path)
    key = cache.key({"task": "reach-v3"}, "weights", [5, 6], {5})
    assert cache.get(key) is None
    cache.put(key, _summary())
    kept = RolloutCache(tmp_path).get(key)
    assert kept.episodes == _summary().episodes and kept.success_rate == 0.5 and kept.wall_s == 1.25
    np.testing.assert_array_equal(kept.videos[5], _summary().videos[5])
    cache.clear()
    assert list(tmp_path.iterdir()) == []


def test_the_key_changes_with_every_input_of_the_rollout(tmp_path):
    cache = RolloutCache(tmp_path)
    base = ({"params": {"eval": {"max_steps": 10}}, "cameras": [0.0, None, False, False]}, "w", [1, 2], set())
    keys = {cache.key(*base),
            cache.key({"params": {"eval": {"max_steps": 11}}, "cameras": [0.0, None, False, False]}, *base[1:]),
            cache.key({"params": {"eval": {"max_steps": 10}}, "cameras": [5.0, None, False, False]}, *base[1:]),
            cache.key(base[0], "other weights", *base[2:]),
            cache.key(base[0], "w", [1, 3], set()),
            cache.key(base[0], "w", [1, 2], {1})}
    assert len(keys) == 6
    assert cache.key(*base) == RolloutCache(tmp_path).key(*base)  # and repeats


def test_a_half_written_entry_is_rolled_out_again_and_a_dead_writers_scratch_is_removed(tmp_path):
    cache = RolloutCache(tmp_path)
    key = cache.key({}, "w", [1], set())
    cache.path(key).write_bytes(b"PK\x03\x04 cut short")
    assert cache.get(key) is None
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    scratch = tmp_path / f"{key}.npz.tmp-{int(dead.stdout)}-0123abcd"
    scratch.write_bytes(b"half")
    mine = tmp_path / f"{key}.npz.tmp-{os.getpid()}-4567ef01"
    mine.write_bytes(b"being written")
    RolloutCache(tmp_path)
    assert not scratch.exists() and mine.exists()


def test_the_evaluator_reads_a_kept_rollout_instead_of_rolling_it_out(synthetic_task, tmp_path, monkeypatch):
    demos, _ = synthetic_task
    params = _params({**SMALL, "methods": {"state": {"feature_dim": 16}}, "env": {"cameras": ["corner2"], "image_size": 28},
                      "pipeline": {"token_methods": [], "demo_methods": ["state"]},
                      "viewpoint": {"task": "reach-v3", "method": "state"},
                      "eval": {"n_envs": 1, "max_steps": 10, "demo_episodes": 0, "check_episodes": 0},
                      "train": {**SMALL["train"], "epochs": 1}})
    data = WindowDataset(open_demo_store(demos), methods.get("state").obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps)
    train_policy(build_policy("state", params, data), data, params.train, tmp_path / "policy",
                 data_identity={"task": "reach-v3"}, progress=False)
    checkpoint, cache = tmp_path / "policy" / FINAL_POLICY, RolloutCache(tmp_path / "cache")
    evaluator = evaluate.Evaluator(params, "state", "reach-v3", cache=cache)
    try:
        rolled_out = evaluator.evaluate(checkpoint, [100000, 100001], record={100000})
        monkeypatch.setattr(evaluate, "run_episodes", lambda *a, **k: pytest.fail("rolled out again"))
        kept = evaluator.evaluate(checkpoint, [100000, 100001], record={100000})
    finally:
        evaluator.close()
    assert kept.episodes == rolled_out.episodes and kept.env_steps == rolled_out.env_steps > 0
    np.testing.assert_array_equal(kept.videos[100000], rolled_out.videos[100000])
    moved = evaluate.Evaluator(params, "state", "reach-v3", cache=cache, noise_degrees=5.0)
    try:  # another camera perturbation is another rollout
        with pytest.raises(pytest.fail.Exception, match="rolled out again"):
            moved.evaluate(checkpoint, [100000, 100001], record={100000})
    finally:
        moved.close()
