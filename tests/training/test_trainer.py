import dataclasses
import os
import re
import subprocess
import sys

import pytest
import torch
import yaml

from tests.conftest import PROJECT_ROOT
from vggtdp.config import PROJECT_PARAMS, parse_params, to_dict
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset, window_indices
from vggtdp.policies.diffusion import load_policy
from vggtdp import methods
from vggtdp.policies.factory import build_policy
from vggtdp.training.trainer import CHECKPOINT, FINAL_POLICY, train_policy

SMALL = {"tasks": {"reach-v3": {}}, "viewpoint": {"task": "reach-v3"},
         "policy": {"horizon": 8, "n_obs_steps": 2, "n_action_steps": 4, "down_dims": [16, 32], "n_groups": 8,
                    "diffusion_step_embed_dim": 16},
         "methods": {"vggt_dp": {"width": 32, "layers": 1, "heads": 2, "condition_dim": 16, "proprio_dim": 16}},
         "train": {"epochs": 4, "batch_size": 8, "warmup_steps": 2, "checkpoint_every": 2, "lr": 1e-3, "threads": 1}}


def _params(overrides: dict):
    """params.yaml with the small run's values on top."""
    return parse_params(overrides, defaults=PROJECT_PARAMS)


def _setup(synthetic_task):
    demos_path, tokens_path = synthetic_task
    params = _params(SMALL)
    p = params.policy
    data = WindowDataset(open_demo_store(demos_path), methods.get("vggt_dp").obs_keys, horizon=p.horizon,
                         n_obs_steps=p.n_obs_steps, n_action_steps=p.n_action_steps, tokens_path=tokens_path)
    return params, data


def _train(params, data, out, cfg=None, **kwargs):
    torch.manual_seed(0)
    policy = build_policy("vggt_dp", params, data)
    kwargs.setdefault("data_identity", {"synthetic": 1})
    return train_policy(policy, data, cfg or params.train, out, progress=False, **kwargs)


def test_windows_are_padded_at_episode_edges():
    windows = window_indices(torch.tensor([5, 8]).numpy(), horizon=4, pad_before=1, pad_after=2)
    assert windows[0].tolist() == [0, 0, 1, 2]  # starts one step before the episode: first frame repeated
    assert [4, 4, 4] in [w[1:].tolist() for w in windows[:5]]  # ends past it: last frame repeated
    assert all(set(w.tolist()) <= set(range(5)) or set(w.tolist()) <= set(range(5, 8)) for w in windows)


def test_dataset_reads_tokens_and_never_needs_the_encoder(synthetic_task):
    _, data = _setup(synthetic_task)
    batch = data.batch(torch.arange(3))
    # fp16 as stored (half the memory traffic): the encoder casts once, to the dtype it computes in
    assert batch["obs"]["tokens"].shape == (3, 2, 1, 5, 64) and batch["obs"]["tokens"].dtype == torch.float16
    assert batch["obs"]["proprio"].shape == (3, 2, 10) and batch["action"].shape == (3, 8, 4)


def _with_shifted_copies(data, copies=2):
    """Stands in for a token store with augment.shifted_copies: copies that differ from the unshifted tokens."""
    noise = torch.randn((len(data.arrays["tokens"]), copies, *data.arrays["tokens"].shape[1:]),
                        generator=torch.Generator().manual_seed(1))
    data.shifted_tokens = (data.arrays["tokens"][:, None] + noise).half()
    return data


@pytest.mark.parametrize("shifted", [False, True], ids=["tokens", "tokens with shifted copies"])
def test_a_killed_run_resumes_and_ends_like_an_uninterrupted_one(synthetic_task, tmp_path, shifted):
    params, data = _setup(synthetic_task)
    if shifted:  # the copies are drawn from the RNG the checkpoint saves
        _with_shifted_copies(data)
    whole = _train(params, data, tmp_path / "whole")

    class Killed(Exception):
        pass

    def kill_in_epoch_3(epoch):
        if epoch == 3:
            raise Killed

    with pytest.raises(Killed):  # dies after the epoch-2 checkpoint, before the next one
        _train(params, data, tmp_path / "killed", on_epoch_end=kill_in_epoch_3)
    saved = torch.load(tmp_path / "killed" / CHECKPOINT, weights_only=True)
    assert saved["epoch"] == 2
    resumed = _train(params, data, tmp_path / "killed")
    assert resumed.resumed_from_epoch == 2 and resumed.epochs == whole.epochs == 4
    assert resumed.steps == whole.steps

    final = torch.load(tmp_path / "killed" / CHECKPOINT, weights_only=True)
    reference = torch.load(tmp_path / "whole" / CHECKPOINT, weights_only=True)
    assert final["ema"]["optimization_step"] == reference["ema"]["optimization_step"] == whole.steps
    adam_steps = {int(s["step"]) for s in final["optimizer"]["state"].values()}
    assert adam_steps == {whole.steps}  # the optimizer continued its moments, it did not restart
    for key, value in reference["model"].items():
        torch.testing.assert_close(final["model"][key], value, msg=key)
    a = load_policy(tmp_path / "whole" / FINAL_POLICY)
    b = load_policy(tmp_path / "killed" / FINAL_POLICY)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        torch.testing.assert_close(x, y, msg=name)


