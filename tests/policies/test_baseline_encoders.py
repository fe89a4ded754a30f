"""The baselines' encoders: Diffusion Policy's per-camera GroupNorm ResNet-18 with random crops, and
DP3's order-invariant PointNet. Each gives a condition of the documented size, trains end to end, and
lets a diffusion policy memorise a demo whose actions can only be read from its images / points."""

import math

import pytest
import torch
from torch import nn

from vggtdp import methods
from vggtdp.methods.dp.modeling import CameraEncoder, DPImageEncoder, ResNet18GN, SpatialSoftmax
from vggtdp.methods.dp3.modeling import DP3PointEncoder
from vggtdp.policies.diffusion import DiffusionPolicy, policy_from_hparams
from vggtdp.policies.encoders import build_obs_encoder

B, TO, V, SIZE, P = 2, 2, 2, 56, 128


def state(batch=B, generator=None):
    return {"proprio": torch.randn(batch, TO, 10, generator=generator),
            "gripper": torch.rand(batch, TO, 1, generator=generator)}


def image_obs(batch=B, size=SIZE, views=V, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (batch, TO, views, size, size, 3), generator=g, dtype=torch.uint8)
    return {"rgb": rgb, **state(batch, g)}


def point_obs(batch=B, channels=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"point_cloud": torch.randn(batch, TO, P, channels, generator=g), **state(batch, g)}


def dp_encoder(**overrides) -> DPImageEncoder:
    torch.manual_seed(0)
    kwargs = dict(n_views=V, n_obs_steps=TO, image_size=SIZE)
    kwargs.update(overrides)
    return DPImageEncoder.of(**kwargs)


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def backward_through(cond: torch.Tensor) -> None:
    # A random projection: every output dimension (and so every path) gets a nonzero gradient.
    (cond * torch.randn(cond.shape, generator=torch.Generator().manual_seed(1))).sum().backward()


def zero_grad_names(module: nn.Module) -> list[str]:
    return [name for name, p in module.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]


