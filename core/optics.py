"""The pinhole camera and sphere geometry shared by the simulator and the calibration (core: pure numbers).

Conventions (OpenCV): camera at the origin, x right, y down, z forward, millimetres. Images are
``(rows, cols)``; the centre of pixel ``[i, j]`` sits at image coordinates ``(x, y) = (j, i)``.
The default principal point is the image centre ``((W - 1) / 2, (H - 1) / 2)``.

Units: every point in the image is a pair named ``x``/``y`` (or ``..._xy``), x the column and y the
row, in pixels; arrays of them end in ``(..., 2)`` ordered (x, y). Array indices are ``[row, col]``.
Angles are radians, with the unit in the name where they are returned (``sphere_half_angle_rad``,
:func:`angle_between` returns radians); degrees appear only at the edges, named ``_deg``
(``Ellipse.angle_deg``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an undistorted pinhole camera.

    Attributes
    ----------
    width_px, height_px : int
        Image size (columns, rows) of the plane the coordinates refer to.
    focal_px : float
        Focal length in pixels (square pixels).
    cx, cy : float
        Principal point in pixels: x (column), y (row).
    distortion : tuple of float or None
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]) in normalised coordinates;
        ``rays`` undistorts and ``project`` distorts with them (cv2.undistortPoints / projectPoints).
    """
    width_px: int
    height_px: int
    focal_px: float
    cx: float
    cy: float
    distortion: tuple | None = None

    @classmethod
    def from_sensor(cls, *, width_px: int, height_px: int, sensor_width_mm: float, focal_length_mm: float,
                    principal_point_px=None, distortion=None) -> "PinholeCamera":
        """Intrinsics from the sensor width and focal length (pixel pitch = sensor width / columns).

        ``principal_point_px``: (x, y) = (cx, cy), default the image centre."""
        if width_px < 2 or height_px < 2:
            raise ValueError(f"width_px, height_px: expected at least 2, got {width_px}x{height_px}")
        focal_px = focal_length_mm * width_px / sensor_width_mm
        if principal_point_px is None:
            cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
        else:
            cx, cy = map(float, principal_point_px)
        dist = tuple(float(d) for d in distortion) if distortion is not None and any(distortion) else None
        return cls(int(width_px), int(height_px), float(focal_px), float(cx), float(cy), dist)

    def scaled(self, factor: float) -> "PinholeCamera":
        """The same camera on a plane resampled by ``factor`` (0.5 for 2x2 superpixels).

        A superpixel covering full-resolution pixels 2j, 2j+1 has its centre at 2j + 0.5, so
        x_half = (x_full - 0.5) / 2 for factor 0.5; in general x' = (x + 0.5) * factor - 0.5.
        """
        return PinholeCamera(int(round(self.width_px * factor)), int(round(self.height_px * factor)),
                             self.focal_px * factor, (self.cx + 0.5) * factor - 0.5,
                             (self.cy + 0.5) * factor - 0.5, self.distortion)

    def cropped(self, x0: int, y0: int, width_px: int, height_px: int) -> "PinholeCamera":
        """The same camera on the window of ``width_px`` x ``height_px`` pixels whose top-left pixel is ``(x0, y0)``."""
        return PinholeCamera(int(width_px), int(height_px), self.focal_px, self.cx - x0, self.cy - y0,
                             self.distortion)

    def _k(self) -> np.ndarray:
        return np.array([[self.focal_px, 0.0, self.cx], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])

    def rays(self, x, y) -> np.ndarray:
        """Unit view rays (..., 3) through image points ``x`` (column), ``y`` (row), in pixels."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if self.distortion is None:
            nx, ny = (x - self.cx) / self.focal_px, (y - self.cy) / self.focal_px
        else:
            import cv2
            pts = np.stack([x.ravel(), y.ravel()], axis=-1).reshape(-1, 1, 2)
            und = cv2.undistortPointsIter(pts, self._k(), np.array(self.distortion), None, None,  # type: ignore[call-overload]
                                          (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
            nx, ny = und[:, 0, 0].reshape(x.shape), und[:, 0, 1].reshape(x.shape)
        inv = 1.0 / np.sqrt(nx * nx + ny * ny + 1.0)
        return np.stack([nx * inv, ny * inv, inv], axis=-1)

    def project(self, points_mm) -> np.ndarray:
        """Image coordinates (..., 2), ordered (x, y) = (column, row), of camera-frame points (..., 3), z > 0."""
        p = np.asarray(points_mm, dtype=np.float64)
        if self.distortion is None:
            return np.stack([self.cx + self.focal_px * p[..., 0] / p[..., 2],
                             self.cy + self.focal_px * p[..., 1] / p[..., 2]], axis=-1)
        import cv2
        out, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self._k(), np.array(self.distortion))
        return out.reshape(p.shape[:-1] + (2,))


def intersect_sphere(rays, centre_mm, radius_mm):
    """First intersection of unit rays from the origin with a sphere.

    Returns
    -------
    t_mm : ndarray (...)
        Distance along each ray, NaN where the ray misses.
    normals : ndarray (..., 3)
        Outward unit normals at the hit points, NaN where the ray misses.
    """
    rays = np.asarray(rays, dtype=np.float64)
    c = np.asarray(centre_mm, dtype=np.float64)
    b = rays @ c
    disc = b * b - (c @ c - radius_mm * radius_mm)
    hit = disc >= 0
    t = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), np.nan)
    normals = (t[..., None] * rays - c) / radius_mm
    return t, normals


def angle_between(a, b) -> np.ndarray:
    """Angle (radians) between unit vectors along the last axis; robust near 0 and pi.

    Uses atan2(|a x b|, a . b), which stays accurate where arccos of a rounded dot product just
    beyond +-1 would return NaN or lose half the digits.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)


