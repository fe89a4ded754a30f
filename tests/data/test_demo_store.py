import numpy as np
import pytest

from vggtdp.data.demo_store import (DemoStoreError, DemoStoreWriter, open_demo_store, partial_path,
                                    verify_chunks)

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
    assert not partial_path(store.path).exists()


def test_a_failing_writer_leaves_nothing(tmp_path):
    path = tmp_path / "reach-v3.zarr"
    with pytest.raises(RuntimeError):
        with _writer(path) as writer:
            writer.add_episode(_episode(5, 1), seed=0)
            raise RuntimeError("killed")
    assert not path.exists() and not partial_path(path).exists()


def test_a_killed_writer_never_leaves_a_store_that_looks_valid(tmp_path):
    path = tmp_path / "reach-v3.zarr"
    writer = _writer(path)
    writer.add_episode(_episode(5, 1), seed=0)  # then the process dies: no commit, no cleanup
    with pytest.raises(DemoStoreError, match="does not exist.*interrupted"):
        open_demo_store(path)
    with pytest.raises(DemoStoreError, match="incomplete"):
        open_demo_store(partial_path(path))
    _write(path)  # the next run starts over and cleans up
    assert open_demo_store(path).n_steps == 12 and not partial_path(path).exists()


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


def test_a_corrupt_chunk_is_detected(tmp_path):
    path = _write(tmp_path / "reach-v3.zarr")
    chunk = sorted((path / "data" / "rgb" / "corner2" / "c").rglob("*"))[-1]
    chunk.write_bytes(chunk.read_bytes()[:10])
    store = open_demo_store(path)
    with pytest.raises(DemoStoreError, match="data/rgb/corner2 has a corrupt chunk"):
        verify_chunks(store)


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
