"""Subsurface scattering in a sphere lit by a collimated beam: the dipole exitance M(theta) (pure numbers).

The one implementation of the dipole: the dipole simulator (``acquire.sim``) renders with it and the
material fit (``calibrate.material``) fits it.

What the camera then sees of it (the exit Fresnel law, single scattering) is
:class:`core.radiance.SphereRadiance`; the Fresnel law itself is :mod:`core.fresnel`.

The model is the classical dipole BSSRDF (Jensen, Marschner, Levoy, Hanrahan, SIGGRAPH 2001),
applied on the sphere with the chord distance between entry and exit points:

    L_o(x, w_o) = (1 / pi) * Ft(eta, phi) * M(x),
    M(x)        = integral over the lit surface of E(x') R_d(|x - x'|) dA(x'),
    E(x')       = E0 * Ft(eta, theta') * max(cos theta', 0),

with Ft the Fresnel transmittance (unpolarised), theta' the light's incidence angle at x' and phi
the exit (view) angle at x. This is *not* the calibration's separable Gaussian model: the view
falloff is the Fresnel transmittance, flat to about 50 deg and steep near grazing (docs/METHOD.md).

Because the sphere is symmetric about the light axis, M depends on theta (the angle between the
normal at x and the light) alone, so it is tabulated once per radius and channel by a 2-D integral
in polar coordinates centred on x: chord length s in [0, 2r] (graded Gauss-Legendre panels, dense
where the dipole kernel peaks) and azimuth psi (periodic trapezoid rule), using

    dA = r^2 sin(gamma) d gamma d psi = s ds d psi,   s = 2 r sin(gamma / 2),
    cos theta' = cos theta cos gamma + sin theta sin gamma cos psi.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from core.fresnel import diffuse_fresnel_reflectance, fresnel_transmittance
from core.radiance import Medium


def dipole_rd(s_mm, *, sigma_s_prime_per_mm: float, sigma_a_per_mm: float, eta: float) -> np.ndarray:
    """Dipole diffuse reflectance profile R_d(s) (1/mm^2), Jensen et al. 2001, eq. 4. Finite at s = 0."""
    s = np.asarray(s_mm, dtype=np.float64)
    st = sigma_s_prime_per_mm + sigma_a_per_mm
    alpha = sigma_s_prime_per_mm / st
    str_ = np.sqrt(3.0 * sigma_a_per_mm * st)
    fdr = diffuse_fresnel_reflectance(eta)
    a = (1.0 + fdr) / (1.0 - fdr)
    zr = 1.0 / st
    zv = zr * (1.0 + 4.0 * a / 3.0)
    dr = np.sqrt(s * s + zr * zr)
    dv = np.sqrt(s * s + zv * zv)
    return alpha / (4.0 * np.pi) * (zr * (str_ * dr + 1.0) * np.exp(-str_ * dr) / dr ** 3
                                    + zv * (str_ * dv + 1.0) * np.exp(-str_ * dv) / dv ** 3)


def dipole_total_reflectance(*, sigma_s_prime_per_mm: float, sigma_a_per_mm: float, eta: float) -> float:
    """Integral of R_d over the plane, Jensen et al. 2001 eq. 5 (the flat-slab albedo)."""
    st = sigma_s_prime_per_mm + sigma_a_per_mm
    alpha = sigma_s_prime_per_mm / st
    fdr = diffuse_fresnel_reflectance(eta)
    a = (1.0 + fdr) / (1.0 - fdr)
    k = np.sqrt(3.0 * (1.0 - alpha))
    return float(alpha / 2.0 * (1.0 + np.exp(-4.0 / 3.0 * a * k)) * np.exp(-k))


def s_nodes(radius_mm: float, *, first_mm: float, growth: float, order: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 2r] (chord length), panels growing geometrically by
    ``growth`` from ``first_mm``: dense where the dipole kernel peaks (the simulator starts at a quarter of
    the kernel's scale 1 / sigma_t'; the material fit, whose medium varies, at a fixed 0.02 mm)."""
    edges = [0.0]
    step = first_mm
    while edges[-1] + step < 2.0 * radius_mm:
        edges.append(edges[-1] + step)
        step *= growth
    edges.append(2.0 * radius_mm)
    x, w = np.polynomial.legendre.leggauss(order)
    nodes, weights = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        nodes.append(0.5 * (b - a) * x + 0.5 * (b + a))
        weights.append(0.5 * (b - a) * w)
    return np.concatenate(nodes), np.concatenate(weights)


