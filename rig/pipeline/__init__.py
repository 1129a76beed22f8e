"""The whole loop as resumable stages: intrinsics, extrinsics, SLAT, plan, apply, verify."""
