"""What a distributed node needs from the filtering model, as plain functions on Gaussians.

The node is generic: it never looks inside a camera block. A :class:`FilterModel` supplies the
block sizes, the clique prior at the start, each observation's evidence (a Gaussian factor over
``M`` and the observing camera, computed from the node's own prior marginal over those blocks,
i.e. the linearisation point), the local prediction and roll-up (paper eq. 13), and the readout
of a camera pose. ``track.distributed.slat_model`` implements it on the centralised SLAT code;
the tests use a small linear model with exact answers.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from track.distributed.gaussian import Canonical

__all__ = ["FilterModel"]


class FilterModel(Protocol):
    def dim(self, var: str) -> int:
        """Size of block ``var`` ("M" or a camera name)."""

    def has_state(self, camera: str) -> bool:
        """False for a camera whose pose is fixed (the gauge): its evidence is over M only.
        Optional; nodes assume True when a model does not define it."""

    def initial(self, variables: tuple[str, ...]) -> Canonical:
        """Prior of a clique over ``variables`` before any observation (blocks may be absent)."""

    def evidence(self, prior: Canonical, camera: str, uv: np.ndarray, step: int) -> Canonical:
        """Factor over ``M`` and ``camera`` for the observations ``uv`` (n, 2) at ``step``.

        ``prior`` is the node's prior marginal over ``M`` and ``camera`` (the camera block is
        absent before its first observation); posterior = prior + factor.
        """

    def rollup(self, belief: Canonical) -> Canonical:
        """Prediction and roll-up of one clique marginal (object motion; paper eq. 13)."""

    def camera_pose(self, belief: Canonical, camera: str) -> dict | None:
        """``{"x", "y", "yaw", "cov" (3, 3)}`` in the result's gauge, or None if unknown."""

    def object_xy(self, belief: Canonical) -> np.ndarray | None:
        """Object position mean (2,), or None if unknown."""