class TestResNet18GN:
    def test_has_resnet18s_parameter_count_with_groupnorm_in_place_of_every_batchnorm(self):
        net = ResNet18GN()
        # torchvision's resnet18 without its fc layer: 11,689,512 - 513,000. GroupNorm has the same
        # per-channel weight and bias as BatchNorm (no running statistics, which are buffers anyway).
        assert n_params(net) == 11_176_512
        assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in net.modules())
        norms = [m for m in net.modules() if isinstance(m, nn.GroupNorm)]
        convs = [m for m in net.modules() if isinstance(m, nn.Conv2d)]
        assert len(norms) == len(convs) == 20  # stem + 16 block convs + 3 downsampling shortcuts
        assert all(m.num_groups == m.num_channels // 16 for m in norms)

    def test_returns_the_stride_32_feature_map(self):
        assert ResNet18GN()(torch.randn(1, 3, 64, 64)).shape == (1, 512, 2, 2)

    def test_spatial_softmax_gives_the_expected_position_of_each_keypoint(self):
        pool = SpatialSoftmax(1, num_keypoints=1)
        nn.init.ones_(pool.keypoints.weight)
        nn.init.zeros_(pool.keypoints.bias)
        features = torch.zeros(1, 1, 5, 9)
        features[0, 0, 4, 0] = 100.0  # all the mass at the bottom-left corner
        torch.testing.assert_close(pool(features), torch.tensor([[-1.0, 1.0]]))  # (x, y)
        assert pool(torch.zeros(1, 1, 5, 9)).abs().max() < 1e-6  # uniform map: the center

    def test_camera_encoder_pools_to_the_feature_dim_either_way(self):
        images = torch.randn(3, 3, 40, 40)
        for pool in ("spatial_softmax", "avg"):
            assert CameraEncoder(feature_dim=8, pool=pool, widths=(16, 32)).eval()(images).shape == (3, 8)
        with pytest.raises(ValueError, match="pool"):
            CameraEncoder(pool="max")


class TestDPImageEncoder:
    def test_condition_is_every_cameras_feature_plus_the_raw_state_per_frame(self):
        enc = dp_encoder()
        assert enc.output_dim == TO * (V * 64 + 11)
        obs = image_obs()
        cond, aux = enc.encode(obs)
        assert cond.shape == (B, enc.output_dim) and aux == {}
        # DP concatenates the normalised low-dim obs as they are, after the camera features
        per_frame = cond.reshape(B, TO, -1)
        torch.testing.assert_close(per_frame[..., V * 64:], torch.cat([obs["proprio"], obs["gripper"]], -1))
        assert enc.normalized_keys == ("proprio", "gripper")

    def test_accepts_float_channels_first_images_in_0_1_like_uint8(self):
        enc, obs = dp_encoder().eval(), image_obs()
        as_float = dict(obs, rgb=obs["rgb"].permute(0, 1, 2, 5, 3, 4).float() / 255)
        torch.testing.assert_close(enc(as_float), enc(obs))

    def test_gradients_reach_every_parameter_of_each_cameras_own_network(self):
        enc = dp_encoder().train()
        assert len(enc.cameras) == V
        backward_through(enc(image_obs()))
        assert zero_grad_names(enc) == []

    def test_a_shared_backbone_is_one_network_for_all_cameras(self):
        separate, shared = dp_encoder(), dp_encoder(share_backbone=True)
        assert len(shared.cameras) == 1 and n_params(separate) == V * n_params(shared)
        cond = shared(image_obs())
        assert cond.shape == (B, shared.output_dim)
        backward_through(cond)
        assert zero_grad_names(shared) == []

    def test_crops_a_random_window_per_image_in_training_and_the_center_in_eval(self):
        enc = dp_encoder()
        c = enc.crop_size
        assert c == round(0.9 * SIZE)
        # every pixel holds its own (row, column): a crop shows where it was taken
        rows, cols = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing="ij")
        image = torch.stack([rows, cols, torch.zeros_like(rows)], dim=-1).to(torch.uint8)
        images = image.expand(16, TO, V, SIZE, SIZE, 3)

        def corners(crops):
            # each crop is a contiguous c x c window of the original image
            top, left = crops[..., 0, 0, 0].long(), crops[..., 0, 0, 1].long()
            assert (crops[..., 0].long() == top[..., None, None] + torch.arange(c)[:, None]).all()
            assert (crops[..., 1].long() == left[..., None, None] + torch.arange(c)[None, :]).all()
            return top, left

        top, left = corners(enc.train().crop(images))
        assert top.shape == (16, TO, V)
        assert ((top >= 0) & (top <= SIZE - c) & (left >= 0) & (left <= SIZE - c)).all()
        windows = {(t, l) for t, l in zip(top.flatten().tolist(), left.flatten().tolist())}
        assert len(windows) > 20  # 64 draws from 49 windows: independent per sample, frame and view

        enc.eval()
        top, left = corners(enc.crop(images))
        center = (SIZE - c) // 2
        assert (top == center).all() and (left == center).all()
        assert torch.equal(enc.crop(images), enc.crop(images))

    def test_training_encodes_the_same_image_differently_and_eval_deterministically(self):
        enc = dp_encoder()
        obs = image_obs(batch=1)
        twice = {k: v.expand(2, *v.shape[1:]) for k, v in obs.items()}  # the same sample twice
        enc.train()
        train_cond = enc(twice)
        assert not torch.allclose(train_cond[0], train_cond[1])
        enc.eval()
        eval_cond = enc(twice)
        torch.testing.assert_close(eval_cond[0], eval_cond[1])
        torch.testing.assert_close(enc(twice), eval_cond)

    def test_refuses_images_of_another_size_or_view_count(self):
        with pytest.raises(ValueError, match="H=W=56"):
            dp_encoder().encode(image_obs(size=48))
        with pytest.raises(ValueError, match="V=2"):
            dp_encoder().encode(image_obs(views=3))


