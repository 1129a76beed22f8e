"""Calibration: patterns, boards, feature matching, intrinsics, extrinsics, bundle adjustment."""
