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
The light direction is fitted to the highlight's shape: a glossy lobe is a function of the angle
between the normal n and the half vector h = (l + v) / |l + v| (v per pixel: perspective), so
``excess = A exp(-(angle(n, h) / w)^2)`` is fitted (l, A, w; least squares) to the unclipped pixels
about the highlight. Clipped pixels (NaN in the merged parallel shot) are left out of the fit,
not of the lobe: a weighted mean of the unclipped ones (the earlier estimate) was pulled away
from the clipped core, 1.5-2.3 deg on a clean 640 px session's 25 and 15 mm spheres whose highlight
covers 5-16 quads. The direction's standard error is the fit's (a sandwich estimate from the
residuals, so it holds for shot noise that grows with the signal and for a lobe that is not
quite Gaussian); ``calibrate`` warns only where the session's direction is outside it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.fresnel import fresnel_polarized_reflectance
from core.optics import angle_between
from core.stats import MAD_SIGMA
from calibrate.color import chromaticity


@dataclass(frozen=True)
class PolarizationCheck:
    """Result for one sphere. Angles in degrees (it is a report), leak as a fraction."""
    leak: float
    leak_stderr: float                   # the fit's and the spread over the disc's size, together
    highlight_pixels: int
    light_direction: tuple[float, float, float]
    light_disagreement_deg: float
    light_stderr_deg: float              # the fit's and the geometry's, together
    light_disagreement_sigma: float      # light_disagreement_deg / light_stderr_deg
    clipped_pixels: int                  # highlight pixels clipped in every parallel exposure (left out)
    specular_xy: tuple[float, float]
    subsurface_xy: tuple[float, float]
    specular_to_illuminant_xy: float
    expected_leak_lens_only: float


def fresnel_polarization_leak(incidence_rad: float, eta: float) -> float:
    """Fraction of a specular reflection a lens-only analyzer passes when set to block s: Rp / (Rs + Rp)."""
    rs, rp = fresnel_polarized_reflectance(incidence_rad, eta)
    return rp / (rs + rp) if rs + rp > 0 else 0.0