class TestDP3PointEncoder:
    def test_condition_is_the_point_feature_plus_the_state_feature_per_frame(self):
        enc = DP3PointEncoder.of(n_obs_steps=TO)
        assert enc.output_dim == TO * (64 + 64)
        cond, aux = enc.encode(point_obs())
        assert cond.shape == (B, enc.output_dim) and aux == {}
        assert enc.normalized_keys == ("proprio", "gripper")

    def test_is_dp3s_pointnet_layout(self):
        enc = DP3PointEncoder.of(n_obs_steps=TO)
        linears = [m for m in enc.point_mlp if isinstance(m, nn.Linear)]
        assert [(m.in_features, m.out_features) for m in linears] == [(3, 64), (64, 128), (128, 256)]
        assert sum(isinstance(m, nn.LayerNorm) for m in enc.point_mlp) == 3
        assert isinstance(enc.projection[1], nn.LayerNorm) and enc.projection[0].in_features == 256
        assert [m.out_features for m in enc.state_mlp if isinstance(m, nn.Linear)] == [64, 64]

    def test_gradients_reach_every_parameter(self):
        enc = DP3PointEncoder.of(n_obs_steps=TO)
        backward_through(enc(point_obs()))
        assert zero_grad_names(enc) == []

    def test_the_order_of_the_points_does_not_matter(self):
        enc, obs = DP3PointEncoder.of(n_obs_steps=TO), point_obs()
        shuffled = dict(obs, point_cloud=obs["point_cloud"][:, :, torch.randperm(P)])
        torch.testing.assert_close(enc(shuffled), enc(obs))

    def test_ignores_colours_unless_use_rgb(self):
        obs = point_obs(channels=6)
        recoloured = dict(obs, point_cloud=torch.cat([obs["point_cloud"][..., :3],
                                                      torch.rand(B, TO, P, 3)], dim=-1))
        xyz_only = DP3PointEncoder.of(n_obs_steps=TO)
        assert torch.equal(xyz_only(recoloured), xyz_only(obs))
        torch.testing.assert_close(xyz_only(obs), xyz_only(dict(obs, point_cloud=obs["point_cloud"][..., :3])))
        with_rgb = DP3PointEncoder.of(n_obs_steps=TO, use_rgb=True)
        assert not torch.allclose(with_rgb(recoloured), with_rgb(obs))
        with pytest.raises(ValueError, match="xyzrgb"):
            with_rgb(point_obs(channels=3))

    def test_normalize_points_asks_the_policy_to_normalise_the_cloud(self):
        assert DP3PointEncoder.of(n_obs_steps=TO, normalize_points=True).normalized_keys == (
            "point_cloud", "proprio", "gripper")


def test_both_are_registered_and_rebuilt_from_their_hparams():
    assert methods.get("dp").encoder_class() is DPImageEncoder and methods.get("dp3").encoder_class() is DP3PointEncoder
    for enc in (dp_encoder(widths=(16, 32)), DP3PointEncoder.of(n_obs_steps=TO, use_rgb=True)):
        rebuilt = build_obs_encoder(enc.name, enc.hparams)
        assert type(rebuilt) is type(enc) and rebuilt.hparams == enc.hparams
        assert rebuilt.state_dict().keys() == enc.state_dict().keys()


# ---- overfitting one demo -----------------------------------------------------------------------
H, TA, LENGTH = 8, 4, 24


def windows_of(obs_per_frame: dict, action: torch.Tensor) -> dict:
    """Training windows over one demo, edges padded by repetition as in Diffusion Policy's sampler."""
    def frames(start, n):
        return torch.arange(start, start + n).clamp(0, LENGTH - 1)

    starts = range(-(TO - 1), LENGTH - H + TA)
    return {"obs": {k: torch.stack([v[frames(i, TO)] for i in starts]) for k, v in obs_per_frame.items()},
            "action": torch.stack([action[frames(i, H)] for i in starts])}


