"""The paper's protocol as params: each snapshot on its own fresh episodes (eval.fresh_seeds), the top-k of K
snapshots, and a lookup's identical snapshots rolled out once."""

import pytest

from tests.training.test_trainer import SMALL, _params
from vggtdp import methods
from vggtdp.config import ConfigError
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.evaluation import evaluate
from vggtdp.evaluation.protocol import seed_score
from vggtdp.evaluation.rollout import EpisodeResult, RolloutSummary
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import train_policy

LOOKUP = {"vinn_state": {"k": 1, "distance": "euclidean", "temperature": 1.0}}


def _protocol_params(**eval_keys):
    return _params({**SMALL, "methods": {**SMALL["methods"], **LOOKUP},
                    "pipeline": {"token_methods": [], "demo_methods": ["vinn_state"]},
                    "viewpoint": {"task": "reach-v3", "method": "vinn_state"},
                    "eval": {"n_episodes": 3, "demo_episodes": 0, "check_episodes": 4, "video_episodes": 0,
                             "diagnostics": False, **eval_keys}})


def test_fresh_seeds_differ_between_snapshots_and_repeat_on_a_rerun():
    cfg = _protocol_params(snapshots=15, fresh_seeds=True).eval
    draws = [cfg.snapshot_seeds(j) for j in range(15)]
    assert all(len(d) == 3 for d in draws)
    assert len({s for d in draws for s in d}) == 15 * 3  # no seed twice
    assert draws == [_protocol_params(snapshots=15, fresh_seeds=True).eval.snapshot_seeds(j) for j in range(15)]
    assert list(cfg.protocol_seeds) == sorted(s for d in draws for s in d)
    same = _protocol_params(snapshots=15).eval
    assert all(same.snapshot_seeds(j) == same.snapshot_seeds(0) for j in range(15))


def test_fresh_seeds_are_refused_where_their_count_is_unknown_or_they_reach_the_check_seeds():
    with pytest.raises(ConfigError, match="eval.fresh_seeds"):
        _protocol_params(snapshots=None, fresh_seeds=True)
    with pytest.raises(ConfigError, match="eval.check_seed"):
        _protocol_params(snapshots=15, fresh_seeds=True, seed=1000, check_seed=1030)


def test_the_top_5_of_15_snapshots_is_the_mean_of_the_five_best():
    rates = {200 * (j + 1): r for j, r in enumerate([.1, .3, .2, .5, .0, .45, .3, .1, .6, .2, .25, .4, .05, .35, .3])}
    score = seed_score(rates, top_k=5, n_episodes=20)
    assert score["best_epochs"] == [1800, 800, 1200, 2400, 2800]
    assert score["top_k_mean"] == pytest.approx((.6 + .5 + .45 + .4 + .35) / 5)
    assert score["top_k_episodes"] == 100 and score["top_k_successes"] == 46


class RecordingEvaluator:
    """Evaluator's interface without MetaWorld: every rollout's seeds recorded, seed s succeeding if s is odd."""
    calls: list = []

    def __init__(self, params, method, task, tokens_path=None, **_):
        self.method, self.encoder = methods.get(method), None

    def evaluate(self, checkpoint, seeds, record=frozenset()):
        RecordingEvaluator.calls.append((checkpoint.name, list(seeds)))
        episodes = [EpisodeResult(s, bool(s % 2), None, 10) for s in seeds]
        return RolloutSummary(episodes, sum(e.success for e in episodes) / len(seeds), 10 * len(seeds), 1.0, 10.0,
                              1, 0)

    def load(self, checkpoint):
        return evaluate.load_policy(checkpoint)

    def close(self):
        pass


@pytest.mark.parametrize("fresh", [False, True])
def test_each_snapshot_is_rolled_out_on_its_seeds_and_a_lookups_equal_snapshots_once(
        fresh, synthetic_task, tmp_path, monkeypatch):
    demos, _ = synthetic_task
    params = _protocol_params(snapshots=3, top_k=2, fresh_seeds=fresh)
    data = WindowDataset(open_demo_store(demos), methods.get("vinn_state").obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps)
    train_policy(build_policy("vinn_state", params, data), data, params.train, tmp_path / "seed_0",
                 data_identity={"task": "reach-v3"}, snapshot_epochs=[1, 2, 4], progress=False)
    RecordingEvaluator.calls = []
    monkeypatch.setattr(evaluate, "Evaluator", RecordingEvaluator)
    result = evaluate.run_protocol(params, "vinn_state", "reach-v3", models=tmp_path, demos=open_demo_store(demos),
                                   tokens_path=None, probe_frames=None, videos=None, log=lambda *_: None)
    protocol = [seeds for name, seeds in RecordingEvaluator.calls if seeds[0] < params.eval.check_seed]
    if fresh:  # three snapshots, three draws of new seeds
        assert protocol == [[100000, 100001, 100002], [100003, 100004, 100005], [100006, 100007, 100008]]
        assert result["seed_ranges"]["protocol"] == [100000, 100008]
    else:  # one lookup saved three times, on the same seeds: rolled out once, scored for each snapshot
        assert protocol == [[100000, 100001, 100002]]
        assert result["per_seed"]["0"]["by_epoch"] == {"1": 1 / 3, "2": 1 / 3, "4": 1 / 3}
    assert result["fresh_seeds"] is fresh
    assert result["check_seeds"]["episodes"] == 4
