"""lut/fits.py: the Burley diffusion profile on spheres and the analytic fit, recovered from known truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from lut.fits import (_azimuthal_clamped_cosine, analytic_values, burley_radius_mm, burley_sphere_lut, fit_analytic,
                      fit_burley)
from lut.io import Lut

PAPER_KAPPA = tuple(1.0 / r for r in (50, 45, 40, 35, 30, 25, 20, 15))


def _grid(width=91, height=24, kappa_max=0.07, u_axis="theta"):
    return Lut(values=np.zeros((height, width, 3), np.float32), u_axis=u_axis, kappa_max_per_mm=kappa_max,
               measured_kappa_per_mm=PAPER_KAPPA)


def test_azimuthal_integral_is_the_closed_form():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1, 1, 50), rng.uniform(0, 1, 50)
    psi = np.linspace(0, 2 * np.pi, 200001)
    numeric = np.trapezoid(np.maximum(a[:, None] + b[:, None] * np.cos(psi[None, :]), 0.0), psi, axis=1)
    np.testing.assert_allclose(_azimuthal_clamped_cosine(a, b), numeric, atol=1e-8)


def test_burley_on_a_plane_is_lambert_and_on_spheres_it_blurs():
    theta = np.radians(np.linspace(0, 180, 37))
    flat = burley_sphere_lut([0.0], theta, 3.0)[0]
    np.testing.assert_allclose(flat, np.maximum(np.cos(theta), 0.0), atol=1e-6)
    curved = burley_sphere_lut([0.05], theta, 3.0)[0]
    assert curved[theta > np.radians(95)].max() > 0.01                 # light wraps past the terminator
    assert curved[0] < 1.0                                               # energy spreads over the sphere
    # a larger d blurs more
    assert burley_sphere_lut([0.05], [np.radians(120)], 6.0)[0, 0] > burley_sphere_lut([0.05], [np.radians(120)], 3.0)[0, 0]


def test_fit_burley_recovers_a_known_profile():
    grid = _grid()
    d_true = (3.0, 2.0, 1.2)
    vals = np.stack([burley_sphere_lut(grid.kappa_centres_per_mm(), grid.theta_centres_rad(), d) for d in d_true], -1)
    fit = fit_burley(Lut(values=vals, measured_kappa_per_mm=PAPER_KAPPA, kappa_max_per_mm=0.07))
    np.testing.assert_allclose(fit.d_mm, d_true, rtol=1e-3)
    assert max(fit.max_error) < 1e-4
    h = fit.hdrp(scene_scale_mm_per_unit=1000.0)
    assert h["multiplier_mm"] == pytest.approx(3.0, rel=1e-3) and h["scattering_color"][0] == 1.0
    assert h["world_scale_m_per_unit"] == 1.0
    r = burley_radius_mm(0.997, 3.0)
    assert 1 - 0.25 * math.exp(-r / 3.0) - 0.75 * math.exp(-r / 9.0) == pytest.approx(0.997, abs=1e-9)
    assert h["max_radius_mm"] == pytest.approx(r, rel=1e-3)


@pytest.mark.parametrize("u_axis", ["theta", "ndotl"])
def test_fit_analytic_recovers_known_coefficients_and_is_lambert_when_flat(u_axis):
    grid = _grid(u_axis=u_axis)
    truth = [(3.0, -40.0, 2.5, 10.0, -1.2), (2.0, -30.0, 2.0, 15.0, -1.0), (1.0, -20.0, 1.5, 20.0, -0.8)]
    x = np.cos(grid.theta_centres_rad())[None, :]
    k = grid.kappa_centres_per_mm()[:, None]
    top = max(PAPER_KAPPA)
    vals = np.stack([analytic_values(c, x, k, kappa_top_per_mm=top) for c in truth], -1)
    fit = fit_analytic(Lut(values=vals, u_axis=u_axis, measured_kappa_per_mm=PAPER_KAPPA, kappa_max_per_mm=0.07))
    assert max(fit.max_error) < 1e-5
    np.testing.assert_allclose(fit(x, k), vals, atol=1e-5)
    nl = np.linspace(-1, 1, 11)
    np.testing.assert_allclose(fit(nl, 0.0)[:, 0], np.maximum(nl, 0.0), atol=1e-6)
    assert "float cdrf_fit(" in fit.shader("glsl") and "float3 cdrf_fit_rgb" in fit.shader("hlsl")
