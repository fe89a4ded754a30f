"""The 1D U-Net maps a noisy action sequence to one of the same shape, and listens to its inputs."""

import pytest
import torch

from vggtdp.policies.unet import ConditionalUnet1D


@pytest.fixture(scope="module")
def unet():
    torch.manual_seed(0)
    return ConditionalUnet1D(input_dim=4, global_cond_dim=24, diffusion_step_embed_dim=32,
                             down_dims=(64, 128, 256))


def test_horizon_16_with_three_levels_keeps_the_shape(unet):
    sample = torch.randn(3, 16, 4)
    out = unet(sample, torch.tensor([0, 50, 99]), torch.randn(3, 24))
    assert out.shape == (3, 16, 4)
    assert torch.isfinite(out).all()


def test_output_depends_on_the_global_condition(unet):
    sample, step = torch.randn(2, 16, 4), torch.tensor([10, 10])
    a = unet(sample, step, torch.zeros(2, 24))
    b = unet(sample, step, torch.ones(2, 24))
    assert (a - b).abs().mean() > 1e-3


def test_output_depends_on_the_diffusion_step(unet):
    sample, cond = torch.randn(2, 16, 4), torch.randn(2, 24)
    assert (unet(sample, 1, cond) - unet(sample, 90, cond)).abs().mean() > 1e-3


def test_an_int_step_is_broadcast_to_the_batch(unet):
    sample, cond = torch.randn(2, 16, 4), torch.randn(2, 24)
    torch.testing.assert_close(unet(sample, 7, cond), unet(sample, torch.tensor([7, 7]), cond))


def test_batch_elements_are_independent(unet):
    sample, cond, step = torch.randn(2, 16, 4), torch.randn(2, 24), torch.tensor([5, 60])
    together = unet(sample, step, cond)
    alone = unet(sample[1:], step[1:], cond[1:])
    torch.testing.assert_close(together[1:], alone, atol=1e-5, rtol=1e-5)


def test_refuses_a_horizon_the_downsamplings_cannot_halve(unet):
    with pytest.raises(ValueError, match="multiple of 4"):
        unet(torch.randn(1, 10, 4), 0, torch.randn(1, 24))


def test_refuses_a_wrong_condition_size(unet):
    with pytest.raises(ValueError, match="global_cond"):
        unet(torch.randn(1, 16, 4), 0, torch.randn(1, 23))
