import copy
import dataclasses
import typing
from pathlib import Path

import pytest
import yaml

from tests.conftest import PROJECT_ROOT
from vggtdp.config import PAPER_TASKS, PROJECT_PARAMS, ConfigError, Params, load_params, parse_params, to_dict

ROOT = Path(__file__).resolve().parent.parent


def test_project_params_parse_into_typed_sections():
    params = load_params(ROOT / "params.yaml")
    assert set(params.tasks) <= set(PAPER_TASKS) and params.viewpoint.task in params.tasks
    assert params.env.image_size == 112 and params.env.cameras == ["corner", "corner2", "corner3"]
    assert params.demos.n_episodes == 10
    assert (params.policy.horizon, params.policy.n_obs_steps, params.policy.n_action_steps) == (16, 2, 8)
    assert isinstance(params.methods["vggt_dp"].prune_ratio, float)


def test_low_resolution_pretraining_size_is_a_multiple_of_the_patch():
    pretrain = load_params(ROOT / "params.yaml").pretrain
    assert (pretrain.image_size, pretrain.low_res_size) == (112, 84)
    assert parse_params(_with("pretrain.low_res_scale", 0.6)).pretrain.low_res_size == 70  # 67.2 -> 5 patches


@pytest.mark.parametrize("section", ["train", "tasks", "methods", "pretrain"])
def test_a_missing_section_is_an_error_naming_it(section):
    data = {k: v for k, v in copy.deepcopy(DEFAULT).items() if k != section}
    with pytest.raises(ConfigError, match=rf"`{section}` is missing: the params file lacks {section}; "
                                          r"copy it from the project's params\.yaml"):
        parse_params(data)


def test_an_empty_params_file_names_every_missing_section(tmp_path):
    empty = tmp_path / "params.yaml"
    empty.write_text("# nothing\n")
    with pytest.raises(ConfigError, match=r"`tasks` is missing: the params file lacks tasks, env, .*, pretrain, pipeline; "
                                          r"copy them from the project's params\.yaml"):
        load_params(empty)


def test_a_misspelt_section_is_reported_as_unknown_not_as_missing():
    data = {("trian" if k == "train" else k): v for k, v in copy.deepcopy(DEFAULT).items()}
    with pytest.raises(ConfigError, match=r"`trian` = .* unknown key"):
        parse_params(data)


def test_a_partial_mapping_merges_over_the_defaults_it_names():
    params = parse_params({"tasks": {"reach-v3": {}}, "viewpoint": {"task": "reach-v3", "method": "state"},
                           "train": {"epochs": 2}, "methods": {"state": {}}}, defaults=PROJECT_PARAMS)
    assert params.train.epochs == 2 and params.train.lr == DEFAULT["train"]["lr"]  # params.yaml's 3e-4, not 1e-4
    assert list(params.tasks) == ["reach-v3"] and list(params.methods) == ["state"]  # data names what runs
    assert params.demos.n_episodes == DEFAULT["demos"]["n_episodes"]
    assert parse_params({}, defaults=DEFAULT) == load_params(PROJECT_PARAMS)


def test_a_merged_entry_keeps_the_defaults_it_does_not_change():
    params = parse_params({"methods": {"vggt_dp": {"width": 32, "heads": 2}}}, defaults=PROJECT_PARAMS)
    assert (params.methods["vggt_dp"].width, params.methods["vggt_dp"].token_norm) == (32, "center")
    assert parse_params({"encoder": {"checkpoint": None}}, defaults=PROJECT_PARAMS).encoder.checkpoint is None


def test_params_written_back_with_to_dict_load_as_a_complete_file(tmp_path):
    params = parse_params({"train": {"epochs": 2, "device": "cpu"}}, defaults=PROJECT_PARAMS)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(to_dict(params)))
    assert load_params(path) == params


def test_task_override_applies_only_to_that_task():
    params = parse_params({"tasks": {"reach-v3": {"n_episodes": 3}, "soccer-v3": {}}, "viewpoint": {"task": "reach-v3"},
                           "eval": {"demo_episodes": 3}}, defaults=PROJECT_PARAMS)
    assert params.demos_for("reach-v3").n_episodes == 3
    assert params.demos_for("soccer-v3").n_episodes == params.demos.n_episodes


