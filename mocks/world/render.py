"""Vectorised ray casting through OpenCV's distorted camera model.

Every image sample is undistorted exactly to a ray (:mod:`mocks.world.optics`), intersected
with the scene's primitives (textured rectangles, spheres, discs), shaded, box-filtered down
from the supersampling grid, then blurred, exposed and given noise like a sensor.

Texture filtering is trilinear mip-mapping (GPU style): each sample picks the pyramid level
whose texel matches the sample's footprint on the surface, so minified textures do not alias;
supersampling (``s x s`` samples per pixel) anti-aliases silhouettes.

Public entry points: :func:`render_plane_view` (one flat texture, e.g. an LCD showing a
pattern), :func:`render_primitives` (what the scene renderer uses), :func:`project_points`
(exactly ``cv2.projectPoints``). Colour images are BGR, as everywhere in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from mocks.world.mip import Mip
from mocks.world.optics import check_dist, project_points
from mocks.world.rays import Rays, camera_rays

__all__ = [
    "Box", "Disc", "Mip", "Rays", "Rect", "Sensor", "Sphere", "bounding_sphere", "camera_rays",
    "project_points", "render_layered", "render_plane_view", "render_primitives",
]


# -- primitives ------------------------------------------------------------------------------
@dataclass
class Rect:
    """A flat rectangle, textured in part or whole, seen from both sides.

    Plane coordinates ``(a, b)`` in metres: point ``origin + a * axis_u + b * axis_v`` with
    ``0 <= a <= size_m[0]``, ``0 <= b <= size_m[1]``. The texture covers
    ``tex_offset_m + [0, W texel_m] x [0, H texel_m]``; texture pixel (i, j) is the square whose
    centre is at ``tex_offset_m + ((j + 0.5) texel_m, (i + 0.5) texel_m)``. Outside the texture
    the rectangle shows ``border`` (an LCD bezel); so does its back when ``one_sided`` (the
    front is seen by viewers on the side opposite to ``normal = axis_u x axis_v``).
    """

    origin: np.ndarray                      # (3,) world
    axis_u: np.ndarray                      # (3,) unit, along texture columns
    axis_v: np.ndarray                      # (3,) unit, along texture rows
    size_m: tuple[float, float]
    texture: Mip | None = None
    texel_m: float = 0.005
    tex_offset_m: tuple[float, float] = (0.0, 0.0)
    border: tuple[float, ...] = (0.0, 0.0, 0.0)   # BGR 0..255
    shade: float = 1.0                      # lighting factor (1: emissive/fully lit)
    one_sided: bool = False                 # seen from behind (+normal side): border only
    name: str = ""

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, float)
        self.axis_u = _unit(self.axis_u)
        self.axis_v = _unit(self.axis_v)
        if abs(float(self.axis_u @ self.axis_v)) > 1e-9:
            raise ValueError(f"rect {self.name!r}: axis_u and axis_v must be perpendicular")
        self.normal = np.cross(self.axis_u, self.axis_v)


@dataclass
class Sphere:
    """A ball of flat colour, lit from the viewer (``emissive``: no shading at all)."""

    centre: np.ndarray
    radius_m: float
    colour: tuple[float, ...] = (255.0, 255.0, 255.0)
    emissive: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, float)


@dataclass
class Box:
    """An axis-aligned box whose faces are :class:`Rect` s, tested in one slab test.

    ``faces[2 * axis + side]`` is the face at ``lo[axis]`` (side 0) or ``hi[axis]`` (side 1),
    or None for a face no ray can reach (a crate's bottom on the floor). ``inside``: the camera
    is inside (a room), so rays hit the face where they leave the box.
    """

    lo: np.ndarray
    hi: np.ndarray
    faces: list[Rect | None]
    inside: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        self.lo = np.asarray(self.lo, float)
        self.hi = np.asarray(self.hi, float)
        if len(self.faces) != 6:
            raise ValueError(f"box {self.name!r}: expected 6 faces (None for unused)")


@dataclass
class Disc:
    """A flat disc of flat colour (a marker sticker), seen from both sides."""

    centre: np.ndarray
    normal: np.ndarray
    radius_m: float
    colour: tuple[float, ...] = (255.0, 255.0, 255.0)
    name: str = ""

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, float)
        self.normal = _unit(self.normal)


@dataclass
class Sensor:
    """What happens after the lens: optical blur, exposure, noise, quantisation.

    ``blur_px`` is the Gaussian sigma of the optics in pixels; ``exposure`` multiplies the
    scene radiance; ``noise_std`` is read noise in grey levels (0..255) and ``shot_noise``
    scales a signal-dependent term ``sqrt(shot_noise * value)``; ``seed`` makes it repeatable.
    """

    blur_px: float = 0.0
    exposure: float = 1.0
    noise_std: float = 0.0
    shot_noise: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float).reshape(3)
    n = np.linalg.norm(v)
    if n == 0:
        raise ValueError("zero-length direction")
    return v / n


# -- culling ---------------------------------------------------------------------------------
def bounding_sphere(p: object) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius of a sphere enclosing the primitive."""
    if isinstance(p, Rect):
        half = 0.5 * (p.size_m[0] * p.axis_u + p.size_m[1] * p.axis_v)
        return p.origin + half, float(np.linalg.norm(half))
    if isinstance(p, (Sphere, Disc)):
        return p.centre, float(p.radius_m)
    if isinstance(p, Box):
        return 0.5 * (p.lo + p.hi), float(0.5 * np.linalg.norm(p.hi - p.lo))
    raise TypeError(f"unknown primitive {type(p).__name__}")


def _tiles_hit(rays: Rays, centre_cam: np.ndarray, radius: float) -> np.ndarray:
    """(T,) bool: tiles whose cone of rays may meet the sphere (conservative)."""
    dist = float(np.linalg.norm(centre_cam))
    if dist <= radius:
        return np.ones(len(rays.axis), bool)
    ang = np.arccos(np.clip(rays.axis @ centre_cam / dist, -1, 1))
    return ang <= rays.half_angle + np.arcsin(radius / dist) + 1e-9


def _local_index(starts: np.ndarray, tiles: np.ndarray, r0: int) -> np.ndarray:
    """Indices (relative to ray ``r0``) of all rays of the given tiles."""
    lo, hi = starts[tiles] - r0, starts[tiles + 1] - r0
    lens = hi - lo
    return np.repeat(lo - np.cumsum(lens) + lens, lens) + np.arange(int(lens.sum()))


# -- the ray caster --------------------------------------------------------------------------
def render_primitives(
    prims: list, R_cam_world: np.ndarray, t_cam_world: np.ndarray, K: np.ndarray,
    dist: np.ndarray | list | None, image_size: tuple[int, int], *, supersample: int = 2,
    background: float | tuple[float, ...] = 0.0, channels: int = 3,
    sensor: Sensor | None = None,
) -> np.ndarray:
    """Render primitives seen by a camera.

    Parameters
    ----------
    prims : list of :class:`Rect`, :class:`Box`, :class:`Sphere`, :class:`Disc` (world).
    R_cam_world, t_cam_world : (3, 3), (3,) world-to-camera, ``x_cam = R X + t``.
    K, dist, image_size : the camera (OpenCV model, ``image_size = (w, h)``).
    supersample : samples per pixel along each axis.
    background : grey level or BGR for rays that hit nothing.
    channels : 1 (grey) or 3 (BGR) in the output.
    sensor : blur, exposure, noise; None renders the ideal image.

    Returns
    -------
    (h, w) or (h, w, 3) uint8.
    """
    w, h = int(image_size[0]), int(image_size[1])
    s = int(supersample)
    rays = camera_rays(K, dist, (w, h), s)
    R = np.asarray(R_cam_world, float)
    t = np.asarray(t_cam_world, float).reshape(3)
    colour, _ = _cast_all(prims, rays, R, t, background, with_depth=False)
    return _finish(colour, rays, (w, h), s, channels, sensor)


def _cast_all(prims: list, rays: Rays, R: np.ndarray, t: np.ndarray,
              background: float | tuple[float, ...], *, with_depth: bool
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """Colour (N, 3) and, if asked, depth (N,) of every ray against ``prims``."""
    centre = -R.T @ t
    hits = [_tiles_hit(rays, R @ c + t, r) for c, r in map(bounding_sphere, prims)]
    n = len(rays.valid)
    colour = np.empty((n, 3), np.float32)
    colour[:] = np.broadcast_to(np.asarray(background, np.float32), (3,))
    depth = np.empty(n) if with_depth else None
    # Chunks of whole tiles keep the temporaries small (cache-friendly, no page-fault storms
    # from huge allocations) and let each primitive skip the tiles it cannot touch.
    ntiles = len(rays.axis)
    per_chunk = max(1, _CHUNK_RAYS // max(1, n // ntiles))
    for ta in range(0, ntiles, per_chunk):
        tb = min(ntiles, ta + per_chunk)
        r0, r1 = int(rays.starts[ta]), int(rays.starts[tb])
        _cast_chunk(prims, [hh[ta:tb] for hh in hits], rays, ta, r0, r1, R, centre,
                    colour[r0:r1], None if depth is None else depth[r0:r1])
    return colour, depth


def _finish(colour: np.ndarray, rays: Rays, size: tuple[int, int], s: int, channels: int,
            sensor: Sensor | None) -> np.ndarray:
    w, h = size
    grid = np.empty_like(colour)
    grid[rays.order] = colour
    img = grid.reshape(h * s, w * s, 3)
    if s > 1:   # exact box filter for an integer factor
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    if channels == 1:
        img = img @ np.array([0.114, 0.587, 0.299], np.float32)   # BGR to luma, as cv2
    return _sense(img, sensor)


def render_layered(
    static_prims: list, dynamic_prims: list, R_cam_world: np.ndarray, t_cam_world: np.ndarray,
    K: np.ndarray, dist: np.ndarray | list | None, image_size: tuple[int, int], *,
    cache: dict, static_key: object, supersample: int = 2,
    background: float | tuple[float, ...] = 0.0, channels: int = 3,
    sensor: Sensor | None = None,
) -> np.ndarray:
    """:func:`render_primitives` of ``static_prims + dynamic_prims``, reusing the static layer.

    A static camera looking at a static room while only a marker or a screen moves repeats the
    same ray casts every frame. The static layer (colour and depth of every ray) is kept in
    ``cache`` under the pose, the camera and ``static_key`` (change it whenever the static
    primitives change); each frame then casts only the rays near the dynamic primitives and
    keeps their hits that are nearer than the static depth. The result is the same image.
    """
    w, h = int(image_size[0]), int(image_size[1])
    s = int(supersample)
    rays = camera_rays(K, dist, (w, h), s)
    R = np.asarray(R_cam_world, float)
    t = np.asarray(t_cam_world, float).reshape(3)
    centre = -R.T @ t
    key = (static_key, R.tobytes(), t.tobytes(), np.asarray(K, float).tobytes(),
           check_dist(dist).tobytes(), (w, h), s, np.asarray(background, np.float32).tobytes())
    if cache.get("key") != key:
        colour, depth = _cast_all(static_prims, rays, R, t, background, with_depth=True)
        cache.clear()
        cache.update(key=key, colour=colour, depth=depth)
    colour = cache["colour"].copy()
    depth = cache["depth"].copy()
    for p in dynamic_prims:
        c_w, rad = bounding_sphere(p)
        tiles = np.nonzero(_tiles_hit(rays, R @ c_w + t, rad))[0]
        if len(tiles) == 0:
            continue
        idx = _local_index(rays.starts, tiles, 0)
        idx = idx[rays.valid[idx]]
        dc = rays.d_soa[:, idx]
        D = tuple(dc[0] * float(R[0, k]) + dc[1] * float(R[1, k]) + dc[2] * float(R[2, k])
                  for k in range(3))
        tt = _hit(p, centre, D)
        near = tt < depth[idx]
        if not near.any():
            continue
        sel = idx[near]
        depth[sel] = tt[near]
        colour[sel] = _shade(p, centre, _take(D, np.nonzero(near)[0]), tt[near],
                             rays.omega[sel])
    return _finish(colour, rays, (w, h), s, channels, sensor)


_CHUNK_RAYS = 1 << 16


def _cast_chunk(prims: list, hits: list[np.ndarray], rays: Rays, ta: int, r0: int, r1: int,
                R: np.ndarray, centre: np.ndarray, out: np.ndarray,
                depth_out: np.ndarray | None = None) -> None:
    # World directions as three contiguous component arrays: (N, 3) @ (3, 3) products are
    # slow in numpy, scaled sums of contiguous vectors are fast.
    dc = rays.d_soa[:, r0:r1]
    D = tuple(dc[0] * float(R[0, k]) + dc[1] * float(R[1, k]) + dc[2] * float(R[2, k])
              for k in range(3))
    n = r1 - r0
    best = np.full(n, np.inf)
    who = np.full(n, -1, np.int32)
    face = np.zeros(n, np.int8)           # which face of a Box
    for k, (p, hit) in enumerate(zip(prims, hits)):
        if not hit.any():
            continue
        idx = slice(None) if hit.all() else _local_index(rays.starts, np.nonzero(hit)[0] + ta, r0)
        if isinstance(p, Box):
            tt, f = _hit_box(p, centre, _take(D, idx))
        else:
            tt, f = _hit(p, centre, _take(D, idx)), None
        if isinstance(idx, slice):
            closer = tt < best
            sel = closer
        else:
            closer = tt < best[idx]
            sel = idx[closer]
        best[sel] = tt[closer]
        who[sel] = k
        if f is not None:
            face[sel] = f[closer]
    who[~rays.valid[r0:r1]] = -1
    if depth_out is not None:
        depth_out[:] = np.where(who >= 0, best, np.inf)
    omega = rays.omega[r0:r1]
    for k in np.unique(who):
        if k < 0:
            continue
        m = np.nonzero(who == k)[0]
        p = prims[k]
        if not isinstance(p, Box):
            out[m] = _shade(p, centre, _take(D, m), best[m], omega[m])
            continue
        for f in np.unique(face[m]):
            mf = m[face[m] == f]
            rect = p.faces[int(f)]
            if rect is not None:
                out[mf] = _shade(rect, centre, _take(D, mf), best[mf], omega[mf])


Dirs = tuple  # (x, y, z): three (N,) arrays of unit ray directions in the world


def _take(D: Dirs, idx: slice | np.ndarray) -> Dirs:
    return D if isinstance(idx, slice) else (D[0][idx], D[1][idx], D[2][idx])


def _dot(D: Dirs, v: np.ndarray) -> np.ndarray:
    return D[0] * float(v[0]) + D[1] * float(v[1]) + D[2] * float(v[2])


def _hit(p: object, c: np.ndarray, D: Dirs) -> np.ndarray:
    """Distance along each unit ray to the primitive (inf on a miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if isinstance(p, Rect):
            rel = c - p.origin
            tt = float(-(rel @ p.normal)) / _dot(D, p.normal)
            a = float(rel @ p.axis_u) + tt * _dot(D, p.axis_u)
            b = float(rel @ p.axis_v) + tt * _dot(D, p.axis_v)
            ok = (tt > 1e-6) & (a >= 0) & (a <= p.size_m[0]) & (b >= 0) & (b <= p.size_m[1])
        elif isinstance(p, Disc):
            rel = c - p.centre
            tt = float(-(rel @ p.normal)) / _dot(D, p.normal)
            q2 = sum((float(rel[k]) + tt * D[k]) ** 2 for k in range(3))
            ok = (tt > 1e-6) & (q2 <= p.radius_m ** 2)
        elif isinstance(p, Sphere):
            rel = c - p.centre
            bq = _dot(D, rel)
            disc = bq * bq - float(rel @ rel - p.radius_m ** 2)
            tt = -bq - np.sqrt(np.maximum(disc, 0.0))
            ok = (disc >= 0) & (tt > 1e-6)
        else:
            raise TypeError(f"unknown primitive {type(p).__name__}")
    return np.where(ok, tt, np.inf)


def _hit_box(p: Box, c: np.ndarray, D: Dirs) -> tuple[np.ndarray, np.ndarray]:
    """Slab test: distance to the face each ray meets (entering, or leaving when ``inside``)
    and that face's index ``2 * axis + side``; inf on a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        enter, leave, enter_side, leave_side = [], [], [], []
        for k in range(3):
            pos = D[k] >= 0
            t_lo = (float(p.lo[k]) - float(c[k])) / D[k]
            t_hi = (float(p.hi[k]) - float(c[k])) / D[k]
            enter.append(np.where(pos, t_lo, t_hi))
            leave.append(np.where(pos, t_hi, t_lo))
            enter_side.append(np.where(pos, 0, 1).astype(np.int8))
            leave_side.append(np.where(pos, 1, 0).astype(np.int8))
        enter_t, leave_t = np.stack(enter), np.stack(leave)
        if p.inside:
            axis = np.argmin(leave_t, axis=0)
            tt = np.take_along_axis(leave_t, axis[None], 0)[0]
            side = np.choose(axis, leave_side)
            ok = tt > 1e-6
        else:
            axis = np.argmax(enter_t, axis=0)
            tt = np.take_along_axis(enter_t, axis[None], 0)[0]
            side = np.choose(axis, enter_side)
            ok = (tt > 1e-6) & (tt <= leave_t.min(axis=0))
    face = (2 * axis + side).astype(np.int8)
    return np.where(ok, tt, np.inf), face


def _shade(p: object, c: np.ndarray, D: Dirs, tt: np.ndarray,
           omega: np.ndarray) -> np.ndarray:
    n = len(tt)
    if isinstance(p, Rect):
        rel = c - p.origin
        a = float(rel @ p.axis_u - p.tex_offset_m[0]) + tt * _dot(D, p.axis_u)
        b = float(rel @ p.axis_v - p.tex_offset_m[1]) + tt * _dot(D, p.axis_v)
        out = np.empty((n, 3), np.float32)
        out[:] = np.asarray(p.border, np.float32)
        if p.texture is not None:
            col = a / p.texel_m - 0.5
            row = b / p.texel_m - 0.5
            inside = ((col >= -0.5) & (col <= p.texture.width - 0.5)
                      & (row >= -0.5) & (row <= p.texture.height - 0.5))
            dn = _dot(D, p.normal)
            if p.one_sided:   # the front faces viewers on the -normal side
                inside &= dn > 0
            cos = np.maximum(np.abs(dn[inside]), 0.05)
            lod = np.log2(np.maximum(tt[inside] * omega[inside] / (cos * p.texel_m), 1e-9))
            out[inside] = p.texture.sample(col[inside], row[inside], lod)
        return out * np.float32(p.shade)
    if isinstance(p, Sphere):
        col = np.asarray(p.colour, np.float32)
        if p.emissive:
            return np.broadcast_to(col, (n, 3)).copy()
        # Lit from the viewer: brightness follows the cosine between the normal and the ray.
        rel = c - p.centre
        lam = -sum((float(rel[k]) + tt * D[k]) * D[k] for k in range(3)) / p.radius_m
        lam = np.clip(lam, 0, 1).astype(np.float32)
        return col * (0.55 + 0.45 * lam)[:, None]
    if isinstance(p, Disc):
        return np.broadcast_to(np.asarray(p.colour, np.float32), (n, 3)).copy()
    raise TypeError(f"unknown primitive {type(p).__name__}")


def _sense(img: np.ndarray, sensor: Sensor | None) -> np.ndarray:
    if sensor is None:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    img = img * np.float32(sensor.exposure)
    if sensor.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sensor.blur_px, borderType=cv2.BORDER_REFLECT)
    if sensor.noise_std > 0 or sensor.shot_noise > 0:
        var = sensor.noise_std ** 2 + sensor.shot_noise * np.maximum(img, 0)
        img = img + sensor.rng.standard_normal(img.shape, np.float32) * np.sqrt(var)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# -- one flat texture (the early API for the intrinsics benchmarks) --------------------------
def render_plane_view(
    texture: np.ndarray, pixel_pitch_m: float, R_cam_plane: np.ndarray,
    t_cam_plane: np.ndarray, K: np.ndarray, dist: np.ndarray | list | None,
    image_size: tuple[int, int], *, supersample: int = 3, noise_std: float = 0.0,
    blur_px: float = 0.0, background: float | tuple[float, ...] = 0.0, exposure: float = 1.0,
    seed: int | None = 0,
) -> np.ndarray:
    """Render a flat texture (an LCD showing ``texture`` 1:1) through the distorted camera.

    Plane frame: texture pixel ``(i, j)`` (row i, column j) is the square of side
    ``pixel_pitch_m`` centred at ``((j + 0.5) p, (i + 0.5) p, 0)``; the texture covers
    ``[0, W p] x [0, H p]`` on ``z = 0``. A plane point ``X_plane`` is seen at
    ``cv2.projectPoints(X_plane, R_cam_plane, t_cam_plane, K, dist)``.

    Parameters
    ----------
    texture : (H, W) grey or (H, W, 3) BGR uint8.
    pixel_pitch_m : side of one texture pixel on the plane (m).
    R_cam_plane, t_cam_plane : (3, 3), (3,) plane-to-camera, ``x_cam = R X_plane + t``.
    K : (3, 3); dist : OpenCV distortion (4, 5, 8 or 12); image_size : (w, h).
    supersample : samples per pixel per axis (anti-aliasing of the texture's outline).
    noise_std : Gaussian read noise (grey levels); blur_px : Gaussian optical blur sigma (px).
    background : grey or BGR where the plane is not seen; exposure : radiance gain.
    seed : noise seed.

    Returns
    -------
    (h, w) uint8 for a grey texture, (h, w, 3) for a colour one.
    """
    tex = np.asarray(texture)
    mip = Mip(tex)
    rect = Rect(origin=np.zeros(3), axis_u=(1, 0, 0), axis_v=(0, 1, 0),
                size_m=(mip.width * pixel_pitch_m, mip.height * pixel_pitch_m),
                texture=mip, texel_m=pixel_pitch_m, name="plane")
    sensor = Sensor(blur_px=blur_px, exposure=exposure, noise_std=noise_std,
                    rng=np.random.default_rng(seed))
    grey = tex.ndim == 2
    return render_primitives(
        [rect], R_cam_plane, t_cam_plane, K, dist, image_size, supersample=supersample,
        background=background, channels=1 if grey else 3, sensor=sensor)