def test_training_batches_draw_the_shifted_copies(synthetic_task, tmp_path, monkeypatch):
    params, data = _setup(synthetic_task)
    _with_shifted_copies(data)
    calls = []
    batch = data.batch
    monkeypatch.setattr(data, "batch", lambda indices, augment=False: calls.append(augment) or batch(indices, augment))
    _train(params, data, tmp_path, cfg=dataclasses.replace(params.train, epochs=1))
    assert calls and all(calls)


def test_ema_snapshots_are_saved_for_evaluation(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    _train(params, data, tmp_path, snapshot_epochs=[3, 4])
    assert sorted(p.name for p in (tmp_path / "snapshots").iterdir()) == ["epoch_00003.pt", "epoch_00004.pt"]
    assert load_policy(tmp_path / "snapshots" / "epoch_00004.pt").hparams == load_policy(tmp_path / FINAL_POLICY).hparams


def test_other_settings_start_over_instead_of_resuming(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    _train(params, data, tmp_path)
    changed = dataclasses.replace(params.train, lr=5e-4)
    result = _train(params, data, tmp_path, cfg=changed)
    assert result.resumed_from_epoch == 0
    assert not list(tmp_path.glob("checkpoint.stale-*.pt"))  # out of the DVC-tracked folder


def test_bf16_training_on_a_cpu_that_emulates_it_warns_and_names_the_key(synthetic_task, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    params, data = _setup(synthetic_task)
    cfg = dataclasses.replace(params.train, epochs=1, precision="bf16")
    with pytest.warns(RuntimeWarning, match="set train.precision: fp32"):
        _train(params, data, tmp_path, cfg=cfg)


def test_training_lowers_the_loss(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    losses = []
    cfg = dataclasses.replace(params.train, epochs=20, checkpoint_every=20)
    _train(params, data, tmp_path, cfg=cfg, log_metrics=lambda m, step: losses.append(m["epoch/total"])
           if "epoch/total" in m else None)
    assert sum(losses[-3:]) / 3 < 0.7 * sum(losses[:3]) / 3  # by a third at least


# The train stage's params: the encoder that made the stage's tokens (random weights at 28 px).
STAGE = {**SMALL, "encoder": {"checkpoint": None, "image_size": 28, "dtype": "fp32"}}


def _stage_tokens(demos_path, out, **encoder):
    """A token store of the demos made by STAGE's encoder, with `encoder` settings changed."""
    from vggtdp.data.token_store import precompute_tokens
    from vggtdp.encoders.tokens import encoder_from_config

    cfg = dataclasses.replace(_params(STAGE).encoder, **encoder)
    precompute_tokens(encoder_from_config(cfg), open_demo_store(demos_path), ["corner2"], out / demos_path.name,
                      batch_size=8, progress=False)
    return out


def _train_stage(tmp_path, demos_path, tokens_dir, params, nproc=1):
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(to_dict(_params(params))))
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}", "OMP_NUM_THREADS": "1"}
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(nproc)]
    return subprocess.run(
        [*(launcher if nproc > 1 else [sys.executable]), str(PROJECT_ROOT / "stages" / "train.py"),
         "--method", "vggt_dp", "--task", "reach-v3",
         "--params", str(tmp_path / "params.yaml"), "--demos", str(demos_path),
         "--tokens", str(tokens_dir / demos_path.name), "--models", str(tmp_path / "models" / "vggt_dp" / "reach-v3"),
         "--details", str(tmp_path / "details.json"), "--metrics", str(tmp_path / "metrics.json")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


def test_training_refuses_tokens_of_another_encoder_naming_both(synthetic_task, tmp_path):
    demos_path, _ = synthetic_task
    tokens = _stage_tokens(demos_path, tmp_path / "tokens", layer=0)  # params say layer -1
    result = _train_stage(tmp_path, demos_path, tokens, {**STAGE, "train": {**SMALL["train"], "epochs": 1}})
    assert result.returncode != 0
    assert re.search(r"holds tokens of encoder \w+, but .*params.yaml's encoder is \w+: rerun its tokens stage",
                     result.stderr), result.stderr[-2000:]
    assert not (tmp_path / "models").exists()


def test_two_process_torchrun_completes_on_cpu(synthetic_task, tmp_path):
    demos_path, _ = synthetic_task
    tokens = _stage_tokens(demos_path, tmp_path / "tokens")
    params = {**STAGE, "train": {**SMALL["train"], "epochs": 2, "device": "cpu"}}
    result = _train_stage(tmp_path, demos_path, tokens, params, nproc=2)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    metrics = yaml.safe_load((tmp_path / "details.json").read_text())
    assert metrics["world_size"] == 2 and metrics["seeds"]["0"]["epochs"] == 2
    policy = load_policy(tmp_path / "models" / "vggt_dp" / "reach-v3" / "seed_0" / FINAL_POLICY)
    assert policy.hparams["horizon"] == 8


@pytest.mark.parametrize("method", methods.available())
def test_every_method_trains_and_reloads_through_the_one_trainer(synthetic_task, tmp_path, method):
    demos_path, tokens_path = synthetic_task
    params = _params({**SMALL, "env": {"cameras": ["corner2"], "image_size": 28},
                           "methods": {**SMALL["methods"], "dp": {"widths": [8, 16]}, "dp3": {}, "state": {}, "vinn": {},
                                       "vinn_state": {}},
                           "train": {**SMALL["train"], "epochs": 1}})
    p, spec = params.policy, methods.get(method)
    data = WindowDataset(open_demo_store(demos_path), spec.obs_keys, horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                         n_action_steps=p.n_action_steps, tokens_path=tokens_path, cameras=spec.cameras(params))
    policy = build_policy(method, params, data)
    assert policy.method == method
    train_policy(policy, data, params.train, tmp_path, data_identity={}, progress=False)
    reloaded = load_policy(tmp_path / FINAL_POLICY)
    action = reloaded.predict_action(data.batch(torch.arange(3))["obs"])["action"]
    assert action.shape == (3, p.n_action_steps, 4) and torch.isfinite(action).all()


def test_centred_tokens_are_fitted_on_the_training_tokens_and_saved_with_the_policy(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    params.methods["vggt_dp"] = dataclasses.replace(params.methods["vggt_dp"], token_norm="center")
    policy = build_policy("vggt_dp", params, data)
    train_policy(policy, data, dataclasses.replace(params.train, epochs=1), tmp_path, data_identity={}, progress=False)
    tokens = data.arrays["tokens"].double()
    encoder = load_policy(tmp_path / FINAL_POLICY).obs_encoder
    assert torch.allclose(encoder.token_mean, tokens.mean(0).float(), atol=1e-4)
    assert torch.isclose(encoder.token_scale, (tokens - tokens.mean(0)).pow(2).mean().sqrt().float(), rtol=1e-4)
    centred = (tokens.float() - encoder.token_mean) / encoder.token_scale
    assert abs(float(centred.mean())) < 1e-3 and abs(float(centred.std()) - 1) < 1e-2


def test_a_changed_snapshot_schedule_retrains_and_writes_every_snapshot(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    _train(params, data, tmp_path, snapshot_epochs=[4])
    result = _train(params, data, tmp_path, snapshot_epochs=[2, 4])  # e.g. eval.every_epochs 4 -> 2
    assert result.resumed_from_epoch == 0
    assert sorted(p.name for p in (tmp_path / "snapshots").iterdir()) == ["epoch_00002.pt", "epoch_00004.pt"]


def test_a_finished_run_rerun_reports_what_it_measured(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    first = _train(params, data, tmp_path)
    again = _train(params, data, tmp_path)  # e.g. `dvc repro -f`: nothing left to train
    assert again.resumed_from_epoch == params.train.epochs
    assert again.samples_per_s == first.samples_per_s > 0
    assert again.final_losses == first.final_losses != {}


def test_the_policy_carries_the_tokens_it_was_trained_on(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    _train(params, data, tmp_path, snapshot_epochs=[4], data_identity={"tokens": "abc123"})
    for path in (tmp_path / FINAL_POLICY, tmp_path / "snapshots" / "epoch_00004.pt"):
        assert load_policy(path).provenance["data"] == {"tokens": "abc123"}


def test_a_damaged_checkpoint_is_set_aside_and_training_starts_over(synthetic_task, tmp_path):
    params, data = _setup(synthetic_task)
    _train(params, data, tmp_path)
    checkpoint = tmp_path / CHECKPOINT
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])  # a torn write
    result = _train(params, data, tmp_path)
    assert result.resumed_from_epoch == 0 and result.epochs == params.train.epochs
    assert len(list(tmp_path.glob("checkpoint.damaged-*.pt"))) == 1
    load_policy(tmp_path / FINAL_POLICY)


def test_a_second_training_into_the_same_folder_fails_at_once_naming_the_first(synthetic_task, tmp_path):
    from vggtdp.outputs import OutputLockedError, output_lock

    params, data = _setup(synthetic_task)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from vggtdp.outputs import output_lock\n"
                               "with output_lock(sys.argv[1]): print('held', flush=True); time.sleep(60)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(OutputLockedError, match=rf"training output {tmp_path} is being written by another "
                                                     rf"process \(pid {holder.pid}"):
            _train(params, data, tmp_path)
    finally:
        holder.kill()
        holder.wait()
    with output_lock(tmp_path):  # a killed writer holds nothing
        pass
