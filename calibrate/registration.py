"""Hierarchical registration of triplets into subgroups and groups (paper eqs. 10-17).

Two reconstructions that share two cameras and some points are related by a similarity
``X_base = s R X_other + t`` (eq. 11). As in the paper: ``s`` from the ratio of mean distances
to the centroids (eq. 12), then closed-form ``R, t`` on the rescaled points (eqs. 13-16), then
Levenberg-Marquardt on the reprojection error of both structures in the other's cameras (eq. 17).

The paper's weak point is that one badly estimated triplet ruins its whole group. Here:

- before any registration, every two triplets sharing two cameras are compared (cycle
  consistency: both must give the same relative rotation and baseline direction of the shared
  pair); a triplet that disagrees with more neighbours than it agrees with is left out;
- each registration is checked again (reprojection RMS, and the shared cameras' poses after the
  transform), and a triplet or group that fails is left out rather than merged;
- cameras that end up in no group with the others are reported with the reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from calibrate.multiview import align_similarity, compose_similarity, rotation_angle_deg
from calibrate.tracks import Tracks
from calibrate.triplets import Triplet

__all__ = ["Registration", "Thresholds", "cycle_check", "register", "register_all"]


@dataclass
class Thresholds:
    max_rms_px: float = 1.5       # eq. 17 reprojection RMS of a registration
    max_rot_deg: float = 0.5      # shared cameras' rotation disagreement
    max_dir_deg: float = 3.0      # shared cameras' baseline direction disagreement
    max_centre_rel: float = 0.05  # shared centres' disagreement / their distance
    min_common: int = 10          # common points needed to register


@dataclass
class Registration:
    group: Triplet | None
    groups: list[Triplet]
    rejected: list[tuple[list[int], str]] = field(default_factory=list)
    log: list[str] = field(default_factory=list)


def _pair_geometry(rec: Triplet, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    Ra, ta = rec.pose(a)
    Rb, tb = rec.pose(b)
    ca, cb = -Ra.T @ ta, -Rb.T @ tb
    d = Ra @ (cb - ca)
    return Rb @ Ra.T, d / max(np.linalg.norm(d), 1e-12)


def _disagreement(g1, g2) -> tuple[float, float]:
    (R1, d1), (R2, d2) = g1, g2
    return (rotation_angle_deg(R1.T @ R2),
            float(np.degrees(np.arccos(np.clip(d1 @ d2, -1, 1)))))


def cycle_check(triplets: list[Triplet], th: Thresholds,
                arbiter: Callable[[int, int], tuple | None] | None = None) -> dict[int, str]:
    """Indices of triplets inconsistent with their neighbours, with the reason.

    Every two triplets sharing two cameras must agree on that pair's relative rotation and
    baseline direction. When they do not, ``arbiter(a, b)`` (the pair's own two-view
    geometry, as ``(R_b_a, unit baseline in a)``) says which one is wrong; without an arbiter,
    or when it agrees with neither, a triplet is left out when it disagrees with more
    neighbours than it agrees with.
    """
    agree = np.zeros(len(triplets), int)
    disagree = np.zeros(len(triplets), int)
    blamed: dict[int, str] = {}
    why: dict[int, str] = {}
    for i, ti in enumerate(triplets):
        for j in range(i + 1, len(triplets)):
            tj = triplets[j]
            shared = sorted(set(ti.cams) & set(tj.cams))
            if len(shared) < 2:
                continue
            a, b = shared[:2]
            gi, gj = _pair_geometry(ti, a, b), _pair_geometry(tj, a, b)
            rot, ang = _disagreement(gi, gj)
            if rot <= th.max_rot_deg and ang <= th.max_dir_deg:
                agree[[i, j]] += 1
                continue
            msg = (f"disagrees with another triplet on a shared pair by {rot:.2f} deg "
                   f"rotation, {ang:.2f} deg baseline direction")
            ref = arbiter(a, b) if arbiter else None
            if ref is not None:
                ei, ej = _disagreement(gi, ref), _disagreement(gj, ref)
                ok_i = ei[0] <= th.max_rot_deg and ei[1] <= th.max_dir_deg
                ok_j = ej[0] <= th.max_rot_deg and ej[1] <= th.max_dir_deg
                if ok_i != ok_j:
                    loser = j if ok_i else i
                    blamed.setdefault(loser, msg + " (the pair's own two-view geometry "
                                              "sides with the other)")
                    continue
            disagree[[i, j]] += 1
            why.setdefault(i, msg)
            why.setdefault(j, msg)
    bad = dict(blamed)
    for k in np.flatnonzero(disagree > agree):
        bad.setdefault(int(k), why[int(k)])
    return bad


def _observations(tracks: Tracks, rec: Triplet, ids: np.ndarray):
    """(obs cam local index, point index into ids, xy_n) of ``rec``'s cameras seeing ``ids``."""
    sel = np.isin(tracks.track, ids) & np.isin(tracks.cam, rec.cams)
    pos = {c: i for i, c in enumerate(rec.cams)}
    cl = np.array([pos[c] for c in tracks.cam[sel]], int)
    pi = np.searchsorted(ids, tracks.track[sel])
    return cl, pi, tracks.xy_n[sel], tracks.focal_px[tracks.cam[sel]]


