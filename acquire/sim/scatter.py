"""Subsurface scattering in a sphere lit by a collimated beam (core: pure numbers).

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

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Medium:
    """Optical properties of a homogeneous translucent material, per colour channel (R, G, B).

    Attributes
    ----------
    sigma_s_prime_per_mm : tuple of 3 floats
        Reduced scattering coefficient.
    sigma_a_per_mm : tuple of 3 floats
        Absorption coefficient.
    eta : float
        Relative index of refraction (paraffin wax about 1.44).
    """
    sigma_s_prime_per_mm: tuple[float, float, float]
    sigma_a_per_mm: tuple[float, float, float]
    eta: float = 1.44

    @classmethod
    def from_lengths(cls, *, transport_mfp_mm: float = 2.0, diffusion_length_mm=(12.0, 9.0, 7.0),
                     eta: float = 1.44) -> "Medium":
        """A medium from the transport mean free path 1/sigma_t' and diffusion lengths 1/sigma_tr per channel.

        sigma_tr = sqrt(3 sigma_a sigma_t') (Jensen et al. 2001), solved for sigma_a.
        The defaults are docs/METHOD.md's wax-like figures (2 mm; 7-12 mm, red the longest).
        """
        st = 1.0 / transport_mfp_mm
        sa = tuple((1.0 / ld) ** 2 / (3.0 * st) for ld in diffusion_length_mm)
        if any(a >= st for a in sa):
            raise ValueError("diffusion_length_mm: too short for the transport mean free path (sigma_a >= sigma_t')")
        return cls(sigma_s_prime_per_mm=tuple(st - a for a in sa), sigma_a_per_mm=sa, eta=eta)


def fresnel_reflectance(cos_i, eta: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance for light arriving from air onto a medium of index ``eta``.

    ``cos_i`` is the cosine of the angle of incidence (outside), clipped to [0, 1]. The same value
    applies to light leaving the medium along the reciprocal path (exit angle ``acos(cos_i)`` outside).
    """
    c = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    sin_t2 = (1.0 - c * c) / (eta * eta)
    cos_t = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    rs = (c - eta * cos_t) / np.maximum(c + eta * cos_t, 1e-300)
    rp = (eta * c - cos_t) / np.maximum(eta * c + cos_t, 1e-300)
    return 0.5 * (rs * rs + rp * rp)


def fresnel_transmittance(cos_i, eta: float) -> np.ndarray:
    """1 - Fresnel reflectance; 0 at grazing incidence."""
    return 1.0 - fresnel_reflectance(cos_i, eta)


def _diffuse_fresnel(eta: float) -> float:
    """F_dr, the diffuse Fresnel reflectance fit of Egan and Hilgeman used by Jensen et al. (2001)."""
    return -1.440 / eta ** 2 + 0.710 / eta + 0.668 + 0.0636 * eta


def dipole_rd(s_mm, *, sigma_s_prime_per_mm: float, sigma_a_per_mm: float, eta: float) -> np.ndarray:
    """Dipole diffuse reflectance profile R_d(s) (1/mm^2), Jensen et al. 2001, eq. 4. Finite at s = 0."""
    s = np.asarray(s_mm, dtype=np.float64)
    st = sigma_s_prime_per_mm + sigma_a_per_mm
    alpha = sigma_s_prime_per_mm / st
    str_ = np.sqrt(3.0 * sigma_a_per_mm * st)
    fdr = _diffuse_fresnel(eta)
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
    fdr = _diffuse_fresnel(eta)
    a = (1.0 + fdr) / (1.0 - fdr)
    k = np.sqrt(3.0 * (1.0 - alpha))
    return float(alpha / 2.0 * (1.0 + np.exp(-4.0 / 3.0 * a * k)) * np.exp(-k))


def _s_nodes(radius_mm: float, zr_mm: float, order: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 2r], panels graded geometrically from the kernel's scale."""
    edges = [0.0]
    step = 0.25 * zr_mm
    while edges[-1] + step < 2.0 * radius_mm:
        edges.append(edges[-1] + step)
        step *= 1.6
    edges.append(2.0 * radius_mm)
    x, w = np.polynomial.legendre.leggauss(order)
    nodes, weights = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        nodes.append(0.5 * (b - a) * x + 0.5 * (b + a))
        weights.append(0.5 * (b - a) * w)
    return np.concatenate(nodes), np.concatenate(weights)


@lru_cache(maxsize=64)
def _ring_irradiance(radius_mm: float, eta: float, n_theta: int, zr_mm: float, n_psi: int):
    """J(theta, s) = integral over psi of E(theta'), for the s nodes of one radius."""
    s, w = _s_nodes(radius_mm, zr_mm)
    theta = np.linspace(0.0, np.pi, n_theta)
    half = np.clip(s / (2.0 * radius_mm), 0.0, 1.0)
    gamma = 2.0 * np.arcsin(half)
    # trapezoid on [0, pi] with the symmetry psi -> -psi (endpoints weighted half): x2 for the full circle
    psi = np.linspace(0.0, np.pi, n_psi)
    wpsi = np.full(n_psi, np.pi / (n_psi - 1))
    wpsi[[0, -1]] *= 0.5
    ct, st = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    cg, sg = np.cos(gamma)[None, :, None], np.sin(gamma)[None, :, None]
    cos_in = ct * cg + st * sg * np.cos(psi)[None, None, :]
    e = np.where(cos_in > 0, cos_in * fresnel_transmittance(cos_in, eta), 0.0)
    j = 2.0 * (e @ wpsi)                      # (n_theta, n_s)
    return theta, s, w, j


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


def henyey_greenstein(cos_angle, g: float) -> np.ndarray:
    """Henyey-Greenstein phase function (1/sr): (1 - g^2) / (4 pi (1 + g^2 - 2 g cos)^1.5)."""
    c = np.asarray(cos_angle, dtype=np.float64)
    return (1.0 - g * g) / (4.0 * np.pi * np.maximum(1.0 + g * g - 2.0 * g * c, 1e-12) ** 1.5)


def _refract_in(d_out, n, eta):
    """Direction inside the medium of light arriving along -d_out (d_out points away from the surface).

    Returns the unit propagation direction inside (pointing into the medium) and cos of its angle to -n.
    """
    cos_i = np.clip(np.sum(d_out * n, axis=-1), 0.0, 1.0)
    sin_t2 = (1.0 - cos_i ** 2) / (eta * eta)
    cos_t = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    # t = -d_out / eta + (cos_i / eta - cos_t) n
    t = -d_out / eta + (cos_i / eta - cos_t)[..., None] * n
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
    return t, cos_t


def single_scatter(n, l, v, medium: "Medium", g: float = 0.8) -> np.ndarray:
    """First-order (single) scattering of the refracted collimated beam, radiance (..., 3) for E0 = 1.

    Along the refracted camera ray below a surface point, the refracted beam is scattered once
    towards the camera (Hanrahan and Krueger 1993). Single scattering happens within a few
    1/sigma_t (0.2-0.4 mm here) of the surface, where the sphere (r >= 15 mm) is locally flat,
    so the integral along the ray with attenuation on both legs has the closed form

        L1 = T(theta_i) T(theta_o) cos(theta_i) (sigma_s / sigma_t) p(cos s) / (mu_i + mu_o),

    with mu_i, mu_o the cosines of the refracted light and view directions to the inward normal,
    s the scattering angle between them and p the Henyey-Greenstein phase function (g: the
    anisotropy; sigma_s = sigma_s' / (1 - g)). It is zero where the point is unlit. Unlike the
    diffusion term it depends on the view's azimuth relative to the light, so the sphere's
    radiance is no longer P(theta) V(phi) (docs/METHOD.md, last section).
    """
    n = np.asarray(n, dtype=np.float64)
    l = np.broadcast_to(np.asarray(l, dtype=np.float64), n.shape)
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), n.shape)
    cos_il = np.sum(n * l, axis=-1)
    cos_ov = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
    wi, mu_i = _refract_in(l, n, medium.eta)          # light's direction inside, into the medium
    wo, mu_o = _refract_in(v, n, medium.eta)          # reversed camera ray inside (into the medium)
    cos_s = -np.sum(wi * wo, axis=-1)                 # scattering angle: from wi to the outgoing -wo
    t_in = fresnel_transmittance(np.clip(cos_il, 0.0, 1.0), medium.eta)
    t_out = fresnel_transmittance(cos_ov, medium.eta)
    out = np.empty(n.shape[:-1] + (3,))
    for c in range(3):
        ss = medium.sigma_s_prime_per_mm[c] / (1.0 - g)
        st = ss + medium.sigma_a_per_mm[c]
        val = t_in * t_out * np.clip(cos_il, 0.0, None) * (ss / st) * henyey_greenstein(cos_s, g) \
            / np.maximum(mu_i + mu_o, 1e-12)
        out[..., c] = np.where(cos_il > 0, val, 0.0)
    return out


