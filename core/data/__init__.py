"""Datasets: ROI crops along the track, FishyRails pasting, readers, generators.

Submodules are imported on use (``from core.data.crops import cut_crop``); this package file keeps
imports light so that the CLI starts fast.
"""