def ring_irradiance(radius_mm: float, theta_rad, s_mm, *, eta: float, n_psi: int, entry=None) -> np.ndarray:
    """J(theta, s) (T, S) = integral over the azimuth psi of the entering irradiance E(theta') on the ring
    of chord length s about a point at theta from the light (periodic trapezoid on [0, pi], x2 by the
    symmetry psi -> -psi). ``entry(cos)``: E for unit collimated light, default cos Ft(cos) for cos > 0;
    the material fit passes a tabulated one (its cost is a fit's inner loop)."""
    half = np.clip(np.asarray(s_mm, dtype=np.float64) / (2.0 * radius_mm), 0.0, 1.0)
    gamma = 2.0 * np.arcsin(half)
    psi = np.linspace(0.0, np.pi, n_psi)
    wpsi = np.full(n_psi, np.pi / (n_psi - 1))
    wpsi[[0, -1]] *= 0.5
    theta = np.asarray(theta_rad, dtype=np.float64)
    ct, st = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    cg, sg = np.cos(gamma)[None, :, None], np.sin(gamma)[None, :, None]
    cos_in = ct * cg + st * sg * np.cos(psi)[None, None, :]
    if entry is None:
        e = np.where(cos_in > 0, cos_in * fresnel_transmittance(cos_in, eta), 0.0)
    else:
        e = entry(cos_in)
    return 2.0 * (e @ wpsi)


@lru_cache(maxsize=64)
def _ring_irradiance(radius_mm: float, eta: float, n_theta: int, zr_mm: float, n_psi: int):
    """The simulator's J(theta, s) on n_theta angles 0..pi, for the s nodes of one radius (cached)."""
    s, w = s_nodes(radius_mm, first_mm=0.25 * zr_mm, growth=1.6)
    theta = np.linspace(0.0, np.pi, n_theta)
    return theta, s, w, ring_irradiance(radius_mm, theta, s, eta=eta, n_psi=n_psi)


def exitance_profile(radius_mm: float, medium: Medium, *, n_theta: int = 361, n_psi: int = 181) -> tuple[np.ndarray, np.ndarray]:
    """Tabulate M(theta) for a sphere lit by unit collimated irradiance.

    Returns
    -------
    theta_rad : ndarray (n_theta,)
        0..pi.
    m : ndarray (n_theta, 3)
        Exitance per channel (R, G, B), relative to E0 = 1.
    """
    if not radius_mm > 0:
        raise ValueError(f"radius_mm: expected > 0, got {radius_mm}")
    zr = 1.0 / max(s + a for s, a in zip(medium.sigma_s_prime_per_mm, medium.sigma_a_per_mm))
    theta, s, w, j = _ring_irradiance(float(radius_mm), float(medium.eta), n_theta, zr, n_psi)
    out = np.empty((theta.size, 3))
    for c in range(3):
        rd = dipole_rd(s, sigma_s_prime_per_mm=medium.sigma_s_prime_per_mm[c],
                       sigma_a_per_mm=medium.sigma_a_per_mm[c], eta=medium.eta)
        out[:, c] = j @ (w * rd * s)
    return theta, out


def flat_exitance(theta_rad, medium: Medium) -> np.ndarray:
    """The kappa = 0 limit: M = Ft(theta) max(cos theta, 0) times the slab albedo, per channel (..., 3)."""
    c = np.cos(np.asarray(theta_rad, dtype=np.float64))
    e = np.where(c > 0, c * fresnel_transmittance(c, medium.eta), 0.0)
    albedo = np.array([dipole_total_reflectance(sigma_s_prime_per_mm=medium.sigma_s_prime_per_mm[k],
                                                sigma_a_per_mm=medium.sigma_a_per_mm[k], eta=medium.eta)
                       for k in range(3)])
    return e[..., None] * albedo
