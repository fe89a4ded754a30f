"""scripts/keyframes.py: rollout GIFs as rows of key frames, each labelled with its episode's phases."""

import json

import numpy as np
import pytest

from tests.conftest import PROJECT_ROOT, load_script


def _script():
    return load_script(PROJECT_ROOT / "scripts" / "keyframes.py")


def _gif(path, frames: int, views: int, every: int = 2):
    """A GIF as the eval stage writes it: views side by side, every `every`-th step shown for 100 * every ms."""
    import imageio.v3 as iio

    video = np.zeros((frames, 8, 8 * views, 3), np.uint8)
    for v in range(views):
        video[:, :, 8 * v:8 * (v + 1), 0] = 40 * (v + 1)  # each view its own shade
    video[:, 0, 0, 1] = 10 * np.arange(frames)  # and each frame its own mark
    iio.imwrite(path, video, duration=100 * every, loop=0)
    return path


def test_a_video_reads_as_its_frames_its_stride_and_the_view_asked_for(tmp_path):
    script = _script()
    frames, starts, length = script.read_video(_gif(tmp_path / "a.gif", frames=5, views=3), view=1)
    assert frames.shape == (5, 8, 8, 3) and list(starts) == [0, 2, 4, 6, 8] and length == 10
    assert (frames[..., 0] == 80).all()  # the second view's shade
    with pytest.raises(ValueError, match="holds 3 view"):
        script.read_video(tmp_path / "a.gif", view=3)
    with pytest.raises(FileNotFoundError, match="no such video"):
        script.read_video(tmp_path / "gone.gif")


def test_a_still_stretch_the_gif_writer_merged_keeps_the_steps_of_the_frames_after_it(tmp_path):
    import imageio.v3 as iio

    video = np.zeros((4, 8, 8, 3), np.uint8)
    video[3] = 255  # frames 0-2 identical: written as one frame of 600 ms
    iio.imwrite(tmp_path / "still.gif", video, duration=200, loop=0)
    frames, starts, length = _script().read_video(tmp_path / "still.gif")
    assert len(frames) == 2 and list(starts) == [0, 6] and length == 8


def test_key_steps_span_the_longest_video_evenly():
    assert _script().key_steps([116, 200], columns=5) == [0, 50, 100, 149, 199]


def test_a_row_is_labelled_with_its_episode_s_phases_from_the_cell(tmp_path):
    script = _script()
    columns = ["train_seed", "epoch", "seed", "success", "length", "grasp_success", "object_moved_m",
               "final_obj_to_target_m"]
    table = {"episode_table": {"columns": columns, "data": [
        [1, 112, 600000, False, 200, 1.0, 0.26, 0.14], [0, 112, 600000, True, 121, 1.0, 0.26, 0.07]]}}
    cell, reach = tmp_path / "pick-out-of-hole-v3.json", tmp_path / "reach-v3.json"
    cell.write_text(json.dumps(table))
    reach.write_text(json.dumps(table))
    video = tmp_path / "trainseed1_epoch00112_seed600000_failure.gif"
    assert script.episode_phases(video, cell) == (
        "failure at step 200: grasped, object moved 26 cm, ended 14 cm from the goal")
    assert script.episode_phases(video, reach) == "failure at step 200: the hand ended 14 cm from the goal"
    with pytest.raises(ValueError, match="no episode of training seed 2"):
        script.episode_phases(tmp_path / "trainseed2_epoch00112_seed600000_failure.gif", cell)
    with pytest.raises(ValueError, match="not an eval-stage video name"):
        script.episode_phases(tmp_path / "clip.gif", cell)


def test_the_figure_holds_a_row_per_video_even_when_one_ended_sooner(tmp_path):
    script = _script()
    videos = {"long": _gif(tmp_path / "long.gif", frames=10, views=3), "short": _gif(tmp_path / "short.gif", 4, 1)}
    script.write_keyframes(videos, tmp_path / "keyframes.png", columns=4, view=0)
    assert (tmp_path / "keyframes.png").read_bytes()[:4] == b"\x89PNG"
