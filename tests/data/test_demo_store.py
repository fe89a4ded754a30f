import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from vggtdp.data.demo_store import (DemoStore, DemoStoreError, DemoStoreWriter, open_demo_store, partial_paths,
                                    verify_chunks)
from vggtdp.outputs import OutputLockedError

PROJECT_ROOT = Path(__file__).resolve().parents[2]

CAMERAS = ["corner2", "topview"]
SIZE = 16
CLOUD = (8, 3)


def _episode(length: int, value: int) -> dict:
    steps = {
        "data/state": np.full((length, 39), value), "data/proprio": np.full((length, 10), value),
        "data/gripper": np.full((length, 1), value), "data/action": np.full((length, 4), value),
        "data/success": np.arange(length) > length // 2, "data/point_cloud": np.full((length, *CLOUD), value),
    }
    for cam in CAMERAS:
        steps[f"data/rgb/{cam}"] = np.full((length, SIZE, SIZE, 3), value, dtype=np.uint8)
        steps[f"data/depth/{cam}"] = np.full((length, SIZE, SIZE), 0.5 * value)
        steps[f"data/extrinsics/{cam}"] = np.tile(np.eye(4), (length, 1, 1))
    return steps


def _writer(path):
    return DemoStoreWriter(path, cameras=CAMERAS, image_size=SIZE, cloud_shape=CLOUD, chunk_steps=4,
                           attrs={"task": "reach-v3", "image_size": SIZE, "point_cloud": {"shape": list(CLOUD)}})


def _write(path, lengths=(5, 7)):
    writer = _writer(path)
    for i, length in enumerate(lengths):
        writer.add_episode(_episode(length, i + 1), seed=100 + i)
    return writer.commit({"episodes_kept": len(lengths)})


def test_written_store_reads_back(tmp_path):
    store = open_demo_store(_write(tmp_path / "reach-v3.zarr"))
    verify_chunks(store)
    assert store.n_episodes == 2 and store.n_steps == 12
    assert store.episode_ends.tolist() == [5, 12]
    assert store["meta/episode_seeds"][:].tolist() == [100, 101]
    assert store.cameras == CAMERAS
    second = store.episode_slice(1)
    assert np.all(store["data/rgb/topview"][second] == 2)
    assert store["data/depth/corner2"].dtype == np.float16
    assert store.attrs["summary"] == {"episodes_kept": 2}
    assert not partial_paths(store.path)


def test_every_array_carries_a_checksum(tmp_path):
    store = open_demo_store(_write(tmp_path / "reach-v3.zarr"))
    names = [f"{group}/{n}" for group in ("data", "meta") for n, _ in store.root[group].arrays()]
    names += [f"data/{kind}/{cam}" for kind in ("rgb", "depth", "extrinsics") for cam in CAMERAS]
    assert len(names) == 14
    for name in names:
        assert isinstance(store[name].metadata.codecs[-1], zarr.codecs.Crc32cCodec), name


def test_a_failing_writer_leaves_nothing(tmp_path):
    path = tmp_path / "reach-v3.zarr"
    with pytest.raises(RuntimeError):
        with _writer(path) as writer:
            writer.add_episode(_episode(5, 1), seed=0)
            raise RuntimeError("killed")
    assert not path.exists() and not partial_paths(path)
    assert open_demo_store(_write(path)).n_steps == 12  # and its lock was released


KILLED_WRITER = """
import os, sys
from tests.data.test_demo_store import _episode, _writer
writer = _writer(sys.argv[1])
writer.add_episode(_episode(5, 1), seed=0)
os._exit(0)  # dies as under kill -9: no commit, no cleanup (the kernel drops its lock)
"""


def _killed_writer(path):
    subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path)], cwd=PROJECT_ROOT, check=True)


def test_a_killed_writer_never_leaves_a_store_that_looks_valid(tmp_path):
    path = tmp_path / "reach-v3.zarr"
    _killed_writer(path)
    [leftover] = partial_paths(path)
    with pytest.raises(DemoStoreError, match="does not exist.*interrupted"):
        open_demo_store(path)
    with pytest.raises(DemoStoreError, match="incomplete"):
        open_demo_store(leftover)
    _write(path)  # the next run starts over and removes the dead writer's partial
    assert open_demo_store(path).n_steps == 12 and not partial_paths(path)


