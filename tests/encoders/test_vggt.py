"""The aggregator must be the published VGGT one: same parameter names and shapes as the official
checkpoint, same numbers as the reference implementation, and a loader that refuses any mismatch."""

import json
import os
from pathlib import Path

import pytest
import torch

from tests.conftest import TINY_AGGREGATOR
from vggtdp.encoders.vggt import (
    PRESETS,
    CheckpointMismatchError,
    build_aggregator,
    count_parameters,
    file_sha256,
    load_official_checkpoint,
    preset_config,
    resolve_checkpoint,
)


TINY_CONV = TINY_AGGREGATOR


# Copied from shared/fixtures/vggt (their README says how they were made), so a fresh clone checks fidelity.
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "vggt"


def _official_layout(module) -> dict:
    """A state_dict as the official model.pt stores it: aggregator.* plus head tensors."""
    state = {"aggregator." + k: v.clone() for k, v in module.state_dict().items()}
    state["camera_head.trunk.0.norm1.weight"] = torch.ones(8)
    state["depth_head.scratch.output_conv2.0.bias"] = torch.zeros(4)
    return state


def test_vggt_1b_preset_has_exactly_the_official_parameter_names_and_shapes():
    expected = json.loads((FIXTURES / "aggregator_1b_keys.json").read_text())
    with torch.device("meta"):  # 909M parameters: nothing is allocated
        module = build_aggregator(preset_config("vggt-1b"))
    ours = {"aggregator." + name: list(t.shape) for name, t in module.state_dict().items()}
    assert set(ours) == set(expected["keys"])
    assert ours == expected["keys"]
    assert count_parameters(module) == expected["num_parameters"] == 909_112_320


@pytest.mark.parametrize("name", ["tiny_dinov2", "tiny_conv"])
def test_loaded_fixture_checkpoint_reproduces_reference_layer_outputs(name):
    expected = torch.load(FIXTURES / f"{name}.expected.pt", weights_only=True)
    module = build_aggregator(expected["config"]).eval()
    report = load_official_checkpoint(module, FIXTURES / f"{name}.checkpoint.pt")
    assert report["loaded"] == len(module.state_dict())
    assert report["skipped"] == 2  # the camera_head / depth_head keys

    with torch.no_grad():
        layers, patch_start_idx = module(expected["images"])

    assert patch_start_idx == expected["patch_start_idx"] == 5
    assert len(layers) == len(expected["layers"]) == expected["config"]["depth"]
    for ours, reference in zip(layers, expected["layers"]):
        assert ours.dtype == torch.float32 and ours.shape == reference.shape
        torch.testing.assert_close(ours, reference, atol=1e-4, rtol=0)


def test_num_layers_and_last_only_give_the_same_outputs():
    expected = torch.load(FIXTURES / "tiny_conv.expected.pt", weights_only=True)
    module = build_aggregator(expected["config"]).eval()
    load_official_checkpoint(module, FIXTURES / "tiny_conv.checkpoint.pt")
    with torch.no_grad():
        layers, _ = module(expected["images"], num_layers=2)
        (last,), _ = module(expected["images"], last_only=True)
    assert len(layers) == 2
    torch.testing.assert_close(layers[1], expected["layers"][1], atol=1e-4, rtol=0)
    torch.testing.assert_close(last, expected["layers"][-1], atol=1e-4, rtol=0)


def test_presets_and_their_sizes():
    assert set(PRESETS) >= {"vggt-1b", "cpu-small"}
    small = build_aggregator(preset_config("cpu-small"))
    assert count_parameters(small) == 4_137_280
    copy = preset_config("cpu-small")
    copy["depth"] = 1
    assert PRESETS["cpu-small"]["depth"] == 4  # preset_config hands out a copy
    with pytest.raises(ValueError, match="'vggt-2b'.*allowed"):
        preset_config("vggt-2b")


class TestCheckpointRefusals:
    """Any difference between file and model is an error naming the key, never a silent partial load."""

    @pytest.fixture
    def module(self):
        return build_aggregator(TINY_CONV)

    def _save(self, tmp_path, state):
        path = tmp_path / "model.pt"
        torch.save(state, path)
        return path

    def test_missing_tensor(self, module, tmp_path):
        state = _official_layout(module)
        del state["aggregator.frame_blocks.1.attn.q_norm.weight"]
        path = self._save(tmp_path, state)
        with pytest.raises(CheckpointMismatchError, match=r"missing: aggregator\.frame_blocks\.1\.attn\.q_norm\.weight") as err:
            load_official_checkpoint(module, path)
        assert str(path) in str(err.value)

    def test_extra_aggregator_tensor(self, module, tmp_path):
        state = _official_layout(module)
        state["aggregator.frame_blocks.7.norm1.weight"] = torch.ones(32)
        with pytest.raises(CheckpointMismatchError, match=r"unexpected: aggregator\.frame_blocks\.7\.norm1\.weight"):
            load_official_checkpoint(module, self._save(tmp_path, state))

    def test_misshaped_tensor_names_both_shapes(self, module, tmp_path):
        state = _official_layout(module)
        state["aggregator.camera_token"] = torch.zeros(1, 2, 1, 48)
        with pytest.raises(CheckpointMismatchError,
                           match=r"aggregator\.camera_token: checkpoint \(1, 2, 1, 48\) vs model \(1, 2, 1, 32\)"):
            load_official_checkpoint(module, self._save(tmp_path, state))

    def test_module_is_untouched_after_a_refusal(self, module, tmp_path):
        before = {k: v.clone() for k, v in module.state_dict().items()}
        state = {k: torch.randn_like(v) for k, v in _official_layout(module).items()}
        del state["aggregator.register_token"]
        with pytest.raises(CheckpointMismatchError):
            load_official_checkpoint(module, self._save(tmp_path, state))
        for k, v in module.state_dict().items():
            assert torch.equal(v, before[k])

    def test_missing_file_names_the_path_and_the_param(self, module, tmp_path):
        path = tmp_path / "nowhere" / "model.pt"
        with pytest.raises(FileNotFoundError, match="encoder.checkpoint") as err:
            load_official_checkpoint(module, path)
        assert str(path) in str(err.value)


