"""The simulator's radiance model, checked against independent evaluations and textbook limits."""
from __future__ import annotations

import numpy as np
import pytest

from core.dipole import dipole_rd, dipole_total_reflectance, exitance_profile, flat_exitance
from core.fresnel import fresnel_reflectance, fresnel_transmittance
from core.radiance import Medium, SphereRadiance


def test_fresnel_textbook_values():
    # normal incidence: ((eta - 1) / (eta + 1))^2; grazing: total reflection
    assert fresnel_reflectance(1.0, 1.5) == pytest.approx(0.04, abs=1e-12)
    assert fresnel_reflectance(0.0, 1.44) == pytest.approx(1.0, abs=1e-12)
    # Brewster's angle: p-polarised reflectance vanishes, so R = Rs / 2 there
    tb = np.arctan(1.5)
    ct, st = np.cos(tb), np.sin(tb)
    cos_t = np.sqrt(1 - (st / 1.5) ** 2)
    rs = ((ct - 1.5 * cos_t) / (ct + 1.5 * cos_t)) ** 2
    assert fresnel_reflectance(ct, 1.5) == pytest.approx(rs / 2, rel=1e-9)
    # docs/METHOD.md's Monte Carlo falloff figures for eta 1.44 follow the exit transmittance
    v = fresnel_transmittance(np.cos(np.radians([60, 80, 88])), 1.44) / fresnel_transmittance(1.0, 1.44)
    assert v == pytest.approx([0.9, 0.6, 0.2], abs=0.06)


def test_dipole_integrates_to_total_reflectance():
    m = Medium.from_lengths()
    s = np.concatenate([np.linspace(0, 5, 20001), np.linspace(5, 400, 40001)[1:]])
    for c in range(3):
        kw = dict(sigma_s_prime_per_mm=m.sigma_s_prime_per_mm[c], sigma_a_per_mm=m.sigma_a_per_mm[c], eta=m.eta)
        numeric = np.trapezoid(dipole_rd(s, **kw) * 2 * np.pi * s, s)
        assert numeric == pytest.approx(dipole_total_reflectance(**kw), rel=1e-4)


@pytest.mark.parametrize("radius_mm", [15.0, 50.0])
def test_tabulation_matches_independent_surface_sum(radius_mm):
    """The polar 2-D quadrature against a sum over 400k quasi-uniform (Fibonacci) points on the sphere."""
    m = Medium.from_lengths()
    theta, table = exitance_profile(radius_mm, m)
    n = 400_000
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    ph = np.pi * (1 + 5 ** 0.5) * i
    pts = np.stack([np.sqrt(1 - z * z) * np.cos(ph), np.sqrt(1 - z * z) * np.sin(ph), z], axis=1)
    e = np.where(z > 0, z * fresnel_transmittance(z, m.eta), 0.0)          # light along +z
    for t_deg in (0, 45, 90, 135, 180):
        x = np.array([np.sin(np.radians(t_deg)), 0.0, np.cos(np.radians(t_deg))])
        d = radius_mm * np.linalg.norm(pts - x, axis=1)
        for c in range(3):
            rd = dipole_rd(d, sigma_s_prime_per_mm=m.sigma_s_prime_per_mm[c], sigma_a_per_mm=m.sigma_a_per_mm[c],
                           eta=m.eta)
            direct = np.sum(e * rd) * 4 * np.pi * radius_mm ** 2 / n
            tab = np.interp(np.radians(t_deg), theta, table[:, c])
            # measured agreement ~1e-6 of the row maximum; 1e-4 leaves room for the point set
            assert abs(direct - tab) < 1e-4 * table[:, c].max()


def test_physical_trends():
    m = Medium.from_lengths()
    t15, p15 = exitance_profile(15.0, m)
    t50, p50 = exitance_profile(50.0, m)
    back = t15 > np.radians(120)
    assert np.all(p15[back] > p50[back])              # smaller spheres glow more on the unlit side
    assert np.all(p15[back, 0] > p15[back, 2])        # red scatters furthest
    # a large sphere tends to the flat slab, which is Fresnel-weighted Lambert
    flat = flat_exitance(t50, m)
    lit = t50 < np.radians(60)
    assert np.max(np.abs(p50[lit] - flat[lit]) / flat[0]) < 0.05
    assert np.all(np.isfinite(p15)) and np.all(p15 >= 0)


def test_view_models():
    r = SphereRadiance(np.array([0.0, np.pi]), np.ones((2, 3)), 1.44, "gaussian", 90.0)
    assert r.view_factor(np.radians(90.0)) == pytest.approx(np.exp(-1.0))
    assert SphereRadiance(np.array([0.0, np.pi]), np.ones((2, 3)), 1.44).view_factor(0.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="view_model"):
        SphereRadiance(np.array([0.0, np.pi]), np.ones((2, 3)), 1.44, "blinn").view_factor(0.1)