def check_polarization(cross: np.ndarray, parallel: np.ndarray, xy: np.ndarray, normals: np.ndarray,
                       views: np.ndarray, light_dir, *, to_xyz: np.ndarray, illuminant_xy,
                       eta: float = 1.44, normal_stderr_rad: float = 0.0) -> PolarizationCheck:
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
    normal_stderr_rad : float
        Standard error of the normals from the sphere's geometry (its silhouette fit): the highlight
        fixes the light only as well as it fixes the normals, and a mirror doubles their error, so
        the light direction's error is ``sqrt(fit^2 + (2 normal_stderr_rad)^2)``. On the simulator it
        is the larger term for small spheres (a 0.15 px centre error of a 73 px outline: 0.2 deg).
    """
    finite_c = np.all(np.isfinite(cross), axis=1)
    ok = finite_c & np.all(np.isfinite(parallel), axis=1)
    clipped = finite_c & ~ok                 # clipped in every parallel exposure: in the highlight
    n_clipped = int(clipped.sum())
    clipped_xy = xy[clipped]
    cross, parallel, xy, normals, views = cross[ok], parallel[ok], xy[ok], normals[ok], views[ok]
    g_c = cross.mean(axis=1)
    g_p = parallel.mean(axis=1)
    excess = g_p - g_c
    peak = float(np.percentile(excess, 99.9)) if excess.size else 0.0
    noise = MAD_SIGMA * float(np.median(np.abs(excess - np.median(excess)))) + 1e-300
    if excess.size < 50 or peak < 10 * noise:
        raise ValueError(f"no specular highlight in the parallel shot (peak excess {peak:.3g}, noise {noise:.3g})")
    core = excess > 0.5 * peak
    ld = np.asarray(light_dir, dtype=np.float64)
    ld = ld / np.linalg.norm(ld)
    l_ref, l_se_rad, v_h = _fit_highlight(excess, normals, views, ld, peak=peak, noise=noise)
    l_se_rad = math.hypot(l_se_rad, 2.0 * normal_stderr_rad)
    disagreement = math.degrees(float(angle_between(l_ref, ld)))
    sigma = disagreement / max(math.degrees(l_se_rad), 1e-9)
    if n_clipped:                            # the core: the unclipped bright pixels and the clipped ones
        core_xy = np.concatenate([xy[core], clipped_xy])
    else:
        core_xy = xy[core]
    # C = D + b (P - C) around the highlight: D a quartic surface in the image coordinates, on a disc
    # of 3 highlight radii; the same on discs of 2.5 and 4 radii measures how much the answer rests on
    # that choice (a clean 2000 px 50 mm sphere read 0.9 % +- 0.08 % on 3 radii, -0.3 to +0.7 % on
    # others), and that spread joins the fit's own error
    c0 = core_xy.mean(axis=0)
    r_core = max(float(np.sqrt(((core_xy - c0) ** 2).sum(axis=1).max())), 1.0)
    leaks = []
    for mult in (3.0, 2.5, 4.0):
        u = (xy - c0) / (mult * r_core)
        region = (u ** 2).sum(axis=1) < 1.0
        if region.sum() < core.sum() + 20:
            if mult == 3.0:
                raise ValueError("too few pixels around the highlight to separate it from the subsurface light")
            continue
        ux, uy = u[region, 0], u[region, 1]
        poly = np.column_stack([ux ** i * uy ** j for i in range(5) for j in range(5 - i)])
        design = np.column_stack([poly, excess[region]])
        coef, *_ = np.linalg.lstsq(design, g_c[region], rcond=None)
        bb = float(coef[-1])
        if mult == 3.0:
            b = bb
            resid = g_c[region] - design @ coef
            dof = max(region.sum() - design.shape[1], 1)
            cov = np.linalg.pinv(design.T @ design) * float(resid @ resid) / dof
        leaks.append(bb / (1.0 + bb))
    leak = b / (1.0 + b)
    leak_model_se = float(np.std(leaks, ddof=1)) if len(leaks) > 1 else 0.0
    leak_se = math.hypot(math.sqrt(max(cov[-1, -1], 0.0)) / (1.0 + b) ** 2, leak_model_se)
    d_core = cross[core] - leak * (parallel[core] - cross[core]) / max(1.0 - leak, 1e-9)
    y_rgb = (parallel[core] - cross[core]).mean(axis=0)
    d_hat = d_core
    spec_xy = chromaticity(np.maximum(y_rgb, 1e-12), to_xyz)
    sub_xy = chromaticity(np.maximum(d_hat.mean(axis=0), 1e-12), to_xyz)
    incidence = 0.5 * float(angle_between(ld, v_h))
    return PolarizationCheck(
        leak=leak, leak_stderr=leak_se, highlight_pixels=int(core.sum()),
        light_direction=tuple(float(v) for v in l_ref), light_disagreement_deg=disagreement,
        light_stderr_deg=math.degrees(l_se_rad), light_disagreement_sigma=sigma, clipped_pixels=n_clipped,
        specular_xy=tuple(float(v) for v in spec_xy), subsurface_xy=tuple(float(v) for v in sub_xy),
        specular_to_illuminant_xy=float(np.linalg.norm(spec_xy - np.asarray(illuminant_xy))),
        expected_leak_lens_only=fresnel_polarization_leak(incidence, eta))


def _tangent_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit vector ``d`` and to each other."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def _fit_highlight(excess: np.ndarray, normals: np.ndarray, views: np.ndarray, ld: np.ndarray, *, peak: float,
                   noise: float) -> tuple[np.ndarray, float, np.ndarray]:
    """The light direction l whose half-vector lobe ``A exp(-(angle(n, h) / w)^2)`` fits the excess.

    Fitted on the pixels whose excess is above 5 % of the peak (and 3 noise) and their neighbours in
    normal space (within 2.5 lobe widths of the brightest), clipped ones already out. Returns l, its
    standard error (radians, the RMS of the two tangent components) and the mean view of the highlight.
    """
    from scipy.optimize import least_squares

    cos_phi = np.clip(np.sum(normals * views, axis=1), 0.05, 1.0)
    w0 = np.where(excess > 0.2 * peak, excess, 0.0) / cos_phi
    mirror = 2 * np.sum(normals * views, axis=1)[:, None] * normals - views
    l0 = (w0[:, None] * mirror).sum(axis=0)
    l0 /= np.linalg.norm(l0)
    v_h = (w0[:, None] * views).sum(axis=0)
    v_h /= np.linalg.norm(v_h)
    bright = excess > max(0.05 * peak, 3 * noise)
    h0 = l0 + v_h
    h0 /= np.linalg.norm(h0)
    ang_b = np.arccos(np.clip(normals[bright] @ h0, -1.0, 1.0))
    width0 = max(float(np.sqrt(np.average(ang_b ** 2, weights=np.maximum(excess[bright], 1e-300)))), 1e-3)
    near = np.arccos(np.clip(normals @ h0, -1.0, 1.0)) < max(2.5 * width0, float(ang_b.max()) + 1e-3)
    sel = near | bright
    n, v, y = normals[sel], views[sel], excess[sel]
    e1, e2 = _tangent_basis(l0)

    def light(p):
        d = l0 + p[0] * e1 + p[1] * e2
        return d / np.linalg.norm(d)

    def model(p):
        h = v + light(p)
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        ang = np.arccos(np.clip(np.sum(n * h, axis=1), -1.0, 1.0))
        return p[2] * np.exp(-(ang / p[3]) ** 2)

    p0 = np.array([0.0, 0.0, peak, width0])
    if y.size < 8:
        raise ValueError(f"only {y.size} pixels in the highlight (need 8)")
    fit = least_squares(lambda p: model(p) - y, p0, x_scale=np.array([width0, width0, peak, width0]),
                        bounds=([-0.5, -0.5, 0.0, 1e-4], [0.5, 0.5, np.inf, 1.0]))
    jac, res = fit.jac, fit.fun
    dof = max(y.size - 4, 1)
    try:
        bread = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        raise ValueError("the highlight's shape does not fix the light direction") from None
    meat = (jac * (res ** 2)[:, None]).T @ jac * (y.size / dof)     # HC1 sandwich
    cov = bread @ meat @ bread
    se = math.sqrt(max(float(cov[0, 0] + cov[1, 1]) / 2.0, 0.0))
    return light(fit.x), se, v_h
