"""Segmentation of habitat-forming organisms from mosaic + DEM (uNet, uNet-RGBD, wNet)."""