def sphere_half_angle_rad(radius_mm: float, distance_mm: float) -> float:
    """beta = asin(r / d), the half-angle a sphere subtends at the camera (docs/METHOD.md)."""
    if not distance_mm > radius_mm > 0:
        raise ValueError(f"distance_mm: expected distance > radius > 0, got d={distance_mm}, r={radius_mm}")
    return float(np.arcsin(radius_mm / distance_mm))


def sphere_conic(camera: PinholeCamera, centre_mm, radius_mm) -> np.ndarray:
    """The 3x3 symmetric conic matrix Q of a sphere's silhouette: q^T Q q = 0 for image points q = (x, y, 1).

    Exact for an undistorted camera; with lens distortion the outline is not a conic and this is
    the outline the undistorted image would show (the fits use rays, which are undistorted).
    """
    c = np.asarray(centre_mm, dtype=np.float64)
    m = np.outer(c, c) - (c @ c - radius_mm ** 2) * np.eye(3)
    a = np.array([[1.0, 0.0, -camera.cx], [0.0, 1.0, -camera.cy], [0.0, 0.0, camera.focal_px]])
    return a.T @ m @ a


class Ellipse(NamedTuple):
    """An image ellipse: a tuple ``(centre_xy_px, axes_px, angle_deg)``."""
    centre_xy_px: tuple[float, float]       # (x, y) = (column, row)
    axes_px: tuple[float, float]            # semi-axes (major, minor)
    angle_deg: float                        # of the major axis from +x (towards +y), in [0, 180)


def conic_to_ellipse(q: np.ndarray) -> Ellipse:
    """Centre (x, y), semi-axes (major, minor) and the angle (degrees, of the major axis from +x) of a conic.

    An :class:`Ellipse` (a plain tuple of the three, so ``centre, axes, angle = ...`` still reads it)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.max(np.abs(q))
    a2 = q[:2, :2]
    centre = np.linalg.solve(a2, -q[:2, 2])
    k = q[2, 2] + q[:2, 2] @ centre          # value at the centre: a2-form = -k on the ellipse
    w, v = np.linalg.eigh(a2)
    axes = np.sqrt(-k / w)
    order = np.argsort(axes)[::-1]
    axes = axes[order]
    major = v[:, order[0]]
    angle = float(np.degrees(np.arctan2(major[1], major[0]))) % 180.0
    return Ellipse((float(centre[0]), float(centre[1])), (float(axes[0]), float(axes[1])), angle)
