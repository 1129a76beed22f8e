"""The object's motion: Brownian velocity (paper eq. 1).

State M = (x, y, vx, vy); one time step is one row index t of the scenario:
``M_t = F M_{t-1} + (0, 0, e, e)`` with ``e ~ N(0, velocity_noise_std**2)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OBJECT_DIM", "F", "predict_gaussian", "process_noise"]

OBJECT_DIM = 4

# eq. (1): position integrates velocity; velocity is a random walk.
F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])


def process_noise(velocity_noise_std: float) -> np.ndarray:
    """Q (4, 4): noise enters the velocities only (eq. 1)."""
    return np.diag([0.0, 0.0, velocity_noise_std ** 2, velocity_noise_std ** 2])


def predict_gaussian(mean: np.ndarray, cov: np.ndarray, Q: np.ndarray, steps: int = 1) -> None:
    """Prediction + roll-up (eqs. 6-7 / 13) in place, for a Gaussian whose first 4 entries are M.

    Only the object block moves: mu_M <- F mu_M, Sigma_MM <- F Sigma_MM F' + Q,
    Sigma_MX <- F Sigma_MX. Marginalising M_t out of p(M_{t+1}, M_t, C) is exactly this
    replacement, so no augmented state is ever formed. O(d) per step for a d-dim state.
    """
    for _ in range(steps):
        mean[:4] = F @ mean[:4]
        # F only adds velocity to position: row ops instead of a (4, d) @ (d, d) product.
        cov[0:2, :] += cov[2:4, :]
        cov[:, 0:2] += cov[:, 2:4]
        cov[:4, :4] += Q
