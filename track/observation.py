"""The SLAT observation model (design section 3; paper eq. 2).

A camera stands at ground position (x, y) and known ``height``, turned by ``yaw`` about world z
and tilted by a known ``tilt`` below the horizon: ``R_wc = Rz(yaw) @ Ry(tilt) @ R0``. It sees the
object, which moves at a known ``object_height``, through OpenCV's pinhole + distortion model.
The paper's overhead model is the special case tilt = pi/2 without distortion.

Everything is vectorised over leading axes so that sigma points and whole trajectories project in
one call. With the ground offset of the object from the camera written in the camera's yaw frame,
``a`` forward and ``b`` to the left, and ``dz = object_height - height``, the camera coordinates
are ``X_cam = (-b, -(sin(tilt) a + cos(tilt) dz), cos(tilt) a - sin(tilt) dz)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.errors import FormatError

__all__ = ["MIN_DEPTH_M", "CameraModel", "camera_model"]

# Points closer than this in front of the camera count as not visible (and make a sigma point
# invalid): the projection is singular at depth 0.
MIN_DEPTH_M = 0.05


@dataclass(frozen=True)
class CameraModel:
    """Known part of one camera: intrinsics, mounting height and tilt, and the object height."""

    K: np.ndarray            # (3, 3)
    dist: np.ndarray         # (8,) k1, k2, p1, p2, k3, k4, k5, k6 (zero padded)
    image_size: tuple[int, int]
    height_m: float
    tilt_rad: float
    object_height_m: float

    @property
    def dz_m(self) -> float:
        return self.object_height_m - self.height_m

    @property
    def max_radius2(self) -> float:
        """Squared normalised radius where the radial distortion folds back (r_d stops growing
        with r): rays beyond it do not reach the image through a real lens, and the polynomial
        would put them at a second, wrong place. inf without such a fold."""
        cached = self.__dict__.get("_max_r2")
        if cached is None:
            k1, k2, _, _, k3, k4, k5, k6 = self.dist
            r = np.linspace(0.0, 4.0, 8001)
            r2 = r * r
            rd = r * (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
            fold = np.flatnonzero(np.diff(rd) <= 0)
            cached = float(r2[fold[0]]) if fold.size else np.inf
            object.__setattr__(self, "_max_r2", cached)
        return cached

    # ---------------------------------------------------------------- forward model
    def camera_coords(self, obj_xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Object in camera coordinates: obj_xy (..., 2), pose (..., 3) (x, y, yaw) -> (..., 3)."""
        dx = obj_xy[..., 0] - pose[..., 0]
        dy = obj_xy[..., 1] - pose[..., 1]
        cy, sy = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        a = cy * dx + sy * dy          # forward ground offset
        b = -sy * dx + cy * dy         # leftward ground offset
        ct, st = np.cos(self.tilt_rad), np.sin(self.tilt_rad)
        dz = self.dz_m
        return np.stack([-b, -(st * a + ct * dz), ct * a - st * dz], axis=-1)

    def project(self, obj_xy: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (..., 2) of the object and a validity mask (...,): in front of the camera and
        inside the radius where the lens distortion folds back."""
        X = self.camera_coords(np.asarray(obj_xy, float), np.asarray(pose, float))
        z = X[..., 2]
        ok = z > MIN_DEPTH_M
        zs = np.where(ok, z, 1.0)
        xn, yn = X[..., 0] / zs, X[..., 1] / zs
        ok &= xn * xn + yn * yn < self.max_radius2
        xd, yd = self._distort(xn, yn)
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        return np.stack([u, v], axis=-1), ok

    def in_image(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        w, h = self.image_size
        return ((uv[..., 0] >= -0.5 + margin_px) & (uv[..., 0] <= w - 0.5 - margin_px)
                & (uv[..., 1] >= -0.5 + margin_px) & (uv[..., 1] <= h - 0.5 - margin_px))

    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3, k4, k5, k6 = self.dist
        r2 = x * x + y * y
        rad = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def jacobian(self, obj_xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """d pixel / d (obj_x, obj_y, x, y, yaw), analytic: (..., 2), (..., 3) -> (..., 2, 5)."""
        obj_xy = np.asarray(obj_xy, float)
        pose = np.asarray(pose, float)
        dx = obj_xy[..., 0] - pose[..., 0]
        dy = obj_xy[..., 1] - pose[..., 1]
        cy, sy = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        a = cy * dx + sy * dy
        b = -sy * dx + cy * dy
        zero = np.zeros_like(a)
        # d(a, b) / d(obj_x, obj_y, x, y, yaw): the camera position enters as -obj.
        da = np.stack([cy, sy, -cy, -sy, b], axis=-1)
        db = np.stack([-sy, cy, sy, -cy, -a], axis=-1)
        ct, st = np.cos(self.tilt_rad), np.sin(self.tilt_rad)
        X = self.camera_coords(obj_xy, pose)
        dX = np.stack([-db, -st * da, ct * da], axis=-2)          # (..., 3, 5)
        z = np.where(X[..., 2] > MIN_DEPTH_M, X[..., 2], 1.0)
        xn, yn = X[..., 0] / z, X[..., 1] / z
        dn = np.stack([np.stack([1 / z, zero, -xn / z], -1),
                       np.stack([zero, 1 / z, -yn / z], -1)], axis=-2)   # (..., 2, 3)
        D = self._distortion_jacobian(xn, yn)                            # (..., 2, 2)
        Kp = np.array([[self.K[0, 0], self.K[0, 1]], [0.0, self.K[1, 1]]])
        return Kp @ D @ dn @ dX

    def _distortion_jacobian(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3, k4, k5, k6 = self.dist
        r2 = x * x + y * y
        num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        dden = k4 + r2 * (2 * k5 + 3 * k6 * r2)
        rad = num / den
        drad = (dnum * den - num * dden) / den ** 2          # d rad / d r2
        dxx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
        dxy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
        dyx = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
        dyy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
        return np.stack([np.stack([dxx, dxy], -1), np.stack([dyx, dyy], -1)], axis=-2)

    # ---------------------------------------------------------------- inverse model
    def ground_offset(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inverse projection: pixels (..., 2) -> ground offset (a forward, b left) (..., 2)
        of the object from the camera in its yaw frame, and a validity mask (the ray must meet
        the object's plane in front of the camera)."""
        uv = np.asarray(uv, float)
        shape = uv.shape[:-1]
        pts = uv.reshape(-1, 1, 2)
        if pts.shape[0] == 0:
            return np.zeros((*shape, 2)), np.zeros(shape, bool)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
        n = cv2.undistortPoints(pts, self.K, self.dist, None, None, None, crit).reshape(-1, 2)
        xn, yn = n[:, 0], n[:, 1]
        ct, st = np.cos(self.tilt_rad), np.sin(self.tilt_rad)
        denom = ct * yn + st
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -self.dz_m / denom           # ray scale: X_cam = lam (xn, yn, 1)
        ok = np.isfinite(lam) & (lam > MIN_DEPTH_M)
        lam = np.where(ok, lam, 1.0)
        a = lam * (ct - st * yn)
        b = -lam * xn
        return np.stack([a, b], -1).reshape(*shape, 2), ok.reshape(shape)


def camera_model(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int], height_m: float,
                 tilt_rad: float, object_height_m: float) -> CameraModel:
    """Build a :class:`CameraModel`; ``dist`` may hold 0-8 OpenCV coefficients."""
    d = np.asarray(dist, float).ravel()
    if d.size > 8:
        raise FormatError(f"expected at most 8 distortion coefficients (k1..k6, p1, p2), "
                          f"got {d.size}")
    d8 = np.zeros(8)
    d8[: d.size] = d
    if object_height_m == height_m and abs(np.sin(tilt_rad)) < 1e-9:
        raise FormatError("a level camera at the object's height cannot locate it on the plane")
    return CameraModel(np.asarray(K, float), d8, tuple(image_size), float(height_m),
                       float(tilt_rad), float(object_height_m))


def models_from_scenario(sc) -> list[CameraModel]:
    """One :class:`CameraModel` per camera of a :class:`track.scenario.Scenario`, in order."""
    return [camera_model(c.K, c.dist, c.image_size, c.height, c.tilt_rad, sc.object_height)
            for c in sc.cameras.values()]
