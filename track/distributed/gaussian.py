"""Gaussians in information (canonical) form over named variable blocks.

A distributed node only ever handles pieces of the belief: a clique marginal, a separator
marginal, an evidence message. Each piece is a :class:`Canonical` ``(eta, lam)`` over an ordered
list of named blocks (``"M"`` for the object state, a camera name for its pose block), so pieces
over different variable sets add by name. A variable that is absent carries no information
(zero rows), which is how a camera that has not yet observed the object is represented.

``eta = lam @ mean`` and ``lam = inv(cov)``; shapes are (d,) and (d, d) with ``d`` the sum of
the block sizes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Canonical"]


@dataclass(frozen=True)
class Canonical:
    """A Gaussian (or Gaussian likelihood) ``exp(eta.x - x.lam.x / 2)`` over named blocks."""

    names: tuple[str, ...]
    dims: tuple[int, ...]
    eta: np.ndarray          # (d,)
    lam: np.ndarray          # (d, d), symmetric

    # ---- construction -----------------------------------------------------------------------
    @staticmethod
    def empty() -> Canonical:
        return Canonical((), (), np.zeros(0), np.zeros((0, 0)))

    @staticmethod
    def from_moments(names: Sequence[str], dims: Sequence[int], mean: np.ndarray,
                     cov: np.ndarray) -> Canonical:
        lam = _sym(np.linalg.inv(np.asarray(cov, float)))
        return Canonical(tuple(names), tuple(int(d) for d in dims), lam @ np.asarray(mean, float),
                         lam)

    # ---- structure --------------------------------------------------------------------------
    @property
    def size(self) -> int:
        return int(sum(self.dims))

    def slices(self) -> dict[str, slice]:
        out, k = {}, 0
        for n, d in zip(self.names, self.dims):
            out[n] = slice(k, k + d)
            k += d
        return out

    def dim_of(self, name: str) -> int:
        return self.dims[self.names.index(name)]

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def index(self, names: Iterable[str]) -> np.ndarray:
        s = self.slices()
        parts = [np.arange(s[n].start, s[n].stop) for n in names]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    # ---- algebra ----------------------------------------------------------------------------
    def extend(self, names: Sequence[str], dims: Sequence[int]) -> Canonical:
        """The same factor over ``names`` (a superset in any order); new blocks are zero."""
        names, dims = tuple(names), tuple(int(d) for d in dims)
        if names == self.names:
            return self
        d = int(sum(dims))
        eta, lam = np.zeros(d), np.zeros((d, d))
        out = Canonical(names, dims, eta, lam)
        dst = out.index(self.names)
        eta[dst] = self.eta
        lam[np.ix_(dst, dst)] = self.lam
        return out

    def __add__(self, other: Canonical) -> Canonical:
        """Product of the two densities (sum in information form) over the union of blocks."""
        names, dims = _union(self, other)
        a, b = self.extend(names, dims), other.extend(names, dims)
        return Canonical(names, dims, a.eta + b.eta, _sym(a.lam + b.lam))

    def __sub__(self, other: Canonical) -> Canonical:
        """Quotient of the two densities (difference in information form)."""
        names, dims = _union(self, other)
        a, b = self.extend(names, dims), other.extend(names, dims)
        return Canonical(names, dims, a.eta - b.eta, _sym(a.lam - b.lam))

    def marginal(self, keep: Iterable[str]) -> Canonical:
        """Marginal over the blocks of ``keep`` that are present (Schur complement).

        A block to integrate out whose information is singular (a direction nobody has
        observed) carries no information about the kept blocks; the pseudo-inverse drops it.
        """
        keep_set = set(keep)
        kept = [n for n in self.names if n in keep_set]
        out = [n for n in self.names if n not in keep_set]
        dims = tuple(self.dim_of(n) for n in kept)
        if not out:
            return self.extend(kept, dims) if tuple(kept) != self.names else self
        a, b = self.index(kept), self.index(out)
        laa = self.lam[np.ix_(a, a)]
        lab = self.lam[np.ix_(a, b)]
        lbb = self.lam[np.ix_(b, b)]
        inv_bb = _inv_psd(lbb)
        lam = laa - lab @ inv_bb @ lab.T
        eta = self.eta[a] - lab @ inv_bb @ self.eta[b]
        return Canonical(tuple(kept), dims, eta, _sym(lam))

    def replace_marginal(self, old: Canonical, new: Canonical) -> Canonical:
        """``self / old * new``: swap the marginal ``old`` of some blocks for ``new``."""
        return self - old + new

    # ---- moments ----------------------------------------------------------------------------
    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean (d,), cov (d, d)); raises numpy.linalg.LinAlgError when improper."""
        cov = _sym(np.linalg.inv(self.lam))
        return cov @ self.eta, cov

    def block_moments(self, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        mean, cov = self.moments()
        idx = self.index(names)
        return mean[idx], cov[np.ix_(idx, idx)]

    def equal(self, other: Canonical) -> bool:
        return (self.names == other.names and self.dims == other.dims
                and np.array_equal(self.eta, other.eta) and np.array_equal(self.lam, other.lam))


def _union(a: Canonical, b: Canonical) -> tuple[tuple[str, ...], tuple[int, ...]]:
    names, dims = list(a.names), list(a.dims)
    for n, d in zip(b.names, b.dims):
        if n in a.names:
            if a.dim_of(n) != d:
                raise ValueError(f"block {n!r} has size {a.dim_of(n)} and {d}")
        else:
            names.append(n)
            dims.append(d)
    return tuple(names), tuple(dims)


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _inv_psd(m: np.ndarray) -> np.ndarray:
    try:
        c = np.linalg.cholesky(m)
        ci = np.linalg.inv(c)
        return ci.T @ ci
    except np.linalg.LinAlgError:
        return np.linalg.pinv(_sym(m), rcond=1e-12, hermitian=True)