def test_a_second_writer_of_a_store_being_written_fails_at_once_and_leaves_the_first_writers_store_valid(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr", lengths=(3,))  # a previous run's store, being replaced
    first = _writer(path)
    first.add_episode(_episode(5, 1), seed=100)
    with pytest.raises(OutputLockedError, match=rf"store {re.escape(str(path))} is being written by another "
                                                rf"process \(pid {os.getpid()}"):
        _writer(path)
    first.add_episode(_episode(7, 2), seed=101)
    first.commit({"episodes_kept": 2})
    store = open_demo_store(path)
    verify_chunks(store)
    assert store.episode_ends.tolist() == [5, 12] and np.all(store["data/rgb/topview"][5:] == 2)
    assert not partial_paths(path)


def test_rewriting_replaces_the_old_store(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr", lengths=(5, 7))
    _write(path, lengths=(3,))
    assert open_demo_store(path).n_steps == 3


def test_a_missing_array_is_named(tmp_path):
    import shutil

    path = _write(tmp_path / "reach-v3.zarr")
    shutil.rmtree(path / "data" / "depth" / "topview")
    with pytest.raises(DemoStoreError, match="data/depth/topview is missing"):
        open_demo_store(path)


def test_a_deleted_chunk_is_detected(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    next(p for p in (path / "data" / "action" / "c" / "1").rglob("*") if p.is_file()).unlink()
    with pytest.raises(DemoStoreError, match="data/action has 2 chunk files, expected 3"):
        open_demo_store(path)


def _flip_bytes(chunk: Path, n: int = 8) -> None:
    data = bytearray(chunk.read_bytes())
    middle = len(data) // 2 - n // 2
    data[middle:middle + n] = bytes(b ^ 0xFF for b in data[middle:middle + n])
    chunk.write_bytes(bytes(data))


def _rerun_hint() -> str:
    return re.escape("delete it and rerun its stage (`dvc repro demos@reach-v3`)")


def test_a_flipped_byte_in_an_rgb_chunk_is_refused_naming_store_array_and_chunk(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    _flip_bytes(path / "data/rgb/corner2/c/1/0/0/0")
    with pytest.raises(DemoStoreError, match=rf"demo store {re.escape(str(path))}: array data/rgb/corner2, "
                                             rf"chunk c/1/0/0/0: its bytes differ .*{_rerun_hint()}"):
        open_demo_store(path)


def test_a_flipped_byte_fails_on_read_even_past_the_open_check(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    _flip_bytes(path / "data/rgb/corner2/c/1/0/0/0")
    with pytest.raises(ValueError, match="checksum"):  # zarr's crc32c codec, for any reader
        zarr.open_array(path / "data/rgb/corner2", mode="r")[:]


def test_two_swapped_action_chunk_files_are_refused(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    first, last = path / "data/action/c/0/0", path / "data/action/c/2/0"
    a, b = first.read_bytes(), last.read_bytes()
    first.write_bytes(b), last.write_bytes(a)  # each chunk is still a valid chunk, in the wrong place
    with pytest.raises(DemoStoreError, match=r"array data/action, chunk c/0/0: its bytes differ .*"
                                             r"array data/action, chunk c/2/0: its bytes differ"):
        open_demo_store(path)


def _with_a_truncated_rgb_chunk(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    chunk = path / "data/rgb/corner2/c/2/0/0/0"
    chunk.write_bytes(chunk.read_bytes()[:10])
    return path


def test_a_truncated_chunk_is_refused_naming_store_and_array(tmp_path):
    path = _with_a_truncated_rgb_chunk(tmp_path)
    with pytest.raises(DemoStoreError, match=rf"demo store {re.escape(str(path))}: array data/rgb/corner2, "
                                             rf"chunk c/2/0/0/0: .*truncated.*{_rerun_hint()}"):
        open_demo_store(path)


def test_verify_chunks_names_the_chunk_that_cannot_be_decoded(tmp_path):
    path = _with_a_truncated_rgb_chunk(tmp_path)
    store = DemoStore(path, zarr.open_group(path, mode="r"))  # past open_demo_store's check
    with pytest.raises(DemoStoreError, match=rf"demo store {re.escape(str(path))}: array data/rgb/corner2 has a "
                                             r"corrupt chunk \(chunk 2, steps 8\.\."):
        verify_chunks(store)


def test_a_store_without_chunk_hashes_is_refused(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    del zarr.open_group(path, mode="r+").attrs["chunk_sha256"]  # as written before hashes were recorded
    with pytest.raises(DemoStoreError, match=rf"records no chunk hashes .*{_rerun_hint()}"):
        open_demo_store(path)


def test_not_a_store(tmp_path):
    (tmp_path / "x.zarr").mkdir()
    with pytest.raises(DemoStoreError, match="x.zarr"):
        open_demo_store(tmp_path / "x.zarr")


def test_episodes_must_be_complete_and_aligned(tmp_path):
    writer = _writer(tmp_path / "reach-v3.zarr")
    steps = _episode(5, 1)
    steps["data/action"] = steps["data/action"][:4]
    with pytest.raises(ValueError, match="differ in length"):
        writer.add_episode(steps, seed=0)
    del steps["data/state"]
    with pytest.raises(KeyError, match="data/state"):
        writer.add_episode(steps, seed=0)
    writer.abort()
