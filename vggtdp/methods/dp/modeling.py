"""Diffusion Policy's image encoder (Chi et al. 2023), trained from scratch with the policy: per camera a
ResNet-18 with GroupNorm instead of BatchNorm (BatchNorm's running statistics interact badly with the EMA
weights DP trains with), random crops in training and a center crop in evaluation, spatial-softmax
keypoints, a Linear to 64 features; the low-dimensional state is concatenated raw (normalised), as DP does.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vggtdp.methods.dp.configuration import DPConfig
from vggtdp.policies.encoders import ObservationEncoder, state_vector, window

RESNET18_WIDTHS = (64, 128, 256, 512)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
POOLS = ("spatial_softmax", "avg")


def group_norm(channels: int) -> nn.GroupNorm:
    # DP's replacement for every BatchNorm: 16 channels per group. At least one group, for the narrow
    # test networks (the real widths are all multiples of 16).
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_channels)
        self.shortcut = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                                          group_norm(out_channels))

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(out)) + self.shortcut(x))


class ResNet18GN(nn.Module):
    """ResNet-18 trunk (torchvision's layout, no pooling or classifier) with GroupNorm:
    [N, 3, H, W] -> feature map [N, widths[-1], H / 32, W / 32] (for the default four stages).

    `widths`: one entry per stage of two BasicBlocks; fewer or narrower stages only for tests."""

    def __init__(self, widths: Sequence[int] = RESNET18_WIDTHS, in_channels: int = 3):
        super().__init__()
        widths = tuple(int(w) for w in widths)
        self.stem = nn.Sequential(nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False), group_norm(widths[0]),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        stages, previous = [], widths[0]
        for i, width in enumerate(widths):
            stages.append(nn.Sequential(BasicBlock(previous, width, 1 if i == 0 else 2), BasicBlock(width, width, 1)))
            previous = width
        self.stages = nn.Sequential(*stages)
        self.out_channels = widths[-1]
        for m in self.modules():  # torchvision's initialisation (DP builds resnet18 with weights=None)
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: Tensor) -> Tensor:
        return self.stages(self.stem(images))


class SpatialSoftmax(nn.Module):
    """[N, C, h, w] -> [N, 2K]: a 1x1 conv to K keypoint maps, a softmax over each map's positions and the
    expected (x, y) under it, coordinates in [-1, 1] (robomimic's layer, which DP uses, temperature 1)."""

    def __init__(self, in_channels: int, num_keypoints: int = 32):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, 1)

    def forward(self, features: Tensor) -> Tensor:
        maps = self.keypoints(features)
        h, w = maps.shape[-2:]
        attention = maps.flatten(2).softmax(dim=-1)  # [N, K, h * w]
        ys = torch.linspace(-1.0, 1.0, h, device=maps.device, dtype=maps.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=maps.device, dtype=maps.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        expected_x = (attention * grid_x.flatten()).sum(-1)
        expected_y = (attention * grid_y.flatten()).sum(-1)
        return torch.stack([expected_x, expected_y], dim=-1).flatten(1)  # (x, y) per keypoint


class CameraEncoder(nn.Module):
    """One camera's network: ResNet18GN -> spatial softmax or global average pool -> Linear to feature_dim."""

    def __init__(self, feature_dim: int = 64, pool: str = "spatial_softmax", num_keypoints: int = 32,
                 widths: Sequence[int] = RESNET18_WIDTHS):
        super().__init__()
        if pool not in POOLS:
            raise ValueError(f"pool {pool!r}; allowed: {list(POOLS)}")
        self.backbone = ResNet18GN(widths)
        channels = self.backbone.out_channels
        if pool == "spatial_softmax":
            self.pool, pooled_dim = SpatialSoftmax(channels, num_keypoints), 2 * num_keypoints
        else:
            self.pool, pooled_dim = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten()), channels
        self.head = nn.Linear(pooled_dim, feature_dim)

    def forward(self, images: Tensor) -> Tensor:
        return self.head(self.pool(self.backbone(images)))


class DPImageEncoder(ObservationEncoder):
    """Diffusion Policy's image encoder.

    obs["rgb"] [B, To, V, H, W, 3] uint8 (as stored), or float [B, To, V, 3, H, W] in [0, 1];
    obs["proprio"] [B, To, 10] and obs["gripper"] [B, To, 1], normalised by the policy.

    Per frame and camera: crop (random in training, a different one per sample, frame and camera, as
    DP's CropRandomizer; the center in eval) to round(crop_ratio * image_size) pixels -> [0, 1] ->
    ImageNet normalisation -> that camera's CameraEncoder -> [feature_dim]. The condition is
    [camera features..., state] for every frame, flattened: output_dim = To * (V * feature_dim + state_dim).
    `share_backbone` uses one CameraEncoder (trunk and head) for all cameras, as DP's share_rgb_model.
    """

    name = "dp"
    config_class = DPConfig

    normalized_keys = ("proprio", "gripper")

    def __init__(self, config: DPConfig, *, n_views: int, n_obs_steps: int, image_size: int, state_dim: int = 11):
        super().__init__()
        self.hparams = self._config_hparams(config, n_views=n_views, n_obs_steps=n_obs_steps, image_size=image_size,
                                            state_dim=state_dim)
        feature_dim, pool, num_keypoints, crop_ratio, share_backbone, widths = (
            config.feature_dim, config.pool, config.num_keypoints, config.crop_ratio, config.share_backbone,
            tuple(config.widths))
        self.n_views, self.n_obs_steps, self.image_size = n_views, n_obs_steps, image_size
        self.state_dim, self.share_backbone = state_dim, share_backbone
        self.crop_size = max(1, int(round(crop_ratio * image_size)))
        self.output_dim = n_obs_steps * (n_views * feature_dim + state_dim)
        n_networks = 1 if share_backbone else n_views
        self.cameras = nn.ModuleList(CameraEncoder(feature_dim, pool, num_keypoints, widths)
                                     for _ in range(n_networks))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN)[:, None, None], persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD)[:, None, None], persistent=False)

    @classmethod
    def from_config(cls, config, n_obs_steps, data):
        rgb = data.arrays["rgb"]  # [N, V, H, W, 3]
        return cls(config, n_views=rgb.shape[1], n_obs_steps=n_obs_steps, image_size=rgb.shape[2])

    def crop(self, images: Tensor) -> Tensor:
        """[..., H, W, C] -> [..., c, c, C], c = crop_size: an independent uniformly random window per
        image in training mode, the center window (torchvision's center_crop) in eval mode."""
        lead, (h, w, channels) = images.shape[:-3], images.shape[-3:]
        flat = images.reshape(-1, h, w, channels)
        n, c, device = flat.shape[0], self.crop_size, images.device
        if self.training:
            top = torch.randint(0, h - c + 1, (n,), device=device)
            left = torch.randint(0, w - c + 1, (n,), device=device)
        else:
            top = torch.full((n,), int(round((h - c) / 2)), device=device)
            left = torch.full((n,), int(round((w - c) / 2)), device=device)
        offsets = torch.arange(c, device=device)
        rows, cols = (top[:, None] + offsets)[:, :, None], (left[:, None] + offsets)[:, None, :]
        crops = flat[torch.arange(n, device=device)[:, None, None], rows, cols]
        return crops.reshape(*lead, c, c, channels)

    def preprocess(self, rgb: Tensor) -> Tensor:
        """obs["rgb"] -> cropped, ImageNet-normalised float images [B, To, V, 3, c, c]."""
        if rgb.dtype == torch.uint8:
            layout, images = "[B, To, V, H, W, 3]", rgb
        else:
            layout, images = "[B, To, V, 3, H, W]", rgb.movedim(-3, -1)  # crop channels-last, as uint8
        expected = (self.n_views, self.image_size, self.image_size, 3)
        if images.ndim != 6 or tuple(images.shape[2:]) != expected:
            raise ValueError(f"obs['rgb'] ({rgb.dtype}) must be {layout} with V={self.n_views}, "
                             f"H=W={self.image_size}, got {tuple(rgb.shape)}")
        images = self.crop(images).movedim(-1, -3).to(self.mean.dtype)  # crop first: fewer pixels to convert
        if rgb.dtype == torch.uint8:
            images = images / 255.0
        return (images - self.mean) / self.std

    def encode(self, obs, with_aux=True):
        images = self.preprocess(window(obs, "rgb", self.n_obs_steps))  # [B, To, V, 3, c, c]
        batch = images.shape[0]
        if self.share_backbone:
            features = self.cameras[0](images.flatten(0, 2)).reshape(batch, self.n_obs_steps, -1)
        else:
            features = torch.cat([camera(images[:, :, v].flatten(0, 1)).reshape(batch, self.n_obs_steps, -1)
                                  for v, camera in enumerate(self.cameras)], dim=-1)
        state = state_vector(obs, self.normalized_keys, self.n_obs_steps, self.state_dim)
        return torch.cat([features, state.to(features.dtype)], dim=-1).flatten(1), {}