def phi0_with_single_scatter(diffusion_phi0, theta_rad, medium: "Medium | None", g: float) -> np.ndarray:
    """Radiance along the normal (..., 3): ``diffusion_phi0(theta)`` plus, with ``medium``, the single
    scattering seen at v = n (the light at theta in a plane through n; at phi = 0 the azimuth does not matter)."""
    t = np.asarray(theta_rad, dtype=np.float64)
    out = diffusion_phi0(t)
    if medium is not None:
        n = np.zeros(t.shape + (3,))
        n[..., 2] = 1.0
        l = np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
        out = out + single_scatter(n, l, n, medium, g)
    return out


@dataclass(frozen=True)
class SphereRadiance:
    """Radiance of one lit sphere as a function of (theta, phi): what the simulated camera sees.

    ``view_model``: ``"fresnel"`` (physical, default), ``"gaussian"`` (the paper's exp(-phi^2/c^2),
    for tests of the falloff fit) or ``"none"``.
    """
    theta_rad: np.ndarray
    exitance: np.ndarray
    eta: float
    view_model: str = "fresnel"
    view_c_deg: float = 93.32
    medium: "Medium | None" = None        # when given, single scattering (anisotropy g) is added
    g: float = 0.8

    def view_factor(self, phi_rad) -> np.ndarray:
        """V(phi) with V(0) = 1."""
        phi = np.asarray(phi_rad, dtype=np.float64)
        if self.view_model == "fresnel":
            return fresnel_transmittance(np.cos(phi), self.eta) / fresnel_transmittance(1.0, self.eta)
        if self.view_model == "gaussian":
            return np.exp(-(np.degrees(phi) / self.view_c_deg) ** 2)
        if self.view_model == "none":
            return np.ones_like(phi)
        raise ValueError(f"view_model: expected fresnel, gaussian or none, got {self.view_model!r}")

    def profile_phi0(self, theta_rad) -> np.ndarray:
        """Radiance seen along the normal (phi = 0), per channel (..., 3): the truth the LUT should hold.

        With single scattering, the full model's value at v = n (the light at theta in a plane
        through n; at phi = 0 the azimuth does not matter).
        """
        return phi0_with_single_scatter(self.diffusion_phi0, theta_rad, self.medium, self.g)

    def diffusion_phi0(self, theta_rad) -> np.ndarray:
        t = np.asarray(theta_rad, dtype=np.float64)
        scale = fresnel_transmittance(1.0, self.eta) / np.pi
        return np.stack([np.interp(t, self.theta_rad, self.exitance[:, c]) for c in range(3)], axis=-1) * scale

    def radiance(self, theta_rad, phi_rad) -> np.ndarray:
        """The diffusion term's radiance (..., 3) at normal-to-light angle theta and normal-to-view angle phi."""
        return self.diffusion_phi0(theta_rad) * self.view_factor(phi_rad)[..., None]

    def radiance_vectors(self, n, l, v) -> np.ndarray:
        """Radiance (..., 3) for unit normals n, light direction l and view directions v (towards the camera)."""
        # arccos of the clipped dot product: within 2e-8 rad of atan2(|n x l|, n . l) at 0 and pi, and
        # a third of its cost (the limb-bias model shades half a million rays per sphere)
        theta = np.arccos(np.clip(n @ np.asarray(l, dtype=np.float64), -1.0, 1.0)) if np.ndim(l) == 1 else \
            np.arccos(np.clip(np.sum(n * l, axis=-1), -1.0, 1.0))
        phi = np.arccos(np.clip(np.sum(n * v, axis=-1), -1.0, 1.0))
        out = self.radiance(theta, phi)
        if self.medium is not None:
            out = out + single_scatter(n, l, v, self.medium, self.g)
        return out