def _project(R, t, X, cl, pi):
    Xc = np.einsum("mij,mj->mi", R[cl], X[pi]) + t[cl]
    return Xc[:, :2] / Xc[:, 2:3]


def register(base: Triplet, other: Triplet, tracks: Tracks,
             th: Thresholds) -> tuple[Triplet | None, str]:
    """Register ``other`` into ``base``'s frame and merge; (None, reason) when inconsistent."""
    shared = sorted(set(base.cams) & set(other.cams))
    if len(shared) < 2:
        return None, f"shares {len(shared)} camera(s), needs 2"
    ids, ib, io = np.intersect1d(base.track_ids, other.track_ids, return_indices=True)
    if len(ids) < th.min_common:
        return None, f"shares {len(ids)} points, needs {th.min_common}"
    Xb, Xo = base.X[ib], other.X[io]
    # eq. 12: relative scale from mean distances to the centroids.
    s = float(np.mean(np.linalg.norm(Xb - Xb.mean(0), axis=1))
              / np.mean(np.linalg.norm(Xo - Xo.mean(0), axis=1)))
    keep = np.ones(len(ids), bool)
    for _ in range(3):  # eqs. 13-16, with wrong matches trimmed from the closed form
        _, R, t = align_similarity(Xo[keep], Xb[keep], scale=s)
        d = np.linalg.norm(Xb - (s * Xo @ R.T + t), axis=1)
        keep = d <= max(3 * np.median(d[keep]), 1e-9)
        if keep.sum() < th.min_common:
            return None, "too few points agree after the closed-form fit"
    ids_k = ids[keep]
    Xb, Xo = Xb[keep], Xo[keep]
    cb, pb, ob, fb = _observations(tracks, base, ids_k)
    co, po, oo, fo = _observations(tracks, other, ids_k)

    def resid(p):  # eq. 17, in pixels
        sc, Rm = np.exp(p[0]), cv2.Rodrigues(p[1:4])[0]
        tt = p[4:7]
        Xb_from_o = sc * Xo @ Rm.T + tt
        Xo_from_b = (Xb - tt) @ Rm / sc
        r1 = (_project(base.R, base.t, Xb_from_o, cb, pb) - ob) * fb[:, None]
        r2 = (_project(other.R, other.t, Xo_from_b, co, po) - oo) * fo[:, None]
        return np.concatenate([r1.ravel(), r2.ravel()])

    p0 = np.concatenate([[np.log(s)], cv2.Rodrigues(R)[0].ravel(), t])
    # Levenberg-Marquardt has no robust loss: leave out, before it, the points whose
    # reprojection after the closed form is far off (wrong in one of the two structures).
    e0 = np.linalg.norm(resid(p0).reshape(-1, 2), axis=1)
    pt_err = np.zeros(len(ids_k))
    np.maximum.at(pt_err, np.concatenate([pb, po]), e0)
    good = pt_err <= max(5.0, 3 * float(np.median(pt_err)))
    if good.sum() < th.min_common:
        return None, "too few points reproject well after the closed-form fit"
    all_pts = (ids_k, Xb, Xo, cb, pb, ob, fb, co, po, oo, fo)
    ids_k, Xb, Xo = ids_k[good], Xb[good], Xo[good]
    cb, pb, ob, fb = _observations(tracks, base, ids_k)
    co, po, oo, fo = _observations(tracks, other, ids_k)
    sol = least_squares(resid, p0, method="lm", max_nfev=200)
    # The verdict is on every common point, the ones left out of the fit included.
    ids_k, Xb, Xo, cb, pb, ob, fb, co, po, oo, fo = all_pts
    r = resid(sol.x).reshape(-1, 2)
    err = np.linalg.norm(r, axis=1)
    # Robust RMS: points that are wrong in one structure only must not veto the registration.
    rms = float(np.sqrt(np.mean(np.minimum(err, 5.0) ** 2)))
    s, R, t = float(np.exp(sol.x[0])), cv2.Rodrigues(sol.x[1:4])[0], sol.x[4:7]
    if not rms <= th.max_rms_px:
        return None, f"reprojection RMS {rms:.2f} px after registration > {th.max_rms_px}"
    # Consistency of the shared cameras after the transform.
    cents = []
    for c in shared:
        Rb_, tb_ = base.pose(c)
        Rn, tn = compose_similarity(s, R, t, *other.pose(c))
        rot = rotation_angle_deg(Rb_.T @ Rn)
        if rot > th.max_rot_deg:
            return None, f"camera {tracks.cameras[c]} disagrees by {rot:.2f} deg"
        cents.append((-Rb_.T @ tb_, -Rn.T @ tn))
    base_len = max(np.linalg.norm(cents[0][0] - cents[1][0]), 1e-12)
    worst = max(np.linalg.norm(a - b) for a, b in cents) / base_len
    if worst > th.max_centre_rel:
        return None, f"shared camera centres disagree by {100 * worst:.1f} % of their distance"
    cams = list(base.cams)
    Rs, ts = list(base.R), list(base.t)
    for c in other.cams:
        if c not in base.cams:
            Rn, tn = compose_similarity(s, R, t, *other.pose(c))
            cams.append(c)
            Rs.append(Rn)
            ts.append(tn)
    new = ~np.isin(other.track_ids, base.track_ids)
    track_ids = np.concatenate([base.track_ids, other.track_ids[new]])
    X = np.concatenate([base.X, s * other.X[new] @ R.T + t])
    order = np.argsort(track_ids)
    merged = Triplet(cams, np.array(Rs), np.array(ts), track_ids[order], X[order], rms)
    return merged, f"registered, RMS {rms:.2f} px"


