"""The radiance model of a lit translucent sphere (pure numbers): what a camera sees of it.

:class:`SphereRadiance` is a tabulated exitance profile M(theta) (per channel) seen through the exit
Fresnel law, optionally plus single scattering of the refracted beam (:func:`single_scatter`). The
simulator (``acquire.sim``) renders sessions with it, and the calibration's limb-bias model
(``calibrate.silhouette``) renders the fitted sphere's edge with the same law, so it lives in core.
The dipole integration that produces M(theta) is :mod:`core.dipole` (the simulator and the material fit both use it).

Angles are radians: theta the normal-to-light angle, phi the normal-to-view angle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.falloff import PAPER_C_DEG, FresnelFalloff, GaussianFalloff
from core.fresnel import fresnel_transmittance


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
    view_c_deg: float = PAPER_C_DEG
    medium: "Medium | None" = None        # when given, single scattering (anisotropy g) is added
    g: float = 0.8

    def view_factor(self, phi_rad) -> np.ndarray:
        """V(phi) with V(0) = 1."""
        phi = np.asarray(phi_rad, dtype=np.float64)
        if self.view_model == "fresnel":
            return FresnelFalloff(eta=self.eta).evaluate(phi)
        if self.view_model == "gaussian":
            return GaussianFalloff(c_deg=self.view_c_deg, a=0.0).evaluate(phi)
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
