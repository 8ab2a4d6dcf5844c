"""Render a lit sphere through a camera (pure numbers): radiance per pixel, the silhouette area-sampled.

Radiance is evaluated at pixel centres; pixels the silhouette crosses are supersampled (an n x n
grid of sub-pixel rays, box filter) so the edge carries the true partial-area value. The simulator
(``acquire.sim``) renders whole frames with :func:`render_sphere`; the calibration's limb-bias model
(``calibrate.silhouette``) shades the few pixels it reads with :func:`render_pixels`.

Pixel coordinates are (x, y) = (column, row) of :class:`core.optics.PinholeCamera`; images are
indexed [row, col].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fresnel import fresnel_reflectance
from core.optics import PinholeCamera, angle_between, intersect_sphere
from core.radiance import SphereRadiance


@dataclass(frozen=True)
class Specular:
    """A glossy surface reflection: k * F(eta, v . h) * exp(-(angle(n, h) / width)^2), h = (l + v) / |l + v|.

    The Fresnel factor is taken at the microfacet angle (v . h), as in microfacet models, so it is
    constant across the highlight of a collimated light.

    ``leak`` is the fraction that passes a cross-polarized setup (0: perfect crossing).
    """
    strength: float = 0.0
    width_deg: float = 6.0
    leak: float = 0.0


def _shade(rays, centre_mm, radius_mm, light_dir, model: SphereRadiance, spec: Specular, polarization: str):
    t, n = intersect_sphere(rays, centre_mm, radius_mm)
    hit = np.isfinite(t)
    v = -rays
    n_safe = np.where(hit[..., None], n, v)
    rad = model.radiance_vectors(n_safe, light_dir, v)
    if spec.strength > 0:
        h = v + light_dir
        h = h / np.linalg.norm(h, axis=-1, keepdims=True)
        ang = angle_between(n, h)
        cos_i = np.clip(np.sum(n * light_dir, axis=-1), 0.0, 1.0)
        cos_h = np.clip(np.sum(v * h, axis=-1), 0.0, 1.0)
        lobe = spec.strength * fresnel_reflectance(cos_h, model.eta) * np.exp(-(np.degrees(ang) / spec.width_deg) ** 2)
        lobe = np.where(cos_i > 0, lobe, 0.0)
        factor = 1.0 if polarization == "parallel" else spec.leak
        rad = rad + (factor * lobe)[..., None]
    return np.where(hit[..., None], rad, 0.0), hit


def _box(camera: PinholeCamera, c: np.ndarray, radius_mm: float) -> tuple[int, int, int, int]:
    """(x0, x1, y0, y1), inclusive, of the pixels the sphere's silhouette can cover (padded)."""
    beta = np.arcsin(radius_mm / np.linalg.norm(c))
    pc = camera.project(c)
    r_px = camera.focal_px * np.tan(beta) * (1.0 + abs(c[0]) / c[2] + abs(c[1]) / c[2]) + 3
    if camera.distortion is not None:
        r_px = 1.2 * r_px + 4
    x0, x1 = int(max(np.floor(pc[0] - r_px), 0)), int(min(np.ceil(pc[0] + r_px), camera.width_px - 1))
    y0, y1 = int(max(np.floor(pc[1] - r_px), 0)), int(min(np.ceil(pc[1] + r_px), camera.height_px - 1))
    return x0, x1, y0, y1


def _supersampled(camera, xs, ys, supersample, shade) -> np.ndarray:
    """The box-filtered radiance (N, 3) of pixels (xs, ys) from an n x n grid of sub-pixel rays."""
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    oy, ox = np.meshgrid(offs, offs, indexing="ij")
    sx = xs[:, None] + ox.ravel()[None, :]
    sy = ys[:, None] + oy.ravel()[None, :]
    return shade(camera.rays(sx, sy)).mean(axis=1)


def render_sphere(camera: PinholeCamera, *, centre_mm, radius_mm: float, light_dir, model: SphereRadiance,
                  specular: Specular = Specular(), polarization: str = "cross", ambient: float = 0.0,
                  supersample: int = 8) -> np.ndarray:
    """Radiance image (rows, cols, 3) float64 of one sphere on a black background.

    ``ambient`` is a uniform radiance added everywhere (stray light in the box).
    """
    light_dir = np.asarray(light_dir, dtype=np.float64)
    light_dir = light_dir / np.linalg.norm(light_dir)
    c = np.asarray(centre_mm, dtype=np.float64)
    img = np.zeros((camera.height_px, camera.width_px, 3))
    x0, x1, y0, y1 = _box(camera, c, radius_mm)
    if x1 < x0 or y1 < y0:
        return img + ambient
    beta = np.arcsin(radius_mm / np.linalg.norm(c))
    ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    axis = c / np.linalg.norm(c)
    rays = camera.rays(xs, ys)
    ang = angle_between(rays, np.broadcast_to(axis, rays.shape))
    rad, hit = _shade(rays, c, radius_mm, light_dir, model, specular, polarization)
    # pixels near the silhouette: the angular distance to the cone edge is within ~1 pixel
    edge = np.abs(ang - beta) < 1.5 / camera.focal_px
    if supersample > 1 and np.any(edge):
        ey, ex = np.nonzero(edge)
        rad[ey, ex] = _supersampled(camera, xs[ey, ex], ys[ey, ex], supersample,
                                    lambda r: _shade(r, c, radius_mm, light_dir, model, specular, polarization)[0])
    img[y0:y1 + 1, x0:x1 + 1] = rad
    return img + ambient


def render_pixels(camera: PinholeCamera, xs, ys, *, centre_mm, radius_mm: float, light_dir,
                  model: SphereRadiance, supersample: int = 4, channel: int = 1) -> np.ndarray:
    """One channel (N,) float32 of :func:`render_sphere` (no specular, no ambient) at integer pixels
    (xs, ys): pixels the silhouette crosses are supersampled, the others shaded at their centre.

    For callers that look at a few pixels only (the silhouette's limb-bias model reads the edge
    along a few hundred radial lines): the work follows the pixels asked for, not the frame.
    """
    light_dir = np.asarray(light_dir, dtype=np.float64)
    light_dir = light_dir / np.linalg.norm(light_dir)
    c = np.asarray(centre_mm, dtype=np.float64)
    xs, ys = np.asarray(xs, dtype=np.float64).ravel(), np.asarray(ys, dtype=np.float64).ravel()
    beta = np.arcsin(radius_mm / np.linalg.norm(c))
    rays = camera.rays(xs, ys)
    ang = np.arccos(np.clip(rays @ (c / np.linalg.norm(c)), -1.0, 1.0))

    def shade(r):
        return _shade(r, c, radius_mm, light_dir, model, Specular(), "cross")[0][..., channel]

    val = shade(rays)
    edge = np.abs(ang - beta) < 1.5 / camera.focal_px
    if supersample > 1 and np.any(edge):
        val[edge] = _supersampled(camera, xs[edge], ys[edge], supersample, lambda r: shade(r)[..., None])[:, 0]
    return val.astype(np.float32)
