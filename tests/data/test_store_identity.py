"""A token store records the task and the demo store it was made from; training refuses any other pairing."""

import re

import pytest
import zarr

from tests.data.test_token_store import PixelEncoder  # the stand-in encoder those tests use
from tests.training.tiny_run import demos, rewrite, tiny_data
from vggtdp.data.demo_store import DemoStoreError, demo_identity, open_demo_store
from vggtdp.data.token_store import TokenStoreError, precompute_tokens


def _tokens(demos_path, out):
    precompute_tokens(PixelEncoder(), open_demo_store(demos_path), ["corner2"], out, batch_size=8, progress=False)
    return out


def _reach_wall(path, **kwargs):
    """reach-wall's demos (a different task), with the episode lengths of reach's."""
    path = demos(path, seed=1, **kwargs)
    rewrite(path, None, None, None, attrs={"task": "reach-wall-v3"})
    return path


def test_a_token_store_records_its_task_and_the_identity_of_its_demos(tmp_path):
    path = demos(tmp_path / "demos" / "reach-v3.zarr")
    attrs = zarr.open_group(_tokens(path, tmp_path / "tokens" / "reach-v3.zarr"), mode="r").attrs
    assert attrs["task"] == "reach-v3" and attrs["demo_identity"] == demo_identity(open_demo_store(path))
    assert "demo_summary" not in attrs  # timings: not what the tokens are made from


def test_training_on_another_tasks_tokens_of_equal_length_is_refused_naming_both(tmp_path):
    reach = demos(tmp_path / "demos" / "reach-v3.zarr")
    wall = _tokens(_reach_wall(tmp_path / "demos" / "reach-wall-v3.zarr"), tmp_path / "tokens" / "reach-wall-v3.zarr")
    with pytest.raises(TokenStoreError, match=rf"token store {re.escape(str(wall))} was made from the demos of "
                                              rf"reach-wall-v3 \(identity \w+\), but training reads "
                                              rf"{re.escape(str(reach))}, demos of reach-v3 \(identity \w+\); run "
                                              r"`dvc repro tokens@reach-v3` and train on its store"):
        tiny_data(reach, ("tokens",), tokens_path=wall)


def test_another_tasks_tokens_of_other_lengths_name_the_tokens_stage_of_the_task_trained(tmp_path):
    reach = demos(tmp_path / "demos" / "reach-v3.zarr")
    wall = _tokens(_reach_wall(tmp_path / "demos" / "reach-wall-v3.zarr", lengths=(20, 9)),
                   tmp_path / "tokens" / "reach-wall-v3.zarr")
    with pytest.raises(TokenStoreError) as refused:
        tiny_data(reach, ("tokens",), tokens_path=wall)
    assert "`dvc repro tokens@reach-v3`" in str(refused.value)
    assert "tokens@reach-wall-v3" not in str(refused.value)


def test_tokens_of_demos_made_again_differently_are_refused(tmp_path):
    path = demos(tmp_path / "demos" / "reach-v3.zarr")
    tokens = _tokens(path, tmp_path / "tokens" / "reach-v3.zarr")
    demos(path, seed=3)  # the same task and lengths, other frames: the tokens stage did not rerun
    with pytest.raises(TokenStoreError, match=r"was made from the demos of reach-v3 \(identity \w+\), but training "
                                              r"reads .*demos of reach-v3 \(identity \w+\); run `dvc repro "
                                              r"tokens@reach-v3`"):
        tiny_data(path, ("tokens",), tokens_path=tokens)


def test_a_token_store_that_records_no_demo_identity_is_refused(tmp_path):
    path = demos(tmp_path / "demos" / "reach-v3.zarr")
    tokens = _tokens(path, tmp_path / "tokens" / "reach-v3.zarr")
    del zarr.open_group(tokens, mode="r+").attrs["demo_identity"]  # as older code wrote it
    with pytest.raises(TokenStoreError, match=r"records no demo_identity .*run `dvc repro tokens@reach-v3`"):
        tiny_data(path, ("tokens",), tokens_path=tokens)


def test_demos_of_another_task_are_refused_naming_both(tmp_path):
    wall = _reach_wall(tmp_path / "demos" / "reach-wall-v3.zarr")
    with pytest.raises(DemoStoreError, match=rf"demo store {re.escape(str(wall))} holds demos of reach-wall-v3, but "
                                             r"training is for reach-v3: pass data/demos/reach-v3.zarr"):
        tiny_data(wall, task="reach-v3")


def test_demos_made_again_byte_for_byte_have_the_same_identity_whatever_their_timings(tmp_path):
    first, again = demos(tmp_path / "a" / "reach-v3.zarr"), demos(tmp_path / "b" / "reach-v3.zarr")
    rewrite(again, None, None, None, attrs={"summary": {"episodes_kept": 2, "wall_s": 12.3}})
    a, b = open_demo_store(first), open_demo_store(again)
    assert a.attrs["summary"] != b.attrs["summary"]
    assert demo_identity(a) == demo_identity(b)
    assert demo_identity(a, ["data/action"]) == demo_identity(b, ["data/action"])
    rewrite(again, "data/state", (3, 0), 7.0)
    changed = open_demo_store(again)
    assert demo_identity(changed) != demo_identity(a)
    assert demo_identity(changed, ["data/action"]) == demo_identity(a, ["data/action"])  # only what is read


def test_the_window_dataset_names_the_demo_arrays_it_reads(tmp_path):
    data = tiny_data(demos(tmp_path / "reach-v3.zarr"), ("proprio", "rgb", "point_cloud"))
    assert sorted(data.demo_arrays) == ["data/action", "data/point_cloud", "data/proprio", "data/rgb/corner2"]
