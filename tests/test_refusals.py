"""Bad inputs are refused, naming what was given, what was expected and the fix (issue "nothing silently wrong",
round two): a params section given in part, a policy of another task or method, a task not in the params, a
task MetaWorld does not have; a refusal is two lines without a traceback unless VGGTDP_DEBUG=1 asks for one."""

import copy
import subprocess
import sys

import pytest
import torch
import yaml

from tests.conftest import PROJECT_ROOT
from vggtdp.checks import ConfigError
from vggtdp.config import PROJECT_PARAMS, load_params, parse_params
from vggtdp.evaluation.evaluate import PolicyMismatch, require_policy_for
from vggtdp.methods.state.modeling import LowDimEncoder
from vggtdp.policies.diffusion import DiffusionPolicy, load_policy, save_policy

PARAMS = yaml.safe_load(PROJECT_PARAMS.read_text())


def _without(path: str) -> dict:
    data = copy.deepcopy(PARAMS)
    *sections, key = path.split(".")
    section = data
    for name in sections:
        section = section[name]
    del section[key]
    return data


@pytest.mark.parametrize("key", ["train.lr", "train.epochs", "eval.top_k", "methods.dp.widths",
                                 "encoder.checkpoint", "pretrain.probe.seed", "methods.vggt_dp.prune_ratio"])
def test_a_key_deleted_inside_a_section_is_refused_by_name(key):
    with pytest.raises(ConfigError, match=rf"`{key}` is missing: the params file lacks {key.rsplit('.', 1)[1]}"):
        parse_params(_without(key))


def test_a_method_section_left_empty_is_refused_naming_each_missing_key():
    data = copy.deepcopy(PARAMS)
    data["methods"]["dp"] = None
    with pytest.raises(ConfigError, match=r"`methods.dp.cameras` is missing: the params file lacks cameras, "
                                          r"feature_dim, pool, num_keypoints, crop_ratio, widths, share_backbone"):
        parse_params(data)


def test_a_section_given_in_part_over_the_project_params_takes_the_project_values():
    params = parse_params({"train": {"epochs": 2}}, defaults=PROJECT_PARAMS)
    assert params.train.epochs == 2 and params.train.lr == PARAMS["train"]["lr"] != 1e-4  # not the dataclass's
    assert params.eval.top_k == PARAMS["eval"]["top_k"]


def test_a_task_entry_may_leave_every_override_out():
    data = copy.deepcopy(PARAMS)
    data["tasks"]["reach-v3"] = {}
    assert parse_params(data).tasks["reach-v3"].n_episodes is None


def _state_policy(path, task):
    torch.manual_seed(0)
    policy = DiffusionPolicy(LowDimEncoder.of(n_obs_steps=2, state_dim=39, keys=("state",)), horizon=8,
                             n_obs_steps=2, n_action_steps=4, down_dims=(16, 32), diffusion_step_embed_dim=16)
    policy.provenance = {"data": {"task": task, "method": "state"}}
    save_policy(policy, path)
    return load_policy(path)


def test_a_policy_of_another_task_is_refused_naming_both_tasks(tmp_path):
    policy = _state_policy(tmp_path / "policy.pt", "reach-wall-v3")
    require_policy_for(policy, "state", "reach-wall-v3", tmp_path / "policy.pt")
    with pytest.raises(PolicyMismatch, match=r"a state policy trained on reach-wall-v3, but this evaluation is of "
                                             r"state on reach-v3: pass --models models/state/reach-v3"):
        require_policy_for(policy, "state", "reach-v3", tmp_path / "policy.pt")


def test_a_policy_of_another_method_is_refused_before_it_reads_an_observation(tmp_path):
    policy = _state_policy(tmp_path / "policy.pt", "reach-v3")
    with pytest.raises(PolicyMismatch, match=r"is a state policy .* this evaluation is of dp on reach-v3"):
        require_policy_for(policy, "dp", "reach-v3", tmp_path / "policy.pt")


def test_a_task_metaworld_does_not_have_is_named_with_its_params_key():
    from vggtdp.envs.metaworld_env import MetaWorldEnv

    params = load_params(PROJECT_PARAMS)
    with pytest.raises(ConfigError, match=r"`tasks.reach-v9` = 'reach-v9' is invalid: not a MetaWorld v3 env; "
                                          r"choose from \[.*'reach-v3'"):
        MetaWorldEnv("reach-v9", params.env)


def _stage(*args, debug=False):
    env = {"PATH": str(PROJECT_ROOT / ".venv" / "bin") + ":/usr/bin:/bin", "OMP_NUM_THREADS": "1",
           **({"VGGTDP_DEBUG": "1"} if debug else {})}
    return subprocess.run([sys.executable, *args], cwd=PROJECT_ROOT, capture_output=True, text=True, env=env)


TRAIN = ["stages/train.py", "--method", "state", "--demos", "x.zarr", "--models", "m", "--details", "d.json",
         "--metrics", "m.json"]


def test_a_task_not_under_tasks_is_refused_in_two_lines_before_anything_runs():
    result = _stage(*TRAIN, "--task", "reach-v9")
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in result.stderr, result.stderr
    assert "`tasks.reach-v9` = 'reach-v9' is invalid: --task must be one of the params' tasks" in lines[0]
    assert "VGGTDP_DEBUG=1 shows the traceback" in lines[1]


def test_the_traceback_is_there_under_the_debug_flag():
    result = _stage(*TRAIN, "--task", "reach-v9", debug=True)
    assert result.returncode == 1 and "Traceback" in result.stderr and "tasks.reach-v9" in result.stderr


def test_a_method_not_under_methods_is_refused_naming_the_method_folders():
    result = _stage(*[a if a != "state" else "nope" for a in TRAIN], "--task", "disassemble-v3")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "`methods.nope` = 'nope' is invalid: unknown method; choose from ['dp', 'dp3', 'state', 'vggt_dp', 'vinn', 'vinn_state']" \
        in result.stderr


def test_an_empty_snapshot_is_named_damaged_with_its_reason(tmp_path):
    (tmp_path / "epoch_00010.pt").write_bytes(b"")
    with pytest.raises(ValueError, match=r"epoch_00010.pt is damaged \(it is empty: 0 bytes\); delete it and rerun"):
        load_policy(tmp_path / "epoch_00010.pt")


FULL_DISK = """
import resource, signal, sys
import numpy as np, torch
from vggtdp.data.zarr_io import AtomicZarrGroup
from vggtdp.outputs import save_atomic
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
out = sys.argv[1]
try:
    save_atomic({"w": torch.zeros(100_000)}, out + "/policy.pt")
except OSError as err:
    print(err)
try:
    with AtomicZarrGroup(out + "/demo.zarr", {}) as store:
        store.create_small("x", np.random.default_rng(0).random(100_000))
        store.commit()
except OSError as err:
    print(err)
"""


def test_a_write_that_fails_names_its_file(tmp_path):
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], cwd=PROJECT_ROOT, capture_output=True,
                         text=True, check=True).stdout.splitlines()
    assert f"could not write file {tmp_path}/policy.pt: File too large" in out[0], out
    assert f"could not write store {tmp_path}/demo.zarr: File too large" in out[1], out
