"""NaN or inf in what a method reads is refused before training; a non-finite loss stops training at once."""

import re

import numpy as np
import pytest
import torch

from tests.training.tiny_run import TinyPolicy, demos, rewrite, tiny_config, tiny_data, tiny_train
from vggtdp.data.demo_store import DemoStoreError, open_demo_store
from vggtdp.data.token_store import TokenStoreError, precompute_tokens
from vggtdp.training.trainer import CHECKPOINT, FINAL_POLICY, SNAPSHOTS


@pytest.mark.parametrize("obs_key, array, index, value", [
    ("point_cloud", "data/point_cloud", (23, 5, 1), np.nan),  # DP3's input, which nothing normalises
    ("state", "data/state", (7, 30), np.inf),
    ("proprio", "data/proprio", (0, 2), -np.inf),
    ("gripper", "data/gripper", (33, 0), np.nan),
    ("proprio", "data/action", (12, 3), np.nan),
])
def test_a_non_finite_demo_array_is_refused_naming_store_array_and_index(tmp_path, obs_key, array, index, value):
    path = demos(tmp_path / "reach-v3.zarr")
    rewrite(path, array, index, value)
    open_demo_store(path)  # the store's own checks pass: its chunk hashes were recorded again
    with pytest.raises(DemoStoreError, match=rf"^{re.escape(str(path))}: array {array} holds {value} at index "
                                             rf"{re.escape(str(list(index)))} \(step {index[0]}\).*delete it and "
                                             r"rerun `dvc repro demos@reach-v3`$"):
        tiny_data(path, (obs_key,))


class NaNAtFrame:
    """A token encoder (the store's writer's interface) whose tokens of one frame hold a NaN."""

    num_tokens, token_dim, weights = 3, 8, "random-seed-0"

    def __init__(self, frame):
        self.frame, self.seen = frame, 0

    def fingerprint(self):
        return {"nan": self.frame}

    def fingerprint_hash(self):
        return "nan"

    def encode_for_storage(self, frames, dtype):
        tokens = torch.zeros(len(frames), frames.shape[1], 3, 8)
        if self.seen <= self.frame < self.seen + len(frames):
            tokens[self.frame - self.seen, 0, 2, 5] = float("nan")
        self.seen += len(frames)
        return tokens.to(dtype)


def test_a_non_finite_token_is_refused_naming_store_array_and_index(tmp_path):
    path = demos(tmp_path / "demos" / "reach-v3.zarr")
    tokens = tmp_path / "tokens" / "reach-v3.zarr"
    precompute_tokens(NaNAtFrame(19), open_demo_store(path), ["corner2"], tokens, batch_size=8, progress=False)
    with pytest.raises(TokenStoreError, match=rf"^{re.escape(str(tokens))}: array tokens holds nan at index "
                                              r"\[19, 0, 2, 5\] \(step 19\).*rerun `dvc repro tokens@reach-v3`$"):
        tiny_data(path, ("tokens",), tokens_path=tokens)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_data(demos(tmp_path_factory.mktemp("demos") / "reach-v3.zarr"))


def _steps_per_epoch(data):
    return -(-len(data) // tiny_config().batch_size)


def test_a_nan_loss_stops_training_at_its_step_and_keeps_the_last_good_checkpoint(data, tmp_path):
    step = 2 * _steps_per_epoch(data) + 2  # in epoch 3, after the epoch-2 checkpoint
    with pytest.raises(FloatingPointError, match=rf"the loss is nan at step {step} \(epoch 3\); stopped, "
                                                 rf"{re.escape(str(tmp_path / CHECKPOINT))} \(epoch 2\) is the last "
                                                 r"good checkpoint"):
        tiny_train(data, tmp_path, policy=TinyPolicy(nan_at=[step]), snapshot_epochs=[2, 4])
    saved = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    assert saved["epoch"] == 2 and all(torch.isfinite(v).all() for v in saved["model"].values())
    assert not (tmp_path / FINAL_POLICY).exists()
    assert sorted(p.name for p in (tmp_path / SNAPSHOTS).iterdir()) == ["epoch_00002.pt"]


def test_a_nan_loss_before_any_checkpoint_says_none_was_written(data, tmp_path):
    with pytest.raises(FloatingPointError, match=r"the loss is nan at step 1 \(epoch 1\); stopped, no checkpoint"):
        tiny_train(data, tmp_path, policy=TinyPolicy(nan_at=[1]))
    assert not (tmp_path / CHECKPOINT).exists()


def test_weights_made_non_finite_by_a_finite_loss_are_never_saved(data, tmp_path):
    last = 4 * _steps_per_epoch(data)  # its gradients are not finite; no later step's loss shows it
    with pytest.raises(FloatingPointError, match=rf"weight net\.\w+ is non-finite after step {last} \(epoch 4\); "
                                                 r"stopped, .* \(epoch 2\) is the last good checkpoint"):
        tiny_train(data, tmp_path, policy=TinyPolicy(bad_grad_at=[last]), snapshot_epochs=[2, 4])
    assert torch.load(tmp_path / CHECKPOINT, weights_only=True)["epoch"] == 2
    assert not (tmp_path / FINAL_POLICY).exists() and not (tmp_path / SNAPSHOTS / "epoch_00004.pt").exists()
