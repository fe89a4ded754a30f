"""Diffusion Policy (DP, Chi et al. 2023): an image encoder trained end to end, a ResNet-18 (GroupNorm) per camera."""