GROUP_THRESHOLDS = Thresholds(max_rms_px=6.0, max_rot_deg=2.0, max_dir_deg=10.0,
                              max_centre_rel=0.25)


def _merge_best(groups: list[Triplet], tracks: Tracks, th: Thresholds,
                failed: set, out: Registration) -> bool:
    """Merge the two groups sharing two cameras and the most points; False if none left."""
    while True:
        best = None
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                if (id(groups[i]), id(groups[j])) in failed:
                    continue
                if len(set(groups[i].cams) & set(groups[j].cams)) < 2:
                    continue
                n = len(np.intersect1d(groups[i].track_ids, groups[j].track_ids))
                if best is None or n > best[0]:
                    best = (n, i, j)
        if best is None:
            return False
        _, i, j = best
        a, b = (groups[i], groups[j]) if len(groups[i].cams) >= len(groups[j].cams) \
            else (groups[j], groups[i])
        merged, why = register(a, b, tracks, th)
        if merged is None:
            failed.add((id(groups[i]), id(groups[j])))
            out.log.append(f"groups {b.cams} -> {a.cams}: {why}")
            continue
        groups[:] = [g for k, g in enumerate(groups) if k not in (i, j)] + [merged]
        return True


def _bridge(groups: list[Triplet], usable: list[Triplet], refused: set, tracks: Tracks,
            th: Thresholds, out: Registration) -> bool:
    """Register into some group a triplet that adds a camera of another group; True if done."""
    for gi, g in enumerate(groups):
        others = {c for k, h in enumerate(groups) if k != gi for c in h.cams}
        for u in usable:
            new = set(u.cams) - set(g.cams)
            if (id(u) in refused or len(set(u.cams) & set(g.cams)) < 2 or not new
                    or not new & others):
                continue
            merged, why = register(g, u, tracks, th)
            if merged is None:
                refused.add(id(u))
                out.rejected.append((u.cams, why))
                continue
            groups[gi] = merged
            return True
    return False


