"""Cross-polarization check and light direction from the specular highlight (core: pure numbers).

With a polarizer on the light crossed with the one on the lens, the surface (specular) reflection
is removed at every angle; a polarizer on the lens alone removes it only near Brewster's angle
(about 55 deg for wax). A cross-polarized shot C and a parallel one P of the same sphere give,
at the mirror direction (the highlight),

    C = D + k S,    P = D + S    (D: subsurface light, S: specular, k: leak fraction),

so C = D + b (P - C) with b = k / (1 - k): around the highlight, C is fitted (linear least
squares) by a smooth surface for D plus b times the measured highlight shape P - C, and
k = b / (1 + b). The surface is a degree-4 polynomial on a disc of 3 highlight radii: measured
on simulated spheres it reads a 2 % leak as 2.0 %, where a cubic read it as 1.4 %. The parallel excess P - C is the specular light: its chromaticity should be the
illuminant's (dichromatic model), unlike D's (the material's).
The light direction is the mean over the highlight of each pixel's mirror direction
2 (n . v) n - v, weighted by the excess and by 1 / cos(phi) (the solid angle of normals one pixel
covers), so the mean is taken over the sphere of normals and not biased towards the view.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from acquire.optics import angle_between


@dataclass(frozen=True)
class PolarizationCheck:
    """Result for one sphere. Angles in degrees (it is a report), leak as a fraction."""
    leak: float
    leak_stderr: float
    highlight_pixels: int
    light_direction: tuple[float, float, float]
    light_disagreement_deg: float
    specular_xy: tuple[float, float]
    subsurface_xy: tuple[float, float]
    specular_to_illuminant_xy: float
    expected_leak_lens_only: float


def fresnel_polarization_leak(incidence_rad: float, eta: float) -> float:
    """Fraction of a specular reflection a lens-only analyzer passes when set to block s: Rp / (Rs + Rp)."""
    c = math.cos(incidence_rad)
    s = math.sin(incidence_rad)
    ct = math.sqrt(max(1 - (s / eta) ** 2, 0.0))
    rs = ((c - eta * ct) / (c + eta * ct)) ** 2
    rp = ((eta * c - ct) / (eta * c + ct)) ** 2
    return rp / (rs + rp) if rs + rp > 0 else 0.0


def check_polarization(cross: np.ndarray, parallel: np.ndarray, xy: np.ndarray, normals: np.ndarray,
                       views: np.ndarray, light_dir, *, to_xyz: np.ndarray, illuminant_xy,
                       eta: float = 1.44) -> PolarizationCheck:
    """Leak, dichromatic check and light direction from one sphere's cross and parallel radiance.

    Parameters
    ----------
    cross, parallel : ndarray (N, 3)
        White-balanced radiance of the sphere's pixels (the same pixels, same exposure scale).
    xy : ndarray (N, 2)
        Their image coordinates (for the ring fit).
    normals, views : ndarray (N, 3)
        Unit surface normals and unit vectors towards the camera.
    light_dir : (3,) the session's light direction.
    to_xyz : 3x3 white-balanced camera RGB -> XYZ; ``illuminant_xy`` the white point.
    """
    from calibrate.color import chromaticity

    ok = np.all(np.isfinite(cross), axis=1) & np.all(np.isfinite(parallel), axis=1)
    cross, parallel, xy, normals, views = cross[ok], parallel[ok], xy[ok], normals[ok], views[ok]
    g_c = cross.mean(axis=1)
    g_p = parallel.mean(axis=1)
    excess = g_p - g_c
    peak = float(np.percentile(excess, 99.9)) if excess.size else 0.0
    noise = 1.4826 * float(np.median(np.abs(excess - np.median(excess)))) + 1e-300
    if excess.size < 50 or peak < 10 * noise:
        raise ValueError(f"no specular highlight in the parallel shot (peak excess {peak:.3g}, noise {noise:.3g})")
    core = excess > 0.5 * peak
    cos_phi = np.clip(np.sum(normals * views, axis=1), 0.05, 1.0)
    w = np.where(excess > 0.2 * peak, excess, 0.0) / cos_phi
    # each pixel's mirror direction, averaged over the highlight
    mirror = 2 * np.sum(normals * views, axis=1)[:, None] * normals - views
    l_ref = (w[:, None] * mirror).sum(axis=0)
    l_ref /= np.linalg.norm(l_ref)
    v_h = (w[:, None] * views).sum(axis=0)
    v_h /= np.linalg.norm(v_h)
    ld = np.asarray(light_dir, dtype=np.float64)
    ld = ld / np.linalg.norm(ld)
    disagreement = math.degrees(float(angle_between(l_ref, ld)))
    # C = D + b (P - C) around the highlight: D a quartic surface in the image coordinates
    c0 = xy[core].mean(axis=0)
    r_core = max(float(np.sqrt(((xy[core] - c0) ** 2).sum(axis=1).max())), 1.0)
    u = (xy - c0) / (3.0 * r_core)
    region = (u ** 2).sum(axis=1) < 1.0
    if region.sum() < core.sum() + 20:
        raise ValueError("too few pixels around the highlight to separate it from the subsurface light")
    ux, uy = u[region, 0], u[region, 1]
    poly = np.column_stack([ux ** i * uy ** j for i in range(5) for j in range(5 - i)])
    design = np.column_stack([poly, excess[region]])
    coef, *_ = np.linalg.lstsq(design, g_c[region], rcond=None)
    resid = g_c[region] - design @ coef
    b = float(coef[-1])
    leak = b / (1.0 + b)
    dof = max(region.sum() - design.shape[1], 1)
    cov = np.linalg.pinv(design.T @ design) * float(resid @ resid) / dof
    leak_se = math.sqrt(max(cov[-1, -1], 0.0)) / (1.0 + b) ** 2
    d_core = cross[core] - leak * (parallel[core] - cross[core]) / max(1.0 - leak, 1e-9)
    y_rgb = (parallel[core] - cross[core]).mean(axis=0)
    d_hat = d_core
    spec_xy = chromaticity(np.maximum(y_rgb, 1e-12), to_xyz)
    sub_xy = chromaticity(np.maximum(d_hat.mean(axis=0), 1e-12), to_xyz)
    incidence = 0.5 * float(angle_between(ld, v_h))
    return PolarizationCheck(
        leak=leak, leak_stderr=leak_se, highlight_pixels=int(core.sum()),
        light_direction=tuple(float(v) for v in l_ref), light_disagreement_deg=disagreement,
        specular_xy=tuple(float(v) for v in spec_xy), subsurface_xy=tuple(float(v) for v in sub_xy),
        specular_to_illuminant_xy=float(np.linalg.norm(spec_xy - np.asarray(illuminant_xy))),
        expected_leak_lens_only=fresnel_polarization_leak(incidence, eta))
