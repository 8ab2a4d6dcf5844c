"""core/splines.py: every interpolation method on known shapes, and properties (hypothesis).

Knots are the paper's: the flat anchor at kappa = 0 and the 8 spheres of radius 50, 45, .., 15 mm,
whose gaps differ 7.5-fold (2.2e-3 to 1.67e-2 /mm between spheres).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.splines import (ALIASES, LINEAR_METHODS, METHODS, canonical_method, interpolate,
                               interpolation_weights, knot_aware_tangents)

PAPER_KAPPA = np.array([0.0] + [1.0 / r for r in (50, 45, 40, 35, 30, 25, 20, 15)])
FAST = settings(max_examples=40, deadline=None)


def test_the_paper_knots_are_uneven_7_5_fold():
    gaps = np.diff(PAPER_KAPPA[1:])
    assert gaps.max() / gaps.min() == pytest.approx(7.5)


def test_names_and_aliases():
    assert canonical_method("paper-literal") == "uniform"
    assert set(ALIASES.values()) <= set(METHODS)
    with pytest.raises(ValueError, match="knot-aware, uniform, centripetal, pchip, paper-literal"):
        interpolate([0, 1], [0, 1], [0.5], method="catmul-rom")


@pytest.mark.parametrize("method", METHODS)
def test_every_method_passes_through_its_knots(method):
    rng = np.random.default_rng(1)
    y = rng.uniform(0, 1, (PAPER_KAPPA.size, 5, 2))
    out = interpolate(PAPER_KAPPA, y, PAPER_KAPPA, method=method)
    np.testing.assert_allclose(out, y, atol=1e-9)


@pytest.mark.parametrize("method", ["knot-aware", "centripetal", "pchip"])
def test_straight_lines_stay_straight_on_uneven_knots(method):
    xe = np.linspace(0, PAPER_KAPPA[-1], 301)
    out = interpolate(PAPER_KAPPA, 3.0 - 20.0 * PAPER_KAPPA, xe, method=method)
    np.testing.assert_allclose(out, 3.0 - 20.0 * xe, atol=1e-9)


def test_the_paper_literal_spline_bends_straight_lines_on_uneven_knots():
    xe = np.linspace(0, PAPER_KAPPA[-1], 301)
    out = interpolate(PAPER_KAPPA, PAPER_KAPPA / PAPER_KAPPA[-1], xe, method="paper-literal")
    err = np.abs(out - xe / PAPER_KAPPA[-1]).max()
    assert err * 255 > 4.5                 # measured 0.0198 of the range: 5.0 8-bit steps on a 0..1 ramp
    even = np.linspace(0, 1, 9)
    np.testing.assert_allclose(interpolate(even, even, xe / xe[-1], method="uniform"), xe / xe[-1], atol=1e-12)


def test_knot_aware_is_the_paper_spline_on_even_knots_and_exact_for_parabolas_there():
    even = np.linspace(0.0, 0.08, 9)
    y = 1.0 + 40.0 * even - 900.0 * even ** 2
    xe = np.linspace(even[1], even[-2], 200)
    np.testing.assert_allclose(interpolate(even, y, xe), 1.0 + 40.0 * xe - 900.0 * xe ** 2, atol=1e-12)
    np.testing.assert_allclose(interpolate(even, y, xe), interpolate(even, y, xe, method="paper-literal"), atol=1e-12)
    m = knot_aware_tangents(PAPER_KAPPA, y)
    np.testing.assert_allclose(m[1:-1], (y[2:] - y[:-2]) / (PAPER_KAPPA[2:] - PAPER_KAPPA[:-2]))


STEP = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1.0])        # a steep profile: a jump between two spheres
SPIKE = np.array([0, 0, 0, 0, 1, 0, 0, 0, 0.0])


@pytest.mark.parametrize("y", [STEP, SPIKE], ids=["step", "spike"])
def test_overshoot_on_steep_data_pchip_never_centripetal_least(y):
    xe = np.linspace(0, PAPER_KAPPA[-1], 4001)
    over = {}
    for m in METHODS:
        out = interpolate(PAPER_KAPPA, y, xe, method=m)
        over[m] = max(out.max() - 1.0, -out.min())
    assert over["pchip"] <= 1e-12
    # measured (step / spike): knot-aware 0.110 / 0.124, paper-literal 0.074 / 0.074, centripetal 0.008 / 0.011
    assert over["centripetal"] < 0.25 * min(over["knot-aware"], over["uniform"])
    assert over["knot-aware"] > 0.05


def test_centripetal_does_not_depend_on_units():
    rng = np.random.default_rng(4)
    y = rng.uniform(0, 1, (PAPER_KAPPA.size, 3))
    xe = np.linspace(0, PAPER_KAPPA[-1], 97)
    a = interpolate(PAPER_KAPPA, y, xe, method="centripetal")
    b = interpolate(PAPER_KAPPA * 1000.0, 3.5e4 * y + 7.0, xe * 1000.0, method="centripetal")
    np.testing.assert_allclose((b - 7.0) / 3.5e4, a, atol=1e-9)


def test_duplicate_and_unsorted_knots_are_refused():
    with pytest.raises(ValueError, match="strictly increasing"):
        interpolate([0.0, 0.02, 0.02, 0.04], [0, 1, 1, 2], [0.01])
    with pytest.raises(ValueError, match="NaN"):
        interpolate([0.0, 1.0], [0.0, np.nan], [0.5])
    with pytest.raises(ValueError, match="x_eval"):
        interpolate([0.0, 1.0], [0.0, 1.0], [np.inf])


def test_weights_reproduce_the_linear_methods_and_stand_in_for_the_others():
    rng = np.random.default_rng(2)
    y = rng.normal(size=(PAPER_KAPPA.size, 4))
    xe = np.linspace(0, 0.07, 33)
    for m in LINEAR_METHODS:
        np.testing.assert_allclose(interpolation_weights(PAPER_KAPPA, xe, method=m) @ y,
                                   interpolate(PAPER_KAPPA, y, xe, method=m), atol=1e-12)
    np.testing.assert_array_equal(interpolation_weights(PAPER_KAPPA, xe, method="pchip"),
                                  interpolation_weights(PAPER_KAPPA, xe))


# --------------------------------------------------------------------------- properties
@st.composite
def knots_and_values(draw, monotone=False):
    n = draw(st.integers(3, 9))
    gaps = draw(st.lists(st.floats(0.05, 1.0), min_size=n - 1, max_size=n - 1))   # up to 20-fold uneven
    x = np.concatenate([[0.0], np.cumsum(gaps)]) * draw(st.floats(1e-3, 1e3))
    y = np.array(draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n)))
    if monotone:
        y = np.sort(y)
    return x, y


@FAST
@given(knots_and_values(), st.sampled_from(METHODS))
def test_property_finite_and_through_the_knots(kv, method):
    x, y = kv
    xe = np.linspace(x[0], x[-1], 57)
    out = interpolate(x, y, xe, method=method)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(interpolate(x, y, x, method=method), y, atol=1e-7 * (1 + np.abs(y).max()))


@FAST
@given(knots_and_values())
def test_property_pchip_stays_between_the_two_knots_of_each_segment(kv):
    x, y = kv
    xe = np.linspace(x[0], x[-1], 301)
    out = interpolate(x, y, xe, method="pchip")
    k = np.clip(np.searchsorted(x, xe, side="right") - 1, 0, x.size - 2)
    lo, hi = np.minimum(y[k], y[k + 1]), np.maximum(y[k], y[k + 1])
    tol = 1e-9 * (1 + np.abs(y).max())
    assert np.all(out >= lo - tol) and np.all(out <= hi + tol)


@FAST
@given(knots_and_values(monotone=True))
def test_property_pchip_keeps_monotone_data_monotone(kv):
    x, y = kv
    out = interpolate(x, y, np.linspace(x[0], x[-1], 301), method="pchip")
    assert np.all(np.diff(out) >= -1e-9 * (1 + np.abs(y).max()))


@FAST
@given(knots_and_values(), st.sampled_from(METHODS), st.floats(0.01, 100), st.floats(-50, 50),
       st.floats(0.01, 100), st.floats(-5, 5))
def test_property_affine_changes_of_units_commute(kv, method, ay, by, ax, bx):
    """Changing the units of kappa or of radiance does not change the curve."""
    x, y = kv
    xe = np.linspace(x[0], x[-1], 41)
    base = interpolate(x, y, xe, method=method)
    moved = interpolate(ax * x + bx, ay * y + by, ax * xe + bx, method=method)
    np.testing.assert_allclose((moved - by) / ay, base, atol=1e-6 * (1 + np.abs(y).max()))


@FAST
@given(knots_and_values(), knots_and_values(), st.sampled_from(LINEAR_METHODS))
def test_property_linear_methods_are_linear(kv1, kv2, method):
    x, y1 = kv1
    y2 = np.resize(kv2[1], y1.shape)
    xe = np.linspace(x[0], x[-1], 29)
    np.testing.assert_allclose(interpolate(x, 2.0 * y1 - 3.0 * y2, xe, method=method),
                               2.0 * interpolate(x, y1, xe, method=method) - 3.0 * interpolate(x, y2, xe, method=method),
                               atol=1e-9 * (1 + np.abs(y1).max() + np.abs(y2).max()))