def register_all(triplets: list[Triplet], tracks: Tracks, *, group_size: int = 5,
                 th: Thresholds | None = None, th_groups: Thresholds | None = None,
                 refine=None, arbiter=None) -> Registration:
    """Triplets -> subgroups of up to ``group_size`` cameras -> one group, leaving out the bad.

    ``th`` checks triplets entering a subgroup; ``th_groups`` (looser: a chain of subgroups
    drifts, and closing a loop shows the drift, which the final bundle adjustment removes)
    checks subgroups merging. ``refine(rec) -> rec`` (optional) is applied to each finished
    subgroup (a bundle adjustment), so later registrations start from the best structure.
    ``arbiter`` settles disputes between triplets (see :func:`cycle_check`).
    """
    th = th or Thresholds()
    th_groups = th_groups or GROUP_THRESHOLDS
    out = Registration(None, [])
    good = []
    for tr in triplets:
        if tr.ok:
            good.append(tr)
        else:
            out.rejected.append((tr.cams, tr.reason))
    bad = cycle_check(good, th, arbiter)
    for k, why in bad.items():
        out.rejected.append((good[k].cams, why))
    usable = [t for k, t in enumerate(good) if k not in bad]
    unused = list(usable)
    refused: set[int] = set()  # triplets a registration refused: never tried again
    subgroups: list[Triplet] = []
    while unused:
        g = unused.pop(0)
        members = {id(g)}
        while len(g.cams) < group_size:
            # Triplets already used by another subgroup may serve again: that is what makes
            # neighbouring subgroups share two cameras, so they can be merged in turn.
            cands = [u for u in usable if id(u) not in members and id(u) not in refused
                     and len(set(u.cams) & set(g.cams)) >= 2 and set(u.cams) - set(g.cams)]
            if not cands:
                break
            cands.sort(key=lambda u: -len(np.intersect1d(u.track_ids, g.track_ids)))
            u = cands[0]
            members.add(id(u))
            if u in unused:
                unused.remove(u)
            merged, why = register(g, u, tracks, th)
            if merged is None:
                refused.add(id(u))
                out.rejected.append((u.cams, why))
            else:
                g = merged
        # Seeds adding no new camera to the subgroups so far would only repeat them.
        covered = {c for sg in [*subgroups, g] for c in sg.cams}
        unused = [u for u in unused if set(u.cams) - covered]
        subgroups.append(refine(g) if refine else g)
    out.log.append(f"{len(subgroups)} subgroups from {len(good) - len(bad)} triplets")
    groups = subgroups
    failed: set[tuple[int, int]] = set()
    # When no two groups share two cameras, grow one by a triplet that reaches into another
    # (so that they do), then merge again.
    while len(groups) > 1:
        if (not _merge_best(groups, tracks, th_groups, failed, out)
                and not _bridge(groups, usable, refused, tracks, th, out)):
            break
    groups.sort(key=lambda g: -len(g.cams))
    out.groups = groups
    out.group = groups[0] if groups else None
    return out
