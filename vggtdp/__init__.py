"""vggtdp: VGGT-DP and its baselines on MetaWorld, as a reproducible DVC pipeline."""

__version__ = "0.1.0"
