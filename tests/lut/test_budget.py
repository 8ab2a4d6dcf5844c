"""The LUT's uncertainty budget: each term recovers a known disagreement, and they add up to lut_sigma."""
from __future__ import annotations

import numpy as np

from calibrate.profiles import bin_samples, fill_theta, fresnel_falloff, gaussian_falloff, profile_model_terms
from lut.build import ProfileRow, build_lut, flat_energy_estimates, lut_function


def _rows(energy_slope: float = 0.0, *, model: float = 0.0):
    """Rows whose shape is cos-like with an amplitude that makes E(kappa) = E0 (1 + slope kappa)."""
    th = np.linspace(0.5, 179.5, 180)
    shape = np.maximum(np.cos(np.radians(th)), 0.0) + 0.02
    t = np.radians(np.linspace(0.0, 180.0, 1801))
    s_int = np.trapezoid(np.interp(np.degrees(t), th, shape) * np.sin(t), t)
    rows = []
    for r in (50, 40, 30, 20, 15):
        k = 1.0 / r
        v = (shape * (1.0 + energy_slope * k) / s_int)[:, None]
        rows.append(ProfileRow(k, th, v, 1e-4 * v, np.ones(180, bool), (0.0, 180.0),
                               model_stderr=np.full_like(v, model)))
    return rows


def test_flat_trend_recovers_a_linear_energy_trend():
    k = np.array([0.02, 0.025, 1 / 30, 0.05, 1 / 15])
    e = np.stack([1.0 + 3.0 * k, 2.0 - 1.0 * k], axis=1)
    est = flat_energy_estimates(k, e)
    np.testing.assert_allclose(est["trend"], [1.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(est["trend-quadratic"], [1.0, 2.0], rtol=1e-10)
    np.testing.assert_allclose(est["energy"], e[0])
    assert set(flat_energy_estimates(k[:2], e[:2])) == {"energy"}   # too few rows for a trend


def test_flat_limit_sigma_is_the_disagreement_with_the_next_estimate():
    rows = _rows(energy_slope=4.0)                                   # the 50 mm row's energy is 8 % above E(0)
    fe = lut_function(rows, flat_limit="energy")
    ft = lut_function(rows, flat_limit="trend")
    # energy integrals on the 0.1 deg grid of a spline through 1-degree samples: within 1e-4
    assert abs(ft.amplitude[0] / fe.amplitude[0] - 1 / 1.08) < 1e-4
    # the energy anchor is checked against the trend, the trend against the parabola (which agrees on a line)
    assert fe.flat_check == "trend" and ft.flat_check == "trend-quadratic"
    np.testing.assert_allclose(fe.flat_sigma, np.abs(fe.amplitude - ft.amplitude), rtol=1e-12)
    assert ft.flat_sigma[0] / ft.amplitude[0] < 1e-4
    built = build_lut(rows, width=90, height=16, flat_limit="energy")
    flat = built.sigma_terms["flat_limit"]
    # at the lowest texel row (kappa near 0) the term is the relative disagreement times the anchor shape
    assert abs(flat[0, 0, 0] / built.lut.values[0, 0, 0] - 0.08 / 1.08) < 0.01
    assert built.report["flat_limit"]["method"] == "energy"
    # three rows: no parabola, so the trend is checked against the energy anchor
    f3 = lut_function(rows[:3])
    assert f3.flat_check == "energy" and f3.flat_sigma[0] > 0


def test_budget_adds_in_quadrature_and_model_terms_propagate_linearly():
    rows = _rows(model=2e-3)
    built = build_lut(rows, width=60, height=20)
    t = built.sigma_terms
    assert set(t) == {"pixel", "view_model_and_fill", "flat_limit", "interpolation"}
    total = np.sqrt(sum(v.astype(np.float64) ** 2 for v in t.values()))
    np.testing.assert_allclose(built.sigma, total, rtol=1e-5)
    # a constant model term shared by every row stays that constant between knots (weights sum to 1;
    # Catmull-Rom's negative lobes can only add): never the quadrature mean, which would shrink it
    k = built.lut.kappa_centres_per_mm()
    inner = (k >= 1 / 50) & (k <= 1 / 15)                            # between measured rows (the anchor has none)
    scale = 1.0 / built.anchor_amplitude[0]
    assert np.all(t["view_model_and_fill"][inner] >= 2e-3 * scale * (1 - 1e-5))
    budget = built.report["uncertainty"]
    assert budget["strong_cells"] > 0 and budget["terms"]["total"]["median_rel"] > 0


def _synthetic_bins(view):
    """One sphere's bins: P(theta) = cos-like, seen at phi = |90 - theta| (one light at 90 deg), times ``view``."""
    rng = np.random.default_rng(3)
    th = rng.uniform(0.0, 180.0, 200_000)
    ph = np.abs(90.0 - th) + rng.uniform(0.0, 20.0, th.size)
    keep = ph < 89.0
    th, ph = th[keep], ph[keep]
    p = np.maximum(np.cos(np.radians(th)), 0.0) + 0.05
    v = p * view(np.radians(ph))
    return bin_samples(np.radians(th), np.radians(ph), v[:, None], theta_bin_deg=2.0, phi_bin_deg=2.0)


def test_view_model_term_is_the_models_disagreement_and_vanishes_near_the_normal():
    fres = {"model": "fresnel", "eta": 1.44}
    gauss = {"model": "gaussian", "c_deg": 93.32, "a": 0.0}
    b = _synthetic_bins(lambda phi: fresnel_falloff(phi, eta=1.44))
    from calibrate.profiles import correct_profile
    corr = correct_profile(b, fres, phi_max_deg=80.0, min_count=5)[1]
    alt = correct_profile(b, gauss, phi_max_deg=80.0, min_count=5)[1]
    measured = np.isfinite(corr[:, 0])
    filled, _ = fill_theta(b.theta_centres_deg, np.nan_to_num(corr), np.zeros_like(corr), measured)
    terms = profile_model_terms(b, filled, measured, falloff=fres, alternatives=[gauss], phi_max_deg=80.0,
                                min_count=5)
    vm = terms["view_model"][:, 0]
    np.testing.assert_allclose(vm[measured], np.abs(alt - corr)[measured, 0], rtol=1e-12)
    theta = b.theta_centres_deg
    near = measured & (np.abs(theta - 90.0) < 8.0)                   # seen within 8 + 20 deg of the normal
    far = measured & (np.abs(theta - 90.0) > 55.0)                   # seen only beyond 55 deg
    # the Gaussian and Fresnel laws agree within 4 % to 28 deg and differ by 10-40 % beyond 55 deg
    assert np.all(vm[near] / filled[near, 0] < 0.04)
    assert np.all(vm[far] / filled[far, 0] > 0.05)
    # the fill term lives only where nothing was measured
    assert np.all(terms["fill"][measured] == 0) and np.any(terms["fill"][~measured] > 0)
    assert np.all(np.isfinite(terms["fill"]))