def overfit(encoder, obs_per_frame, action, steps):
    """Train a small DiffusionPolicy on the demo -> (loss history, MAE of the predicted executed actions,
    MAE of always predicting the demo's mean action)."""
    torch.manual_seed(0)
    policy = DiffusionPolicy(encoder, horizon=H, n_obs_steps=TO, n_action_steps=TA, down_dims=(16, 32),
                             diffusion_step_embed_dim=16, prediction_type="sample")
    # the robot state is constant: the actions can only be read from the images or points
    policy.fit_normalizer({"action": action, **{k: obs_per_frame[k] for k in ("proprio", "gripper")}})
    windows = windows_of(obs_per_frame, action)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=1e-6)
    history = []
    for _ in range(steps):
        loss = policy.compute_loss(windows)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(loss.item())
    policy.eval()
    predicted = policy.predict_action(windows["obs"], generator=torch.Generator().manual_seed(0))["action"]
    executed = windows["action"][:, TO - 1:TO - 1 + TA]
    # and the policy comes back from its hparams (what a checkpoint stores)
    assert policy_from_hparams(policy.hparams).obs_encoder.hparams == encoder.hparams
    return history, (predicted - executed).abs().mean().item(), (executed - action.mean(0)).abs().mean().item()


def actions_from(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """[LENGTH] coordinates in [0, 1] -> actions [LENGTH, 4] in [-1, 1]."""
    return torch.stack([2 * u - 1, 2 * v - 1, torch.sin(math.pi * u), torch.cos(math.pi * v)], dim=-1)


def constant_state():
    return {"proprio": torch.zeros(LENGTH, 10), "gripper": torch.ones(LENGTH, 1)}


def test_dp_memorises_a_demo_whose_actions_follow_a_bright_square():
    size, square = 32, 6
    s = torch.linspace(0, 1, LENGTH)
    x = (2 + 22 * s).round().long()
    y = (2 + 22 * s ** 2).round().long()
    rgb = torch.full((LENGTH, 1, size, size, 3), 20, dtype=torch.uint8)
    rgb[:, 0, 13:19, 13:19, 0] = 255  # a fixed red marker, under the white square when they meet
    for t in range(LENGTH):
        rgb[t, 0, y[t]:y[t] + square, x[t]:x[t] + square] = 255
    # Random crops shift the whole image by up to 3 px, so the square's absolute position is uncertain
    # by that much (MAE ~0.08 without the marker); its position relative to the marker is not.
    action = actions_from((x - 2) / 22, (y - 2) / 22)
    # a small ResNet (two stages) keeps a 4 x 4 map for the keypoints on 29 px crops
    encoder = DPImageEncoder.of(n_views=1, n_obs_steps=TO, image_size=size, feature_dim=16, num_keypoints=8,
                             widths=(16, 32))
    history, error, baseline = overfit(encoder, {"rgb": rgb, **constant_state()}, action, steps=200)
    assert sum(history[-20:]) < sum(history[:20]) / 5
    assert baseline > 0.3  # always predicting the mean action would be far off
    assert error < 0.1, error


def test_dp3_memorises_a_demo_whose_actions_follow_the_point_clouds_centroid():
    g = torch.Generator().manual_seed(0)
    s = torch.linspace(0, 1, LENGTH)
    centroid = torch.stack([torch.cos(math.pi * s), torch.sin(math.pi * s), s], dim=-1)  # [LENGTH, 3]
    cloud = centroid[:, None, :] + 0.1 * torch.randn(LENGTH, 32, 3, generator=g)  # a fresh blob every frame
    action = actions_from(s, s ** 2)
    encoder = DP3PointEncoder.of(n_obs_steps=TO)
    history, error, baseline = overfit(encoder, {"point_cloud": cloud, **constant_state()}, action, steps=200)
    assert sum(history[-20:]) < sum(history[:20]) / 5
    assert baseline > 0.3
    assert error < 0.1, error
