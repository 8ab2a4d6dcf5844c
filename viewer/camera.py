"""Orbit camera and light direction (core: numpy in, numpy out).

Conventions
-----------
- World space is the mesh's own space, y up. The camera orbits the centre of the mesh's bounding
  box; the mesh itself never moves, so curvature stays in mesh units.
- Matrices are 4x4 float64 acting on column vectors (``clip = proj @ view @ p``); upload them to
  OpenGL transposed (column-major).
- The light direction is given in the *view* frame (``x`` right, ``y`` up, ``z`` towards the
  camera): azimuth 0 is a headlight, 90 deg lights from the right, 180 deg from behind. It turns
  with the camera, so a turntable sequence is the object spinning under a fixed light and camera.
- Image sizes are ``(width, height)`` as moderngl takes them; pixel ``(row, col)`` has its centre
  at NDC ``x = (col + 0.5) / width * 2 - 1``, ``y = 1 - (row + 0.5) / height * 2`` (row 0 at top).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A perspective camera.

    Attributes
    ----------
    eye : ndarray (3,)
        Position in world units.
    view, proj : ndarray (4, 4)
        World to eye, eye to clip (OpenGL conventions, column vectors).
    width, height : int
        Image size in pixels.
    """
    eye: np.ndarray
    view: np.ndarray
    proj: np.ndarray
    width: int
    height: int

    @property
    def view_proj(self) -> np.ndarray:
        return self.proj @ self.view

    def light_to_world(self, light_view) -> np.ndarray:
        """A direction in the view frame, as a unit world vector."""
        d = self.view[:3, :3].T @ np.asarray(light_view, dtype=np.float64)
        return d / np.linalg.norm(d)


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World-to-eye matrix of a camera at ``eye`` looking at ``target`` (OpenGL: looks down -z).

    Examples
    --------
    >>> m = look_at([0, 0, 5], [0, 0, 0])
    >>> (m @ [0, 0, 0, 1]).tolist()
    [0.0, 0.0, -5.0, 1.0]
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:
        raise ValueError("up: parallel to the viewing direction")
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_rad: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (``fov_y_rad`` full vertical angle, depth to -1..1).

    Examples
    --------
    >>> p = perspective(math.radians(90), 1.0, 1.0, 10.0)
    >>> float((p @ [0, 0, -1, 1])[2] / (p @ [0, 0, -1, 1])[3])  # the near plane maps to depth -1
    -1.0
    """
    if not (0 < fov_y_rad < math.pi and aspect > 0 and far > near > 0):
        raise ValueError("perspective: expected 0 < fov_y_rad < pi, aspect > 0, 0 < near < far")
    t = 1.0 / math.tan(fov_y_rad / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = t / aspect, t
    m[2, 2], m[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def direction_from_angles(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """Unit vector in the view frame: azimuth from +z (towards the camera) to +x (right), elevation up.

    Examples
    --------
    >>> direction_from_angles(math.pi / 2, 0.0).round(12).tolist()
    [1.0, 0.0, 0.0]
    """
    ce = math.cos(elevation_rad)
    return np.array([math.sin(azimuth_rad) * ce, math.sin(elevation_rad), math.cos(azimuth_rad) * ce])


def orbit_camera(centre, radius: float, *, width: int, height: int, azimuth_rad: float = 0.0,
                 elevation_rad: float = 0.0, zoom: float = 1.0, fov_y_rad: float = math.radians(30.0)) -> Camera:
    """A camera orbiting ``centre`` that frames a bounding sphere of ``radius`` (zoom 1).

    Azimuth turns about +y (0: camera on +z looking towards -z), elevation raises the camera;
    elevation is kept within +-89 deg so that "up" stays defined.

    Examples
    --------
    >>> cam = orbit_camera([0, 0, 0], 1.0, width=64, height=64)
    >>> bool(cam.eye[2] > 1.0 and abs(cam.eye[0]) < 1e-12)
    True
    """
    if not radius > 0 or not zoom > 0:
        raise ValueError("orbit_camera: radius and zoom must be > 0")
    centre = np.asarray(centre, dtype=np.float64)
    el = max(min(elevation_rad, math.radians(89.0)), math.radians(-89.0))
    aspect = width / height
    half = math.atan(math.tan(fov_y_rad / 2) * min(1.0, aspect))  # the narrower half-angle
    dist = radius / math.sin(half) / zoom
    offset = dist * np.array([math.sin(azimuth_rad) * math.cos(el), math.sin(el),
                              math.cos(azimuth_rad) * math.cos(el)])
    eye = centre + offset
    near = max(dist - 1.5 * radius, dist * 1e-3)
    far = dist + 1.5 * radius
    return Camera(eye=eye, view=look_at(eye, centre), proj=perspective(fov_y_rad, aspect, near, far),
                  width=int(width), height=int(height))


def pixel_rays(camera: Camera, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """World rays through pixel centres: ``(origins (N, 3), unit directions (N, 3))``."""
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    x = (cols + 0.5) / camera.width * 2 - 1
    y = 1 - (rows + 0.5) / camera.height * 2
    inv = np.linalg.inv(camera.view_proj)
    far = np.stack([x, y, np.ones_like(x), np.ones_like(x)], axis=-1) @ inv.T
    far = far[:, :3] / far[:, 3:]
    d = far - camera.eye
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.broadcast_to(camera.eye, d.shape).copy(), d
