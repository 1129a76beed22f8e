"""Synthetic SLAT scenarios with ground truth (the paper's section 5 layouts and random rooms).

Every generator returns ``(Scenario, truth)``; ``truth`` is a plain dict
``{"cameras": {name: {"x", "y", "yaw"}}, "trajectory": [[x, y], ...], "false_rows": [...],
"occluders": [[xmin, ymin, xmax, ymax], ...], "layout": name}`` in the generator's world frame.

The object is steered along way points with the Brownian-velocity model of eq. 1 (velocity
relaxes towards the path direction plus white noise), so the filters' motion model is right in
kind but not tuned to the path. Observations are the true projection plus N(0, pixel_noise_std)
when the object is in front of the camera, inside the image, within ``range_m`` and not
hidden behind an occluder (walls as 2-D boxes). ``velocity_noise_std`` is declared as the
largest diffusion rate of the velocity over time scales of 1-32 steps (see _diffusion_std).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from track.observation import camera_model, models_from_scenario
from track.scenario import Scenario, ScenarioCamera

__all__ = ["LAYOUTS", "corridor", "generate", "grid", "mixed_room", "random_room", "renoise",
           "tower"]


def _cam(f: float, size=(640, 480), dist=(0, 0, 0, 0, 0), height=2.4, tilt_deg=35.0):
    w, h = size
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    return ScenarioCamera(K=K, dist=np.asarray(dist, float), image_size=(w, h), height=height,
                          tilt_rad=np.deg2rad(tilt_deg))


def _steer(waypoints: np.ndarray, rng: np.random.Generator, speed: float = 0.1,
           smooth_steps: float = 10.0, accel_std: float = 0.006) -> np.ndarray:
    """Object positions (T, 2): the way-point polyline walked at ``speed`` per step with its
    corners rounded (Gaussian smoothing over ``smooth_steps``), plus a wandering offset whose
    velocity is a damped Brownian motion (eq. 1 with a weak pull back to the path)."""
    wp = np.asarray(waypoints, float)
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(s[-1] / speed), 2)
    q = np.linspace(0, s[-1], n)
    path = np.stack([np.interp(q, s, wp[:, 0]), np.interp(q, s, wp[:, 1])], axis=1)
    k = np.arange(-int(4 * smooth_steps), int(4 * smooth_steps) + 1)
    ker = np.exp(-0.5 * (k / smooth_steps) ** 2)
    ker /= ker.sum()
    pad = np.concatenate([np.repeat(path[:1], len(k) // 2, 0), path,
                          np.repeat(path[-1:], len(k) // 2, 0)])
    path = np.stack([np.convolve(pad[:, i], ker, mode="valid") for i in range(2)], axis=1)
    off, w = np.zeros(2), np.zeros(2)
    out = np.empty_like(path)
    for t in range(len(path)):
        w = 0.95 * w - 0.01 * off + rng.normal(0, accel_std, 2)
        off = off + w
        out[t] = path[t] + off
    return out


def _visible(occluders, cam_xy, obj_xy) -> np.ndarray:
    """(T,) True where the segment camera -> object misses every occluder box (slab test)."""
    ok = np.ones(len(obj_xy), bool)
    d = obj_xy - cam_xy
    for x0, y0, x1, y1 in occluders:
        lo, hi = np.zeros(len(d)), np.ones(len(d))
        for k, (a, b) in enumerate(((x0, x1), (y0, y1))):
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (a - cam_xy[k]) / d[:, k]
                t2 = (b - cam_xy[k]) / d[:, k]
            par = d[:, k] == 0
            inside = (cam_xy[k] >= a) & (cam_xy[k] <= b)
            t1 = np.where(par, np.where(inside, -np.inf, np.inf), t1)
            t2 = np.where(par, np.where(inside, np.inf, -np.inf), t2)
            lo = np.maximum(lo, np.minimum(t1, t2))
            hi = np.minimum(hi, np.maximum(t1, t2))
        ok &= ~((lo <= hi) & (hi > 1e-6))      # a camera on the face of a wall sees out
    return ok


def _diffusion_std(traj: np.ndarray, lags=(1, 2, 4, 8, 16, 32)) -> float:
    """The velocity noise eq. 1 needs to explain the path on every time scale.

    Under eq. 1, Var(v_{t+k} - v_t) = k sigma^2 per axis; turns make velocity changes correlated,
    so their diffusion estimate grows with the lag. The largest over the lags is declared, so the
    scenario states the noise honestly rather than a white-noise RMS that corners exceed.
    """
    v = np.diff(traj, axis=0)
    est = [np.sqrt(np.mean((v[k:] - v[:-k]) ** 2) / k) for k in lags if k < len(v)]
    return float(max(est)) if est else 0.01


def _observe(name: str, cams: dict[str, ScenarioCamera], poses: dict[str, np.ndarray],
             traj: np.ndarray, rng: np.random.Generator, *, pixel_noise_std: float = 3.0,
             object_height: float = 1.0, range_m: float = 8.0, occluders=(),
             false_rate: float = 0.0) -> tuple[Scenario, dict]:
    rows = []
    names = list(cams)
    for ci, n in enumerate(names):
        c = cams[n]
        m = camera_model(c.K, c.dist, c.image_size, c.height, c.tilt_rad, object_height)
        pose = poses[n]
        uv, ok = m.project(traj, np.broadcast_to(pose, (len(traj), 3)))
        ok &= m.in_image(uv, margin_px=2.0)
        ok &= np.linalg.norm(traj - pose[:2], axis=1) <= range_m
        ok &= _visible(occluders, pose[:2], traj)
        for t in np.flatnonzero(ok):
            rows.append((int(t), ci, uv[t] + rng.normal(0, pixel_noise_std, 2), False))
    # false detections: a wrong blob in a camera that does see the marker at some time
    if false_rate > 0 and rows:
        seen = sorted({r[1] for r in rows})
        n_false = round(false_rate * len(rows))
        for k in rng.choice(len(rows), size=n_false // 2, replace=False):
            t, ci, _, _ = rows[k]
            w, h = cams[names[ci]].image_size
            rows[k] = (t, ci, rng.uniform([0, 0], [w - 1, h - 1]), True)
        for _ in range(n_false - n_false // 2):
            ci = int(rng.choice(seen))
            w, h = cams[names[ci]].image_size
            rows.append((int(rng.integers(0, len(traj))), ci,
                         rng.uniform([0, 0], [w - 1, h - 1]), True))
    rows.sort(key=lambda r: (r[0], r[1]))
    vel_std = max(_diffusion_std(traj), 0.005)
    sc = Scenario(object_height=object_height, pixel_noise_std=pixel_noise_std,
                  velocity_noise_std=round(vel_std, 5), cameras=cams,
                  t=np.array([r[0] for r in rows], np.int64),
                  cam=np.array([r[1] for r in rows], np.int64),
                  uv=np.array([r[2] for r in rows], float).reshape(-1, 2),
                  extra={"generator": name})
    truth = {"layout": name,
             "cameras": {n: {"x": float(p[0]), "y": float(p[1]), "yaw": float(p[2])}
                         for n, p in poses.items()},
             "trajectory": traj.tolist(),
             "false_rows": [i for i, r in enumerate(rows) if r[3]],
             "occluders": [list(map(float, o)) for o in occluders]}
    return sc, truth


def corridor(seed: int = 0, pixel_noise_std: float = 3.0, laps: int = 2) -> tuple[Scenario, dict]:
    """44 side cameras tilted ~35 deg on both walls of a square corridor; the object loops twice
    (paper Fig. 4a). Outer wall +-10 m, inner block +-7 m (an occluder)."""
    rng = np.random.default_rng(seed)
    cams, poses = {}, {}
    k = 0
    for half, n, facing in ((10.0, 6, -1), (7.0, 5, 1)):
        for side in range(4):
            ang = side * np.pi / 2                  # outward normal of this side
            normal = np.array([np.cos(ang), np.sin(ang)])
            along = np.array([-np.sin(ang), np.cos(ang)])
            for s in np.linspace(-half + 2.0, half - 2.0, n) + rng.uniform(-0.5, 0.5, n):
                pos = normal * half + along * s
                yaw = ang + (np.pi if facing < 0 else 0.0) + rng.normal(0, np.deg2rad(8))
                name = f"cam{k:02d}"
                cams[name] = _cam(450.0, tilt_deg=35.0 + rng.normal(0, 2.0),
                                  height=2.4 + rng.normal(0, 0.05))
                poses[name] = np.array([*pos, (yaw + np.pi) % (2 * np.pi) - np.pi])
                k += 1
    corners = np.array([[8.5, -8.5], [8.5, 8.5], [-8.5, 8.5], [-8.5, -8.5]])
    wps = []
    for _ in range(laps):
        for i in range(4):
            a, b = corners[i], corners[(i + 1) % 4]
            for f in np.linspace(0, 1, 9)[:-1]:
                p = a + f * (b - a)
                wps.append(p + rng.uniform(-0.6, 0.6, 2) * (np.abs(b - a) < 1e-9))
    wps.append(wps[0])
    traj = _steer(np.array(wps), rng)
    return _observe("corridor", cams, poses, traj, rng, pixel_noise_std=pixel_noise_std,
                    occluders=[(-7.0, -7.0, 7.0, 7.0)])


def grid(seed: int = 0, rows: int = 5, cols: int = 10, spacing_m: float = 2.0,
         pixel_noise_std: float = 3.0, laps: int = 2) -> tuple[Scenario, dict]:
    """rows x cols overhead cameras (tilt 90 deg) on the ceiling (paper Fig. 4b); the object
    circles the space (outer ring, inner ring, outer ring again) and crosses the middle once."""
    rng = np.random.default_rng(seed)
    cams, poses = {}, {}
    for r in range(rows):
        for c in range(cols):
            name = f"cam{r * cols + c:02d}"
            cams[name] = _cam(450.0, height=3.0, tilt_deg=90.0)
            poses[name] = np.array([c * spacing_m + rng.uniform(-0.3, 0.3),
                                    r * spacing_m + rng.uniform(-0.3, 0.3),
                                    rng.uniform(-np.pi, np.pi)])
    xmax, ymax = (cols - 1) * spacing_m, (rows - 1) * spacing_m

    def loop(x0, x1, y0, y1):
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]

    # circle the space (paper Fig. 4b): the outer ring of cameras, an inner ring, the outer
    # ring again (loop closure), then one pass along the middle row (its cameras see the
    # marker once: rings)
    wps = loop(0.0, xmax, 0.0, ymax) + loop(spacing_m, xmax - spacing_m, spacing_m,
                                               ymax - spacing_m)
    for _ in range(max(laps - 1, 1)):
        wps += loop(0.0, xmax, 0.0, ymax)
    wps += [(0.0, 0.0), (0.0, ymax / 2), (xmax, ymax / 2)]
    wps = np.array(wps) + rng.uniform(-0.25, 0.25, (len(wps), 2))
    traj = _steer(np.array(wps), rng)
    return _observe("grid", cams, poses, traj, rng, pixel_noise_std=pixel_noise_std)


def timing_grid(n_cameras: int, steps: int, seed: int = 1) -> tuple[Scenario, Scenario]:
    """The time-per-step scene: an overhead grid of about ``n_cameras`` (5 rows), whole, and
    cut to its first ``steps`` time steps (the part that is timed)."""
    cols = max(n_cameras // 5, 2)
    sc, _ = grid(seed=seed, rows=n_cameras // cols, cols=cols)
    return sc, sc.first_steps(steps)


def _wander(rng, lo, hi, n_wp: int, margin: float = 1.0) -> np.ndarray:
    return rng.uniform(np.asarray(lo) + margin, np.asarray(hi) - margin, (n_wp, 2))


def _wall_cameras(rng, lo, hi, n_per_wall, tilt_deg, height, f, cams, poses, prefix="cam",
                  dist_fn: Callable | None = None):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = (lo + hi) / 2
    k = len(cams)
    for side, n in enumerate(n_per_wall):
        for s in (np.arange(n) + 0.5) / n:
            if side == 0:
                pos = np.array([lo[0] + s * (hi[0] - lo[0]), lo[1]])
            elif side == 1:
                pos = np.array([hi[0], lo[1] + s * (hi[1] - lo[1])])
            elif side == 2:
                pos = np.array([hi[0] - s * (hi[0] - lo[0]), hi[1]])
            else:
                pos = np.array([lo[0], hi[1] - s * (hi[1] - lo[1])])
            inward = np.array([np.pi / 2, np.pi, -np.pi / 2, 0.0])[side]
            to_c = np.arctan2(*(centre - pos)[::-1])
            yaw = inward + 0.5 * ((to_c - inward + np.pi) % (2 * np.pi) - np.pi)
            yaw += rng.normal(0, np.deg2rad(8))
            name = f"{prefix}{k:02d}"
            t = tilt_deg() if callable(tilt_deg) else tilt_deg
            cams[name] = _cam(f() if callable(f) else f, height=height, tilt_deg=t,
                              dist=dist_fn() if dist_fn else (0, 0, 0, 0, 0))
            poses[name] = np.array([*pos, (yaw + np.pi) % (2 * np.pi) - np.pi])
            k += 1


def mixed_room(seed: int = 0, pixel_noise_std: float = 3.0, false_rate: float = 0.02,
               steps_wp: int = 24) -> tuple[Scenario, dict]:
    """A 12 x 9 m room: 10 side cameras on the walls and 6 overhead cameras; the object
    wanders between random way points; ``false_rate`` of the detections are false."""
    rng = np.random.default_rng(seed)
    lo, hi = (0.0, 0.0), (12.0, 9.0)
    cams, poses = {}, {}
    _wall_cameras(rng, lo, hi, (3, 2, 3, 2), lambda: rng.uniform(28, 42), 2.5, 450.0,
                  cams, poses)
    for x, y in [(3, 3), (6, 3), (9, 3), (3, 6), (6, 6), (9, 6)]:
        name = f"cam{len(cams):02d}"
        cams[name] = _cam(450.0, height=3.0, tilt_deg=90.0)
        poses[name] = np.array([x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3),
                                rng.uniform(-np.pi, np.pi)])
    wps = _wander(rng, lo, hi, steps_wp)
    traj = _steer(np.concatenate([wps, wps[:1]]), rng)
    return _observe("mixed", cams, poses, traj, rng, pixel_noise_std=pixel_noise_std,
                    false_rate=false_rate)


def tower(seed: int = 0, pixel_noise_std: float = 3.0, laps: int = 2) -> tuple[Scenario, dict]:
    """The paper's Fig. 3a: 8 side cameras (4 on each long wall) and 4 overhead cameras along
    a 4 x 14 m hallway; the object walks up one side and back the other, ``laps`` times."""
    rng = np.random.default_rng(seed)
    lo, hi = (0.0, 0.0), (14.0, 4.0)
    cams, poses = {}, {}
    _wall_cameras(rng, lo, hi, (4, 0, 4, 0), 35.0, 2.4, 450.0, cams, poses)
    for x in (2.0, 5.5, 9.0, 12.5):
        name = f"cam{len(cams):02d}"
        cams[name] = _cam(450.0, height=3.0, tilt_deg=90.0)
        poses[name] = np.array([x + rng.uniform(-0.3, 0.3), 2.0 + rng.uniform(-0.2, 0.2),
                                rng.uniform(-np.pi, np.pi)])
    wps = []
    for _ in range(laps):
        wps += [(1.0, 1.2), (13.0, 1.2), (13.0, 2.8), (1.0, 2.8)]
    wps.append(wps[0])
    wps = np.array(wps) + rng.uniform(-0.2, 0.2, (len(wps), 2))
    traj = _steer(wps, rng)
    return _observe("tower", cams, poses, traj, rng, pixel_noise_std=pixel_noise_std)


def random_room(seed: int = 0) -> tuple[Scenario, dict]:
    """A random room for generalisation: size, camera count and mix (side / overhead), tilts,
    heights, focal lengths, image sizes, lens distortion, pixel noise and false detections."""
    rng = np.random.default_rng(seed)
    lo = (0.0, 0.0)
    hi = (float(rng.uniform(6, 15)), float(rng.uniform(5, 10)))
    cams, poses = {}, {}
    per_wall = tuple(int(rng.integers(1, 4)) for _ in range(4))

    def dist():
        return (rng.uniform(-0.25, 0.05), rng.uniform(-0.02, 0.05), rng.normal(0, 1e-3),
                rng.normal(0, 1e-3), 0.0)

    _wall_cameras(rng, lo, hi, per_wall, lambda: rng.uniform(20, 55),
                  float(rng.uniform(2.2, 3.0)), lambda: rng.uniform(350, 700), cams, poses,
                  dist_fn=dist)
    n_over = int(rng.integers(0, 7))
    for _ in range(n_over):
        name = f"cam{len(cams):02d}"
        cams[name] = _cam(float(rng.uniform(350, 600)), height=float(rng.uniform(2.8, 3.5)),
                          tilt_deg=float(rng.uniform(70, 90)), dist=dist())
        poses[name] = np.array([*rng.uniform(np.asarray(lo) + 1, np.asarray(hi) - 1),
                                rng.uniform(-np.pi, np.pi)])
    wps = _wander(rng, lo, hi, int(rng.integers(12, 30)))
    traj = _steer(np.concatenate([wps, wps[:1]]), rng, speed=float(rng.uniform(0.06, 0.14)))
    return _observe("random", cams, poses, traj, rng,
                    pixel_noise_std=float(rng.uniform(1.0, 3.0)),
                    false_rate=float(rng.choice([0.0, 0.01, 0.02])),
                    object_height=float(rng.uniform(0.8, 1.4)))


LAYOUTS: dict[str, Callable[..., tuple[Scenario, dict]]] = {
    "corridor": corridor, "grid": grid, "mixed": mixed_room, "tower": tower,
    "random": random_room,
}


def generate(layout: str, seed: int = 0) -> tuple[Scenario, dict]:
    """Scenario + truth for a named layout (:data:`LAYOUTS`)."""
    return LAYOUTS[layout](seed=seed)


def renoise(sc: Scenario, truth: dict, seed: int) -> Scenario:
    """The same scenario with the pixel noise drawn again (seed ``seed``).

    Cameras, trajectory, which rows exist and the false detections stay as they are; every
    true row becomes its exact projection plus fresh N(0, pixel_noise_std). Repeating a run
    over such draws separates an estimator's consistency from the luck of one draw: the
    errors of all cameras share one gauge chain, so a single draw's "inside 95 %" fraction
    scatters widely even for the exact posterior (docs/benchmarks/slat.md, "Consistency").
    """
    rng = np.random.default_rng(seed)
    traj = np.asarray(truth["trajectory"], float)
    uv = sc.uv.copy()
    true_row = np.ones(len(sc.t), bool)
    true_row[np.asarray(truth["false_rows"], int)] = False
    for ci, (n, m) in enumerate(zip(sc.camera_names, models_from_scenario(sc))):
        rows = np.flatnonzero(true_row & (sc.cam == ci))
        if not rows.size:
            continue
        p = truth["cameras"][n]
        exact, _ = m.project(traj[sc.t[rows]],
                             np.broadcast_to([p["x"], p["y"], p["yaw"]], (rows.size, 3)))
        uv[rows] = exact + rng.normal(0, sc.pixel_noise_std, exact.shape)
    return Scenario(sc.object_height, sc.pixel_noise_std, sc.velocity_noise_std, sc.cameras,
                    sc.t.copy(), sc.cam.copy(), uv, dict(sc.extra, noise_seed=seed))
