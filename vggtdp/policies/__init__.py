"""Diffusion policies: the method, separate from the task data. One DiffusionPolicy (1D FiLM U-Net + DDIM,
normalizer inside) with a swappable observation encoder, one per method (vggtdp/methods/<name>/modeling.py)."""
