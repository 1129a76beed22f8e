"""The exact solver: the compact max-coverage MILP with HiGHS (``scipy.optimize.milp``).

Hörster & Lienhart (eqs. 35-44) linearise ``c_p * x`` with one product variable per
(point, camera, pose); the compact form needs none::

    max  sum_j W_j c_j
    s.t. M c_j <= sum_{n,k} A[n,k,j] x_{n,k}     for every point class j
         sum_k x_{n,k} = 1                        for every camera n
         x binary, c_j in [0, 1]  (binary when M >= 2)

For M = 1 the right-hand side is an integer, so c can stay continuous (c_j = min(1, ...) at any
optimum); for M >= 2 a continuous c would earn partial credit for points seen fewer than M
times. Point classes (points seen by the same poses) carry summed weights, which is exact.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from drivers.errors import SolverError
from rig.coverage.visibility import VisibilityTable

__all__ = ["MilpResult", "solve_milp"]


@dataclass
class MilpResult:
    choice: np.ndarray | None     # (N,) local pose per camera, None when HiGHS found nothing
    value: float                  # covered weight of ``choice`` (from the table)
    bound: float | None           # HiGHS' dual bound on the covered weight
    optimal: bool                 # proven optimal (gap 0)
    seconds: float
    status: str


def solve_milp(table: VisibilityTable, time_limit_s: float) -> MilpResult:
    """Solve the compact MILP within ``time_limit_s``; proven optimal only at zero gap."""
    T = table
    t0 = time.monotonic()
    M = T.min_cameras
    K, J = T.A.shape
    N = T.n_cameras
    cost = np.concatenate([np.zeros(K), -T.weights])
    A_cov = sp.hstack([-T.A.T, M * sp.identity(J)], format="csr")
    cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
    A_one = sp.hstack([sp.csr_matrix((np.ones(K), (cam_of_row, np.arange(K))), shape=(N, K)),
                       sp.csr_matrix((N, J))], format="csr")
    integrality = np.concatenate([np.ones(K), np.full(J, 1.0 if M >= 2 else 0.0)])
    res = milp(cost, integrality=integrality, bounds=Bounds(0, 1),
               constraints=[LinearConstraint(A_cov, -np.inf, 0.0),
                            LinearConstraint(A_one, 1.0, 1.0)],
               options={"time_limit": float(time_limit_s), "mip_rel_gap": 0.0,
                        "disp": False})
    seconds = time.monotonic() - t0
    bound = getattr(res, "mip_dual_bound", None)
    bound = None if bound is None or not np.isfinite(bound) else -float(bound)
    if res.x is None:
        if res.status in (1,):          # time limit without an incumbent
            return MilpResult(None, 0.0, bound, False, seconds, res.message)
        raise SolverError(f"HiGHS failed on the coverage MILP: {res.message}")
    x = res.x[:K]
    choice = np.empty(N, dtype=np.int64)
    for n in range(N):
        seg = x[T.offsets[n]:T.offsets[n + 1]]
        choice[n] = int(np.argmax(seg))
        if abs(seg[choice[n]] - 1.0) > 1e-6:
            raise SolverError(f"HiGHS returned a fractional pose for camera {T.names[n]!r}")
    value = T.value(choice)
    # Optimal only when HiGHS says so at zero gap AND the exact value of the poses it returned
    # matches its objective (its c may exceed the exact coverage by its tolerances).
    optimal = res.status == 0 and value >= -float(res.fun) - 1e-7 * (1.0 + abs(res.fun))
    if optimal:
        # HiGHS' objective and bound carry its feasibility tolerance; the value of the
        # returned poses, recomputed exactly, is what is proven optimal.
        bound = value
    return MilpResult(choice, value, bound, optimal, seconds, res.message)
