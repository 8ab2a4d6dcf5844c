"""The flat anchor (kappa = 0): with the fitted refractive index it carries the entry Fresnel factor."""
from __future__ import annotations

import numpy as np

from core.dipole import exitance_profile, flat_exitance
from core.radiance import Medium
from lut.build import ProfileRow, anchor_eta_from, lut_function


def _rows():
    m = Medium.from_lengths()
    rows = []
    for r in (50, 45, 40, 35, 30, 25, 20, 15):
        t, p = exitance_profile(float(r), m)
        th = np.degrees(t)
        g = p.mean(axis=1, keepdims=True)
        rows.append(ProfileRow(1.0 / r, th, g, 1e-3 * g, np.ones(th.size, bool), (0.0, 180.0)))
    return rows, m


def test_fresnel_anchor_matches_the_flat_limit():
    rows, m = _rows()
    theta = np.linspace(0.5, 89.5, 90)
    flat = flat_exitance(np.radians(theta), m).mean(axis=1)
    flat = flat / flat[0]
    plain = lut_function(rows).raw(theta, [0.0])[0, :, 0]
    fres = lut_function(rows, anchor_eta=1.44).raw(theta, [0.0])[0, :, 0]
    # measured: max(cos) misses the flat slab's shape by up to 0.062 (16 8-bit steps); with T(theta), 3e-16
    err_plain = np.max(np.abs(plain / plain[0] - flat))
    err_fres = np.max(np.abs(fres / fres[0] - flat))
    assert err_plain > 0.03 and err_fres < 1e-6
    assert abs(fres[0] - 1.0) < 1e-4            # the scale docs/FORMATS.md fixes: kappa = 0, theta = 0 is 1


def test_anchor_eta_from_view_models():
    assert anchor_eta_from({"model": "fresnel", "eta": 1.4}) == 1.4
    assert anchor_eta_from({"model": "fresnel-tilt", "eta": 1.5, "b2": 0, "b4": 0}) == 1.5
    assert anchor_eta_from({"model": "gaussian", "c_deg": 93.3, "a": 0}) is None
    assert anchor_eta_from(None) is None


def _slab_like(theta_deg):
    """A flat row broader than Ft cos(theta) (what Monte Carlo slabs show: more light back at oblique entry), 1 at 0."""
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    return np.maximum(np.cos(t), 0.0) * (1.0 + 0.15 * np.sin(t) ** 2)


def test_a_given_flat_shape_is_the_anchor_and_its_difference_is_in_sigma():
    """lut_function(flat_shape=(theta, shape)) (calibrate's fitted medium with a light sweep): the kappa = 0 row takes
    that shape (linear between its points, to 1e-3 of it on a 4-deg table), the amplitude still holds the trend's
    energy (the same E0 whichever shape: the anchor's integral against sin(theta) is unchanged), and the flat-limit
    term of the uncertainty gains the shape's disagreement with the slab's Ft cos(theta)."""
    from lut.build import build_lut

    rows, _ = _rows()
    grid = np.concatenate([[0.0], (np.arange(45) + 0.5) * 4.0])
    given = (grid, _slab_like(grid))
    theta = np.linspace(0.5, 89.5, 90)
    plain = lut_function(rows, anchor_eta=1.44)
    shaped = lut_function(rows, anchor_eta=1.44, flat_shape=given)
    got = shaped.raw(theta, [0.0])[0, :, 0]
    assert np.max(np.abs(got - _slab_like(theta))) < 2e-3, np.max(np.abs(got - _slab_like(theta)))
    t = np.radians(np.linspace(0.0, 180.0, 1801))
    e_plain = np.trapezoid(plain.anchor_shape(np.degrees(t)) * np.sin(t), t) * plain.amplitude[0]
    e_shaped = np.trapezoid(shaped.anchor_shape(np.degrees(t)) * np.sin(t), t) * shaped.amplitude[0]
    assert abs(e_shaped / e_plain - 1.0) < 1e-9
    b0, b1 = build_lut(rows, anchor_eta=1.44), build_lut(rows, anchor_eta=1.44, flat_shape=given)
    assert b0.report["flat_limit"]["shape"] == "fresnel-cos" and b1.report["flat_limit"]["shape"] == "given"
    knot = shaped._knot_model_terms(theta)["flat_limit"][0, :, 0]          # at kappa = 0
    alt = np.abs(shaped.anchor_shape(theta) - shaped.fresnel_cos_shape(theta)) * shaped.amplitude[0]
    np.testing.assert_allclose(knot, np.hypot(shaped.anchor_shape(theta) * shaped.flat_sigma[0], alt), rtol=1e-12)
    assert float(b1.sigma_terms["flat_limit"][0].max()) > 2.0 * float(b0.sigma_terms["flat_limit"][0].max())


def test_a_bad_flat_shape_is_refused():
    import pytest

    from lut.build import check_flat_shape

    rows, _ = _rows()
    for bad in (([0.0], [1.0]), ([0.0, 90.0], [1.0, np.nan]), ([5.0, 90.0], [1.0, 0.5]), ([0.0, 90.0], [0.9, 0.5]),
                ([0.0, 90.0, 60.0], [1.0, 0.5, 0.2]), ([0.0, 200.0], [1.0, 0.0]), ([0.0, 90.0], [1.0, -0.1])):
        with pytest.raises(ValueError, match="flat_shape"):
            check_flat_shape(*bad)
        with pytest.raises(ValueError, match="flat_shape"):
            lut_function(rows, flat_shape=bad)
