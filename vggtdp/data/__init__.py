"""Datasets on disk: demo stores (zarr) and their generation."""