def test_bad_task_override_names_the_task_key():
    with pytest.raises(ConfigError, match=r"tasks\.disassemble-v3\.n_episodes"):
        parse_params(_with("tasks.disassemble-v3.n_episodes", 0))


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
    ("a pipeline that runs no method", _with("pipeline", {"token_methods": [], "demo_methods": []}), "pipeline",
     "list at least one of the methods"),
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
    # ranges of their own
    ("kernel size 0", _with("policy.kernel_size", 0), "policy.kernel_size", "odd and >= 1"),
    ("even kernel size", _with("policy.kernel_size", 4), "policy.kernel_size", "odd and >= 1"),
    ("odd step embedding", _with("policy.diffusion_step_embed_dim", 7), "policy.diffusion_step_embed_dim",
     "even and >= 4"),
    ("step embedding too small", _with("policy.diffusion_step_embed_dim", 2), "policy.diffusion_step_embed_dim",
     "even and >= 4"),
    ("no groups", _with("policy.n_groups", 0), "policy.n_groups", ">= 1"),
    ("groups that do not divide the channels", _with("policy.n_groups", 12), "policy.n_groups", "must divide"),
    ("no action steps", _with("policy.n_action_steps", 0), "policy.n_action_steps", "[1, "),
    ("evaluation running more actions than a chunk holds", _with("eval.n_action_steps", 16), "eval.n_action_steps",
     "policy.horizon - policy.n_obs_steps + 1 = 15"),
    ("Adam eps of 0", _with("train.eps", 0.0), "train.eps", "> 0"),
    ("negative weight decay", _with("train.weight_decay", -1e-6), "train.weight_decay", ">= 0"),
    ("EMA power of 0", _with("train.ema_power", 0.0), "train.ema_power", "> 0"),
    ("negative training seed", _with("train.seeds", [0, -1]), "train.seeds", ">= 0"),
    ("negative encoder seed", _with("encoder.seed", -1), "encoder.seed", ">= 0"),
    ("negative shifted copies", _with("augment.shifted_copies", -1), "augment.shifted_copies", ">= 0"),
    ("a shift of no pixels", _with("augment.shift_px", 0), "augment.shift_px", ">= 1"),
    ("negative check seed", _with("eval.check_seed", -1000), "eval.check_seed", ">= 0"),
    ("negative diagnose seed", _with("diagnose.seed", -5), "diagnose.seed", ">= 0"),
    ("negative probe seed", _with("pretrain.probe.seed", -1), "pretrain.probe.seed", ">= 0"),
    ("negative init seed", _with("pretrain.init_seed", -1), "pretrain.init_seed", ">= 0"),
    ("more demo replays than demos", _with("eval.demo_episodes", 11), "eval.demo_episodes", "'s demos (10)"),
    ("viewpoint angle beyond 180", _with("viewpoint.degrees", [0, 200]), "viewpoint.degrees", "[0, 180]"),
    ("repeated depth layer", _with("pretrain.depth_layers", [0, 0]), "pretrain.depth_layers", "no duplicates"),
    # the key at fault, not the one checked beside it
    ("one view per pretraining scene", _with("pretrain.views_per_scene", 1), "pretrain.views_per_scene", "[2, "),
    ("pretraining episodes of no steps", _with("pretrain.max_episode_steps", 0), "pretrain.max_episode_steps",
     "[1, 500]"),
]


