"""A library of homogeneous translucent media with published parameters, for the Monte Carlo rig (core).

Jensen, Marschner, Levoy, Hanrahan, "A Practical Model for Subsurface Light Transport", SIGGRAPH
2001, Table 1: reduced scattering sigma_s' and absorption sigma_a in 1/mm for R, G, B, measured
with eta = 1.3. The numbers here are transcribed from pbrt's ``SubsurfaceParameterTable`` (which
cites that table; checked entry by entry against it), not from a scan of the paper.

The table gives reduced coefficients only. The phase function's anisotropy g is our assumption,
stated per medium: g = 0 (isotropic) for the Jensen media unless named otherwise, so
sigma_s = sigma_s' / (1 - g) = sigma_s'. In the diffusive regime only sigma_s' matters
(similarity); the low orders near the surface, which the calibration must also get right, depend
on g, which is why the library also holds a strongly forward-scattering medium (g = 0.8) with the
wax's reduced coefficients: the same diffusion, different near-surface transport.

Wax: paraffin-like, from docs/METHOD.md's figures: transport mean free path 1/sigma_t' = 2 mm,
diffusion lengths 1/sigma_tr = 12, 9, 7 mm (R, G, B), eta 1.44; g = 0.5 (the dipole simulator's
default single-scattering anisotropy). Its transport albedo sigma_s' / sigma_t' is 0.973-0.991.
"""
from __future__ import annotations

from dataclasses import dataclass

from core.radiance import Medium


@dataclass(frozen=True)
class MediumSpec:
    """One medium: reduced coefficients per channel (1/mm), index, the assumed anisotropy and a source."""
    name: str
    sigma_s_prime_per_mm: tuple[float, float, float]
    sigma_a_per_mm: tuple[float, float, float]
    eta: float
    g: float
    source: str

    def channel(self, c: int) -> tuple[float, float]:
        """(albedo, sigma_t per mm) of channel c (0 R, 1 G, 2 B), sigma_s = sigma_s' / (1 - g)."""
        ss = self.sigma_s_prime_per_mm[c] / (1.0 - self.g)
        st = ss + self.sigma_a_per_mm[c]
        return ss / st, st

    def scatter_medium(self) -> Medium:
        """The same medium as :class:`core.radiance.Medium` (for the dipole cross-check)."""
        return Medium(sigma_s_prime_per_mm=self.sigma_s_prime_per_mm, sigma_a_per_mm=self.sigma_a_per_mm,
                      eta=self.eta)


_JENSEN = "Jensen et al. 2001, Table 1 (via pbrt's SubsurfaceParameterTable); g assumed"
_JENSEN_TABLE = {
    "apple": ((2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046)),
    "chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19)),
    "chicken2": ((0.19, 0.25, 0.32), (0.018, 0.088, 0.20)),
    "cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163)),
    "ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45)),
    "marble": ((2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071)),
    "potato": ((0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12)),
    "skimmilk": ((0.70, 1.22, 1.90), (0.0014, 0.0025, 0.0142)),
    "skin1": ((0.74, 0.88, 1.01), (0.032, 0.17, 0.48)),
    "skin2": ((1.09, 1.59, 1.79), (0.013, 0.070, 0.145)),
    "wholemilk": ((2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014)),
}


def _wax(name: str, g: float, source: str) -> MediumSpec:
    m = Medium.from_lengths(transport_mfp_mm=2.0, diffusion_length_mm=(12.0, 9.0, 7.0), eta=1.44)
    return MediumSpec(name, m.sigma_s_prime_per_mm, m.sigma_a_per_mm, 1.44, g, source)


MEDIA: dict[str, MediumSpec] = {
    **{k: MediumSpec(k, s, a, 1.3, 0.0, _JENSEN + " 0") for k, (s, a) in _JENSEN_TABLE.items()},
    "wax": _wax("wax", 0.5, "paraffin-like: docs/METHOD.md (transport mfp 2 mm, diffusion lengths 12/9/7 mm); g assumed 0.5"),
    "wax_forward": _wax("wax_forward", 0.8, "the wax's reduced coefficients with strongly forward scattering, g 0.8"),
}


def medium(name: str) -> MediumSpec:
    """The library medium called ``name``; ValueError listing the names otherwise."""
    try:
        return MEDIA[name]
    except KeyError:
        raise ValueError(f"medium: expected one of {', '.join(sorted(MEDIA))}, got {name!r}") from None
