"""Min-max normalisation to [-1, 1]: exact inverse, constant dims to 0, saved with the state_dict."""

import numpy as np
import pytest
import torch

from vggtdp.policies.normalizer import MinMaxNormalizer, NormalizerDict, NotFittedError


def data():
    torch.manual_seed(0)
    x = torch.randn(50, 3) * torch.tensor([1.0, 10.0, 0.01]) + torch.tensor([0.0, 5.0, -2.0])
    return torch.cat([x, torch.full((50, 1), 0.7)], dim=1)  # last dim constant


def test_maps_each_dimension_min_to_minus_one_and_max_to_one():
    x = data()
    y = MinMaxNormalizer().fit(x).normalize(x)
    torch.testing.assert_close(y[:, :3].min(0).values, -torch.ones(3))
    torch.testing.assert_close(y[:, :3].max(0).values, torch.ones(3))


def test_unnormalize_inverts_normalize():
    x = data()
    norm = MinMaxNormalizer().fit(x)
    torch.testing.assert_close(norm.unnormalize(norm.normalize(x)), x)


def test_constant_dimensions_map_to_zero_and_still_round_trip():
    x = data()
    norm = MinMaxNormalizer().fit(x)
    assert torch.equal(norm.normalize(x)[:, 3], torch.zeros(50))
    # an unseen value of a constant dim is shifted, not blown up by a huge scale
    probe = x[:1].clone()
    probe[0, 3] = 0.8
    assert norm.normalize(probe)[0, 3].item() == pytest.approx(0.1, abs=1e-6)
    torch.testing.assert_close(norm.unnormalize(norm.normalize(probe)), probe)


def test_fits_over_all_leading_axes_and_accepts_numpy():
    x = data().reshape(5, 10, 4)
    from_tensor = MinMaxNormalizer().fit(x)
    from_numpy = MinMaxNormalizer().fit(x.numpy().astype(np.float64))
    assert from_tensor.dim == 4
    torch.testing.assert_close(from_tensor.normalize(x), from_numpy.normalize(x))


def test_stats_are_saved_and_loaded_through_the_state_dict():
    x = data()
    fitted = MinMaxNormalizer().fit(x)
    fresh = MinMaxNormalizer()
    fresh.load_state_dict(fitted.state_dict())
    assert fresh.is_fitted
    torch.testing.assert_close(fresh.normalize(x), fitted.normalize(x))


def test_refuses_to_work_before_fit():
    with pytest.raises(NotFittedError, match="before fit"):
        MinMaxNormalizer().normalize(torch.zeros(2, 3))
    with pytest.raises(NotFittedError, match="before fit"):
        MinMaxNormalizer().unnormalize(torch.zeros(2, 3))


def test_refuses_inputs_of_another_width_and_bad_data():
    norm = MinMaxNormalizer().fit(data())
    with pytest.raises(ValueError, match="fitted on 4 dims"):
        norm.normalize(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="NaN"):
        MinMaxNormalizer().fit(torch.tensor([[0.0], [float("nan")]]))


def test_normalizer_dict_keeps_one_normalizer_per_field_and_reloads_into_an_empty_one():
    fields = {"action": torch.rand(20, 4) * 2 - 1, "proprio": torch.randn(20, 10)}
    fitted = NormalizerDict().fit(fields)
    fresh = NormalizerDict()
    fresh.load_state_dict(fitted.state_dict())
    assert sorted(fresh.keys()) == ["action", "proprio"]
    for key, x in fields.items():
        torch.testing.assert_close(fresh.normalize(key, x), fitted.normalize(key, x))
    with pytest.raises(NotFittedError, match="no field 'gripper'"):
        fresh.normalize("gripper", torch.zeros(1, 1))
