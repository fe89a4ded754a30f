"""3D Diffusion Policy (DP3, Ze et al. 2024): a point-cloud encoder on the demos' point clouds."""