def test_safetensors_round_trip(tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(0)
    source = build_aggregator(TINY_CONV).eval()
    path = tmp_path / "model.safetensors"
    save_file(_official_layout(source), str(path))

    torch.manual_seed(1)
    target = build_aggregator(TINY_CONV).eval()
    report = load_official_checkpoint(target, path)
    assert report == {"path": str(path), "loaded": len(source.state_dict()), "skipped": 2}
    for k, v in source.state_dict().items():
        assert torch.equal(target.state_dict()[k], v)
    images = torch.rand(1, 2, 3, 28, 28)
    with torch.no_grad():
        assert torch.equal(source(images)[0][-1], target(images)[0][-1])


def test_image_size_must_be_a_multiple_of_14():
    module = build_aggregator(TINY_CONV)
    with pytest.raises(ValueError, match=r"multiples of the patch size 14.*H=30, W=28"):
        module(torch.rand(1, 1, 3, 30, 28))


def test_output_layout_for_several_frames():
    module = build_aggregator(TINY_CONV).eval()
    with torch.no_grad():
        layers, start = module(torch.rand(2, 3, 3, 28, 42))
    assert start == 5 and len(layers) == 2
    assert layers[0].shape == (2, 3, 5 + 2 * 3, 64)


def test_first_frame_gets_its_own_camera_token_slot():
    torch.manual_seed(0)
    module = build_aggregator(TINY_CONV).eval()
    with torch.no_grad():
        module.camera_token[:, 1] += 1.0  # make the "other frames" slot distinguishable
        same = torch.rand(1, 1, 3, 28, 28).expand(1, 2, 3, 28, 28)
        frame_out = module(same)[0][0][..., :32]  # frame attention sees no other frame
    assert not torch.allclose(frame_out[0, 0], frame_out[0, 1])


class TestConfigErrors:
    def test_unknown_key_is_named(self):
        with pytest.raises(ValueError, match="embed_dimm"):
            build_aggregator({**TINY_CONV, "embed_dimm": 32})

    def test_missing_key_is_named(self):
        config = dict(TINY_CONV)
        del config["depth"]
        with pytest.raises(ValueError, match="missing.*depth"):
            build_aggregator(config)

    def test_bad_patch_embed_lists_the_choices(self):
        with pytest.raises(ValueError, match=r"'patch_embed' is 'resnet'.*dinov2.*conv"):
            build_aggregator({**TINY_CONV, "patch_embed": "resnet"})

    def test_dinov2_needs_its_own_sizes(self):
        with pytest.raises(ValueError, match="patch_embed_depth"):
            build_aggregator({**TINY_CONV, "patch_embed": "dinov2", "patch_embed_dim": 32, "patch_embed_heads": 2})

    @pytest.mark.parametrize("key,value", [("depth", 0), ("num_heads", 3), ("img_size", 30), ("mlp_ratio", -1)])
    def test_bad_values_are_named(self, key, value):
        with pytest.raises(ValueError, match=key):
            build_aggregator({**TINY_CONV, key: value})


class TestResolveCheckpoint:
    def test_existing_local_path_is_returned(self, tmp_path):
        path = tmp_path / "model.pt"
        path.write_bytes(b"x")
        assert resolve_checkpoint(str(path)) == path

    def test_missing_local_path(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="encoder.checkpoint"):
            resolve_checkpoint(str(tmp_path / "absent.pt"))

    def test_unreachable_hub_says_what_to_do(self, monkeypatch):
        import huggingface_hub

        def offline(**kwargs):
            raise OSError("network is unreachable")

        monkeypatch.setattr(huggingface_hub, "hf_hub_download", offline)
        with pytest.raises(RuntimeError, match=r"could not reach the hub.*encoder\.checkpoint"):
            resolve_checkpoint(None)


def test_file_sha256_matches_hashlib(tmp_path):
    import hashlib

    path = tmp_path / "blob.bin"
    data = os.urandom(3 * 1024 + 5)
    path.write_bytes(data)
    assert file_sha256(path, chunk_size=1024) == hashlib.sha256(data).hexdigest()
