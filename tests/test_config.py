import copy
import dataclasses
from pathlib import Path

import pytest
import yaml

from tests.conftest import PROJECT_ROOT
from vggtdp.config import PAPER_TASKS, ConfigError, Params, load_params, parse_params

ROOT = Path(__file__).resolve().parent.parent


def test_project_params_parse_into_typed_sections():
    params = load_params(ROOT / "params.yaml")
    assert set(params.tasks) <= set(PAPER_TASKS) and "stick-pull-v3" in params.tasks  # the viewpoint task
    assert params.env.image_size == 112 and params.env.cameras == ["corner", "corner2", "corner3"]
    assert params.demos.n_episodes == 10
    assert (params.policy.horizon, params.policy.n_obs_steps, params.policy.n_action_steps) == (16, 2, 8)
    assert isinstance(params.methods["vggt_dp"].prune_ratio, float)


def test_low_resolution_pretraining_size_is_a_multiple_of_the_patch():
    pretrain = load_params(ROOT / "params.yaml").pretrain
    assert (pretrain.image_size, pretrain.low_res_size) == (112, 84)
    assert parse_params(_with("pretrain.low_res_scale", 0.6)).pretrain.low_res_size == 70  # 67.2 -> 5 patches


def test_missing_sections_take_defaults():
    params = parse_params({"tasks": {"reach-v3": {}}, "viewpoint": {"task": "reach-v3"}})
    assert params.demos == Params().demos
    assert list(params.tasks) == ["reach-v3"]


def test_task_override_applies_only_to_that_task():
    params = parse_params({"tasks": {"reach-v3": {"n_episodes": 3}, "soccer-v3": {}}, "viewpoint": {"task": "reach-v3"}})
    assert params.demos_for("reach-v3").n_episodes == 3
    assert params.demos_for("soccer-v3").n_episodes == params.demos.n_episodes


def test_bad_task_override_names_the_task_key():
    with pytest.raises(ConfigError, match=r"tasks\.reach-v3\.n_episodes"):
        parse_params({"tasks": {"reach-v3": {"n_episodes": 0}}, "viewpoint": {"task": "reach-v3"}})


DEFAULT = yaml.safe_load((ROOT / "params.yaml").read_text())


def _with(path: str, value):
    data = copy.deepcopy(DEFAULT)
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    node[leaf] = value
    return data


BAD_INPUTS = [
    # (what is wrong, params, key named in the error, text the error must contain)
    ("unknown top-level key", {**DEFAULT, "trian": {}}, "trian", "unknown key"),
    ("unknown nested key", _with("demos.n_episode", 3), "demos.n_episode", "unknown key"),
    ("wrong type", _with("env.image_size", "large"), "env.image_size", "integer"),
    ("bool where a number is wanted", _with("demos.n_episodes", True), "demos.n_episodes", "integer"),
    ("null where a value is required", _with("env.image_size", None), "env.image_size", "not null"),
    ("not a MetaWorld v3 task", {**DEFAULT, "tasks": {**DEFAULT["tasks"], "reach-v2": {}}}, "tasks.reach-v2",
     "MetaWorld v3"),
    ("evaluation seeds among the demo seeds", _with("eval.seed", 10), "eval.seed", "must differ from"),
    ("viewpoint task outside the pipeline", _with("viewpoint.task", "door-open-v3"), "viewpoint.task", "pipeline's tasks"),
    ("unknown camera", _with("env.cameras", ["corner2", "frontview"]), "env.cameras", "unknown camera"),
    ("count below 1", _with("demos.n_episodes", 0), "demos.n_episodes", ">= 1"),
    ("point count below 1", _with("point_cloud.num_points", 0), "point_cloud.num_points", ">= 1"),
    ("attempt bound below the episode count", _with("demos.max_attempts", 5), "demos.max_attempts", ">= demos.n_episodes"),
    ("episode longer than MetaWorld allows", _with("demos.max_steps", 501), "demos.max_steps", "[1, 500]"),
    ("pruning ratio of 1", _with("methods.vggt_dp.prune_ratio", 1.0), "methods.vggt_dp.prune_ratio", "[0, 1)"),
    ("negative pruning ratio", _with("methods.vggt_dp.prune_ratio", -0.1), "methods.vggt_dp.prune_ratio", "[0, 1)"),
    ("unknown method", {**DEFAULT, "methods": {"dp4": {}}}, "methods.dp4", "unknown method"),
    ("horizon the U-Net cannot halve", _with("policy.horizon", 18), "policy.horizon", "multiple of"),
    ("action steps beyond the horizon", _with("policy.n_action_steps", 16), "policy.n_action_steps",
     "horizon - n_obs_steps + 1 = 15"),
    ("VGGT image size not a multiple of 14", _with("encoder.image_size", 100), "encoder.image_size", "multiple of 14"),
    ("unknown choice", _with("encoder.view_mode", "both"), "encoder.view_mode", "['joint', 'separate']"),
    ("empty workspace", _with("point_cloud.workspace_max", [-1.0, 1.0, 1.0]), "point_cloud.workspace_min", "below"),
    ("section that is not a mapping", _with("demos", [1, 2]), "demos", "mapping"),
    ("pretraining entirely at low resolution", _with("pretrain.low_res_fraction", 1.0), "pretrain.low_res_fraction",
     "[0, 1)"),
    ("low-resolution scale above 1", _with("pretrain.low_res_scale", 1.5), "pretrain.low_res_scale", "(0, 1]"),
    ("camera rays without their loss", _with("pretrain.ray_weight", 0.0), "pretrain.ray_weight", "camera_rays"),
]


@pytest.mark.parametrize("what, data, key, text", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_params_are_refused_with_the_key_and_what_is_allowed(what, data, key, text):
    with pytest.raises(ConfigError) as info:
        parse_params(data)
    assert info.value.key == key
    assert text in str(info.value)
    assert key in str(info.value)


def test_missing_params_file_says_where_it_looked(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_params(tmp_path / "nope.yaml")


def test_invalid_yaml_is_a_config_error(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("demos: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(bad)


def test_params_yaml_lists_every_knob_of_every_section():
    """Every field of every section is in params.yaml, so a user sees (and DVC tracks) each knob."""
    raw = yaml.safe_load((PROJECT_ROOT / "params.yaml").read_text())
    params = load_params(PROJECT_ROOT / "params.yaml")
    for section in dataclasses.fields(Params):
        assert section.name in raw, f"params.yaml has no section {section.name!r}"
        value = getattr(params, section.name)
        if dataclasses.is_dataclass(value):
            missing = {f.name for f in dataclasses.fields(value)} - set(raw[section.name])
            assert not missing, f"params.yaml's {section.name!r} lacks {sorted(missing)}"