@pytest.mark.parametrize("what, data, key, text", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_params_are_refused_with_the_key_and_what_is_allowed(what, data, key, text):
    with pytest.raises(ConfigError) as info:
        parse_params(data)
    assert info.value.key == key
    assert text in str(info.value)
    assert key in str(info.value)


def test_too_many_observation_steps_are_reported_as_n_obs_steps():
    with pytest.raises(ConfigError, match=r"`policy\.n_obs_steps` = 20 is invalid: must be in \[1, horizon = 16\]"):
        parse_params(_with("policy.n_obs_steps", 20))


def test_zero_train_timesteps_are_reported_as_num_train_timesteps():
    with pytest.raises(ConfigError, match=r"`policy\.num_train_timesteps` = 0 is invalid: must be >= 1"):
        parse_params(_with("policy.num_train_timesteps", 0))


# Checked where the aggregator is built, against its preset's depth (the presets live beside torch).
NOT_RANGE_CHECKED_HERE = {"encoder.layer", "pretrain.depth_layers"}
NUMBERS = (int, float, int | None, float | None)


def _numeric_keys(section, prefix=""):
    """(key path, a value far below any sensible range) for every numeric key of every section."""
    if isinstance(section, dict):  # tasks, methods: entries by name
        for name, entry in section.items():
            yield from _numeric_keys(entry, f"{prefix}.{name}")
        return
    hints = typing.get_type_hints(type(section))
    for f in dataclasses.fields(section):
        key, value = f"{prefix}.{f.name}".lstrip("."), getattr(section, f.name)
        if dataclasses.is_dataclass(value) or isinstance(value, dict):
            yield from _numeric_keys(value, key)
        elif key not in NOT_RANGE_CHECKED_HERE and hints[f.name] in NUMBERS:
            yield key, -10**6
        elif key not in NOT_RANGE_CHECKED_HERE and hints[f.name] in (list[int], list[float]):
            yield key, [-10**6]


def test_every_numeric_key_has_a_range_and_its_errors_name_it():
    unchecked = {}
    for key, value in _numeric_keys(load_params(ROOT / "params.yaml")):
        try:
            parse_params(_with(key, value))
            unchecked[key] = "accepted"
        except ConfigError as err:
            if err.key != key:
                unchecked[key] = f"reported as {err.key}"
    assert not unchecked, f"keys far out of range not refused under their own name: {unchecked}"


@pytest.mark.parametrize("key", ["train.device", "eval.device", "encoder.device"])
@pytest.mark.parametrize("device", ["gpu", "cuda:x"])
def test_every_device_key_refuses_what_is_not_a_device(key, device):
    with pytest.raises(ConfigError, match=rf"`{key}` = '{device}' is invalid: must be auto, cpu, cuda or cuda:N"):
        parse_params(_with(key, device))


@pytest.mark.parametrize("key", ["train.device", "eval.device", "encoder.device"])
def test_every_device_key_takes_a_numbered_gpu(key):
    assert parse_params(_with(key, "cuda:1"))


CAMERA_KEYS = ["env.cameras", "point_cloud.cameras", "encoder.cameras", "pretrain.cameras", "pretrain.probe.cameras",
               "methods.dp.cameras", "viewpoint.cameras"]


@pytest.mark.parametrize("key", CAMERA_KEYS)
@pytest.mark.parametrize("cameras, text", [([], "list at least one camera"), (["corner2", "corner2"], "no duplicates"),
                                           (["corner2", "frontview"], "unknown camera")])
def test_every_camera_list_is_checked_alike(key, cameras, text):
    with pytest.raises(ConfigError, match=rf"`{key}` = .* is invalid: {text}"):
        parse_params(_with(key, cameras))


@pytest.mark.parametrize("key", ["encoder.cameras", "methods.dp.cameras"])
def test_a_view_that_is_not_recorded_is_refused(key):
    with pytest.raises(ConfigError, match=rf"`{key}` = 'corner4' is invalid: unknown camera; choose from the "
                                          r"recorded env\.cameras"):
        parse_params(_with(key, ["corner4"]))


def test_asking_for_a_method_without_a_section_names_it_and_the_configured_ones():
    params = parse_params({"methods": {"state": {}}, "viewpoint": {"method": "state"}}, defaults=PROJECT_PARAMS)
    assert params.method("state") is params.methods["state"]
    with pytest.raises(ConfigError, match=r"`methods\.dp` is missing: the params file configures only the methods "
                                          r"\['state'\]; add a methods\.dp section"):
        params.method("dp")


def test_asking_for_an_unknown_method_names_it():
    with pytest.raises(ConfigError, match=r"`methods\.dp4` = 'dp4' is invalid: unknown method"):
        load_params(ROOT / "params.yaml").method("dp4")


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
