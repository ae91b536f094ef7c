"""Measuring the tentacle in camera frames: segmentation, deflections and camera calibration."""
