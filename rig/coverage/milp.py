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

With a minimum ray angle (:mod:`rig.coverage.angles`) each good pair e = (a, b) of class j
gets a continuous ``y_je in [0, 1]``, and::

         y_je <= s_aj,  y_je <= s_bj,  c_j <= sum_e y_je

where ``s_nj = sum_k A[n,k,j] x_{n,k}`` is 1 exactly when camera n's pose sees j. At binary x,
``y_je <= min(s_aj, s_bj)``, so a binary c_j = 1 needs a good pair that both see j: exactly
the rule. y need not be integral (c is binary for M >= 2 anyway, and only sum_e y_je >= c_j is
asked). Classes without any good pair get c_j = 0.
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
    constraints = [LinearConstraint(A_cov, -np.inf, 0.0), LinearConstraint(A_one, 1.0, 1.0)]
    upper = np.ones(K + J)
    if T.good is not None:
        A_pair, has_pair = _pair_rows(T)
        Y = A_pair.shape[1] - K - J
        cost = np.concatenate([cost, np.zeros(Y)])
        integrality = np.concatenate([integrality, np.zeros(Y)])
        upper = np.concatenate([upper, np.ones(Y)])
        upper[K:K + J] = has_pair
        constraints = [LinearConstraint(sp.hstack([c.A, sp.csr_matrix((c.A.shape[0], Y))],
                                                  format="csr"), c.lb, c.ub)
                       for c in constraints]
        constraints.append(LinearConstraint(A_pair, -np.inf, 0.0))
    res = milp(cost, integrality=integrality, bounds=Bounds(0, upper),
               constraints=constraints,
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


def _pair_rows(T: VisibilityTable) -> tuple[sp.csr_matrix, np.ndarray]:
    """The pair rows over [x (K), c (J), y (Y)]: y - s_a <= 0, y - s_b <= 0, c - sum y <= 0.

    Returns the rows (2 Y + J, K + J + Y) and (J,) 0/1, the class has a good pair.
    """
    K, J = T.A.shape
    N = T.n_cameras
    cam_of_row = np.repeat(np.arange(N), np.diff(T.offsets))
    coo = T.A.tocoo()
    # s_nj as rows over x: row n * J + j holds A[k, j] for the poses k of camera n
    Sx = sp.csr_matrix((coo.data, (cam_of_row[coo.row] * J + coo.col, coo.row)),
                       shape=(N * J, K))
    G = T.good.tocoo()
    j, e = G.row.astype(np.int64), G.col.astype(np.int64)
    a, b = T.pairs[e, 0], T.pairs[e, 1]
    Y = j.size
    eye = sp.identity(Y, format="csr")
    zero_c = sp.csr_matrix((Y, J))
    rows_a = sp.hstack([-Sx[a * J + j], zero_c, eye], format="csr")
    rows_b = sp.hstack([-Sx[b * J + j], zero_c, eye], format="csr")
    sum_y = sp.csr_matrix((-np.ones(Y), (j, np.arange(Y))), shape=(J, Y))
    rows_c = sp.hstack([sp.csr_matrix((J, K)), sp.identity(J, format="csr"), sum_y],
                       format="csr")
    has_pair = (np.bincount(j, minlength=J) > 0).astype(float)
    return sp.vstack([rows_a, rows_b, rows_c], format="csr"), has_pair
