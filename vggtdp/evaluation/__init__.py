"""Closed-loop evaluation: rollouts, the top-k protocol over training seeds, viewpoint perturbation."""
