"""Baseline LUTs: textbook values, independent quadratures of the literal formulas, stiff limits.

Tolerances: the branches of each evaluator agree to 1e-13 where they overlap; independent
adaptive quadrature of the literal integrals agrees to 1e-12 (reached: 7e-15); a switch into the
no-blur limit may jump by at most the largest change a blur of that width makes,
sigma / sqrt(2 pi) < 4e-9.
"""
from __future__ import annotations

import argparse
import doctest
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate
from scipy.special import ive

import app.lut_cli as lut_cli
import lut.baselines as bl
from lut.baselines import (SKIN_VARIANCES_MM2, SKIN_WEIGHTS_RGB, baseline_lut, blur_clamped_cosine, cdrf, lambert,
                           preintegrated, ring_blur_clamped_cosine, ring_kernel_norm, wrap)
from lut.io import read_lut, write_lut

THETA = np.linspace(0.0, np.pi, 721)
CLAMPED = np.maximum(np.cos(THETA), 0.0)
FAST = settings(max_examples=40, deadline=None)


def test_doctests():
    assert doctest.testmod(bl, optionflags=doctest.ELLIPSIS).failed == 0


# --------------------------------------------------------------------------- Lambert, wrap
def test_lambert_values():
    np.testing.assert_allclose(lambert(np.radians([0, 60, 90, 120, 180])), [1, 0.5, 0, 0, 0], atol=1e-15)
    assert np.all(lambert(THETA) >= 0)


def test_wrap_values():
    np.testing.assert_allclose(wrap(np.radians([0, 90, 180]), w=0.5), [1, 1 / 3, 0], atol=1e-15)
    np.testing.assert_allclose(wrap(np.radians([0, 90, 180]), w=1.0), [1, 0.5, 0], atol=1e-15)
    np.testing.assert_array_equal(wrap(THETA, w=0.0), lambert(THETA))
    # zero crossing at cos theta = -w
    assert wrap(np.arccos(-0.3) - 1e-6, w=0.3) > 0 and wrap(np.arccos(-0.3) + 1e-6, w=0.3) == 0
    with pytest.raises(ValueError, match="w"):
        wrap(0.0, w=-0.1)


# --------------------------------------------------------------------------- the CDRF blur
def _blur_by_quadrature(theta: float, sigma: float) -> float:
    """The literal definition: int max(cos(theta - x), 0) N(x; 0, sigma^2) dx over the line."""
    def f(x):
        return max(math.cos(theta - x), 0.0) * math.exp(-0.5 * (x / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    lim = 12 * sigma
    kinks = [theta - math.pi / 2 + 2 * math.pi * n for n in range(-8, 9)]
    kinks += [theta + math.pi / 2 + 2 * math.pi * n for n in range(-8, 9)]
    pts = sorted(p for p in kinks + [0.0] if -lim < p < lim)
    edges = [-lim] + pts + [lim]
    return sum(integrate.quad(f, lo, hi, epsabs=1e-14, epsrel=1e-13, limit=200)[0]
               for lo, hi in zip(edges[:-1], edges[1:]))


@pytest.mark.parametrize("sigma", [1e-3, 0.05, 0.3, 0.5, 0.8, 2.0])
def test_blur_matches_literal_quadrature(sigma):
    theta = np.radians([0, 30, 75, 90, 105, 150, 180])
    expected = [_blur_by_quadrature(t, sigma) for t in theta]
    np.testing.assert_allclose(blur_clamped_cosine(theta, sigma), expected, rtol=0, atol=1e-12)


def test_blurred_kink_is_sigma_over_sqrt_2pi():
    # at theta = 90 deg the clamped cosine is a unit ramp: E[max(X, 0)] = sigma / sqrt(2 pi) + O(sigma^3)
    s = 1e-3
    assert abs(blur_clamped_cosine(np.pi / 2, s) - s / math.sqrt(2 * math.pi)) < 1e-9


@pytest.mark.parametrize("sigma", [0.0, 1e-9, 1e-4, 0.1, 0.5, 0.50001, 1.3, 4.0, 30.0])
def test_blur_odd_part_is_damped_cosine(sigma):
    # c(t) - c(pi - t) = cos t, and the blur damps the first harmonic by exp(-sigma^2 / 2)
    f = blur_clamped_cosine(THETA, sigma)
    g = blur_clamped_cosine(np.pi - THETA, sigma)
    np.testing.assert_allclose(f - g, np.exp(-sigma**2 / 2) * np.cos(THETA), rtol=0, atol=1e-13)


@FAST
@given(sigma=st.floats(0.02, 0.75), theta=st.floats(0.0, math.pi))
def test_blur_branches_agree_where_they_overlap(sigma, theta):
    t, s = np.array([theta]), np.array([sigma])
    a = bl._blur_erf(t, s)
    b = bl._blur_series(t, s, terms=int(5 / sigma) + 20)
    assert abs(a[0] - b[0]) < 1e-13


def test_blur_continuous_across_series_switch():
    s0 = bl.SIGMA_SERIES_RAD
    below = blur_clamped_cosine(THETA, s0)
    above = blur_clamped_cosine(THETA, np.nextafter(s0, 1.0))
    assert np.abs(below - above).max() < 1e-13


def test_blur_sigma_to_zero_is_clamped_cosine_exactly():
    np.testing.assert_array_equal(blur_clamped_cosine(THETA, 0.0), CLAMPED)
    np.testing.assert_array_equal(blur_clamped_cosine(THETA, 0.5 * bl.SIGMA_EXACT_RAD), CLAMPED)
    np.testing.assert_array_equal(cdrf(THETA, 0.0, l_d_mm=12.0), CLAMPED)
    # across the switch the jump is bounded by what a blur of that width can do
    s0 = bl.SIGMA_EXACT_RAD
    jump = np.abs(blur_clamped_cosine(THETA, s0 * (1 + 1e-9)) - blur_clamped_cosine(THETA, s0 * (1 - 1e-9)))
    assert jump.max() <= s0 / math.sqrt(2 * math.pi) * (1 + 1e-6) + 1e-16
    # and just above it the erf branch is a clean blurred kink
    for s in (1.01e-8, 1e-6, 1e-4):
        d = blur_clamped_cosine(THETA, s) - CLAMPED
        assert np.all(np.isfinite(d)) and np.abs(d).max() <= s / math.sqrt(2 * math.pi) * (1 + 1e-6)


@pytest.mark.parametrize("sigma", [10.0, 1e3, 1e6, 1e150, math.inf])
def test_blur_sigma_large_is_circular_mean(sigma):
    f = blur_clamped_cosine(THETA, sigma)
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(f, 1 / np.pi, rtol=0, atol=1e-15)   # no ringing: flat to 1e-15


def test_blur_moderately_large_sigma_no_ringing():
    for s in (2.0, 3.0, 5.0):
        f = blur_clamped_cosine(THETA, s)
        assert np.all(np.diff(f) <= 1e-15)
        # first harmonic cos(t) / 2, the rest sum_m (2/pi) / (4 m^2 - 1) = 1/pi < 1/3, damped by e^{-2 s^2}
        assert np.all(np.abs(f - 1 / np.pi) <= 0.5 * math.exp(-s * s / 2) + math.exp(-2 * s * s) / 3)


def test_blur_nan_in_nan_out():
    out = blur_clamped_cosine(np.array([np.nan, 0.0, np.inf]), np.array([0.1, np.nan, 0.1]))
    assert np.all(np.isnan(out))
    with pytest.raises(ValueError, match="sigma_rad"):
        blur_clamped_cosine(0.0, -1.0)


@FAST
@given(theta=st.floats(-30.0, 30.0), sigma=st.one_of(st.just(0.0), st.floats(1e-12, 200.0)))
def test_blur_even_periodic_bounded(theta, sigma):
    f = blur_clamped_cosine(theta, sigma)
    assert 0.0 <= f <= 1.0
    assert abs(f - blur_clamped_cosine(-theta, sigma)) < 1e-12
    assert abs(f - blur_clamped_cosine(theta + 2 * np.pi, sigma)) < 1e-11
    assert abs(f - blur_clamped_cosine(np.pi - theta, sigma) - math.exp(-sigma**2 / 2) * math.cos(theta)) < 1e-12


@FAST
@given(sigma=st.one_of(st.just(0.0), st.floats(1e-9, 50.0)))
def test_blur_conserves_circle_integral(sigma):
    # midpoint rule on [0, pi] = 8192 points on the circle: exact to ~1e-8 even for the kink
    n = 4096
    theta = (np.arange(n) + 0.5) * np.pi / n
    integral = blur_clamped_cosine(theta, sigma).sum() * np.pi / n   # half the circle (even)
    assert abs(integral - 1.0) < 1e-7


@FAST
@given(s1=st.floats(0.0, 20.0), s2=st.floats(0.0, 20.0))
def test_blur_heat_flow_monotone(s1, s2):
    lo, hi = min(s1, s2), max(s1, s2)
    f_lo, f_hi = blur_clamped_cosine(THETA, lo), blur_clamped_cosine(THETA, hi)
    assert np.all(np.diff(f_lo) <= 1e-14) and np.all(np.diff(f_hi) <= 1e-14)   # non-increasing in theta
    assert f_hi[0] <= f_lo[0] + 1e-14                                          # the lit pole darkens
    assert f_hi[-1] >= f_lo[-1] - 1e-14                                        # the dark pole brightens


# --------------------------------------------------------------------------- pre-integrated
def _penner_by_quadrature(theta: float, r_mm: float, variances, weights) -> float:
    """The literal formula: ring integral of cos(theta + x)^+ R(2 r sin(x/2)) over [-pi, pi]."""
    def profile(x):
        d2 = (2 * r_mm * math.sin(x / 2)) ** 2
        return sum(w * math.exp(-d2 / (2 * v)) / (2 * math.pi * v) for v, w in zip(variances, weights))
    kinks = sorted(p for p in (-math.pi / 2 - theta, math.pi / 2 - theta, 0.0, 3 * math.pi / 2 - theta)
                   if -math.pi < p < math.pi)
    edges = [-math.pi] + kinks + [math.pi]
    opts = dict(epsabs=1e-15, epsrel=1e-12, limit=400)
    num = sum(integrate.quad(lambda x: max(math.cos(theta + x), 0.0) * profile(x), a, b, **opts)[0]
              for a, b in zip(edges[:-1], edges[1:]))
    den = sum(integrate.quad(profile, a, b, **opts)[0] for a, b in zip(edges[:-1], edges[1:]))
    return num / den


@pytest.mark.parametrize("kappa", [0.2, 1.0, 5.0])
def test_preintegrated_skin_matches_literal_quadrature(kappa):
    theta = np.radians([0, 60, 90, 120, 180])
    got = preintegrated(theta, kappa)
    for c in range(3):
        w = [row[c] for row in SKIN_WEIGHTS_RGB]
        expected = [_penner_by_quadrature(t, 1 / kappa, SKIN_VARIANCES_MM2, w) for t in theta]
        np.testing.assert_allclose(got[:, c], expected, rtol=0, atol=1e-12)


def _ring_blur_fourier(theta, beta, terms=4000):
    """Independent: the von Mises kernel multiplies harmonic k by I_k(beta) / I_0(beta)."""
    k = np.arange(terms)
    rho = ive(k, beta) / ive(0, beta)
    a = np.zeros(terms)
    a[0], a[1] = 1 / np.pi, 0.5
    m = np.arange(1, terms // 2)
    a[2 * m] = (2 / np.pi) * (-1.0) ** (m + 1) / (4 * m * m - 1)
    return np.cos(np.outer(theta, k)) @ (a * rho)


@pytest.mark.parametrize("beta", [0.0, 1e-3, 0.5, 3.0, 41.0, 41.5, 42.0, 300.0, 2e4])
def test_ring_blur_matches_fourier_series(beta):
    np.testing.assert_allclose(ring_blur_clamped_cosine(THETA, beta), _ring_blur_fourier(THETA, beta),
                               rtol=0, atol=1e-13)


@pytest.mark.parametrize("beta", [0.0, 0.7, 40.0, 1e3, 1e9])
def test_ring_blur_odd_part(beta):
    # c(t) - c(pi - t) = cos t; the von Mises kernel damps it by I_1 / I_0
    rho1 = ive(1, beta) / ive(0, beta) if beta <= 1e6 else 1 - 1 / (2 * beta)
    f = ring_blur_clamped_cosine(THETA, beta) - ring_blur_clamped_cosine(np.pi - THETA, beta)
    np.testing.assert_allclose(f, rho1 * np.cos(THETA), rtol=0, atol=1e-13)


def test_ring_blur_switches_are_continuous():
    b0 = bl._TAIL   # full half-circle vs kernel-sized interval
    a, b = ring_blur_clamped_cosine(THETA, b0 * (1 - 1e-12)), ring_blur_clamped_cosine(THETA, b0 * (1 + 1e-12))
    assert np.abs(a - b).max() < 1e-13
    # the normaliser's switch to its asymptotic series
    assert abs(ring_kernel_norm(1e6) / ring_kernel_norm(np.nextafter(1e6, 2e6)) - 1) < 1e-12
    # the no-blur switch at beta = 1e16 (kernel 1e-8 rad wide)
    jump = np.abs(ring_blur_clamped_cosine(THETA, 1e16) - ring_blur_clamped_cosine(THETA, np.nextafter(1e16, 2e16)))
    assert jump.max() <= 1e-8 / math.sqrt(2 * math.pi) * (1 + 1e-6)


def test_ring_blur_kernel_narrower_than_any_grid():
    # beta = 1e14: the kernel (1e-7 rad) is far narrower than a LUT column; the adaptive nodes follow it
    f = ring_blur_clamped_cosine(THETA, 1e14)
    assert np.all(np.isfinite(f))
    assert np.abs(f - CLAMPED).max() <= 1e-7 / math.sqrt(2 * math.pi) * (1 + 1e-6)
    np.testing.assert_array_equal(ring_blur_clamped_cosine(THETA, np.inf), CLAMPED)


@FAST
@given(theta=st.floats(-20.0, 20.0), log_beta=st.floats(-6.0, 17.0))
def test_ring_blur_properties(theta, log_beta):
    beta = 10.0 ** log_beta
    f = ring_blur_clamped_cosine(theta, beta)
    assert 0.0 <= f <= 1.0
    assert abs(f - ring_blur_clamped_cosine(-theta, beta)) < 1e-12
    assert abs(f - ring_blur_clamped_cosine(theta + 2 * np.pi, beta)) < 1e-11


def test_preintegrated_flat_row_is_clamped_cosine_exactly():
    out = preintegrated(THETA, 0.0)
    for c in range(3):
        np.testing.assert_array_equal(out[:, c], CLAMPED)
    assert preintegrated(0.0, 0.0).tolist() == [1.0, 1.0, 1.0]
    # continuity across the flat switch (kappa sqrt(v_max) = 1e-8)
    k0 = 1e-8 / math.sqrt(max(SKIN_VARIANCES_MM2))
    jump = np.abs(preintegrated(THETA, k0 * (1 + 1e-9)) - preintegrated(THETA, k0 * (1 - 1e-9)))
    assert jump.max() <= 1e-8 / math.sqrt(2 * math.pi) * (1 + 1e-6)


def test_preintegrated_very_large_radius():
    k = 1e-6   # r = 1 km: kernels far narrower than the quadrature spacing of any fixed grid
    d = preintegrated(THETA, k) - CLAMPED[:, None]
    assert np.all(np.isfinite(d))
    assert np.abs(d).max() <= k * math.sqrt(max(SKIN_VARIANCES_MM2)) / math.sqrt(2 * math.pi) * (1 + 1e-3)


def test_preintegrated_very_small_radius_is_circular_mean():
    # r = 1 um: every kernel is wider than the circle; D = 1/pi + (beta / 4) cos theta + ...
    out = preintegrated(THETA, 1e3)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, 1 / np.pi, rtol=0, atol=1e-4)


def test_preintegrated_no_nan_kappa_0_to_10():
    kappa = np.linspace(0.0, 10.0, 41)
    for params in ({}, {"profile": "gaussian", "sigma_mm": 1.0}, {"profile": "gaussian", "sigma_mm": (3.0, 1.0, 0.1)}):
        out = preintegrated(THETA[None, ::4], kappa[:, None], **params)
        assert out.shape == (41, 181, 3) and np.all(np.isfinite(out))
        assert np.all((out >= 0) & (out <= 1))
        assert np.all(np.diff(out, axis=1) <= 1e-13)                # non-increasing in theta
        assert np.all(np.diff(out[:, 0], axis=0) <= 1e-13)          # lit pole darkens with curvature
        assert np.all(np.diff(out[:, -1], axis=0) >= -1e-13)        # dark pole brightens


def test_preintegrated_conserves_row_integral():
    n = 2048
    theta = (np.arange(n) + 0.5) * np.pi / n
    out = preintegrated(theta[None, :], np.array([0.0, 0.05, 0.5, 3.0, 10.0])[:, None])
    np.testing.assert_allclose(out.mean(axis=1), 1 / np.pi, rtol=0, atol=1e-7)


def test_preintegrated_skin_is_red_in_the_shadow():
    theta = np.radians(np.linspace(100, 180, 33))
    out = preintegrated(theta, 0.5)                                  # r = 2 mm
    assert np.all(out[:, 0] >= out[:, 1]) and np.all(out[:, 1] >= out[:, 2])
    assert out[0, 0] > 1.5 * out[0, 2]


def test_preintegrated_single_gaussian():
    theta = np.radians([0, 45, 90, 135, 180])
    gray = preintegrated(theta, 0.5, profile="gaussian", sigma_mm=1.0)
    np.testing.assert_array_equal(gray[:, 0], gray[:, 1])
    np.testing.assert_array_equal(gray[:, 0], gray[:, 2])
    beta = (1 / 0.5) ** 2 / 1.0 ** 2
    np.testing.assert_allclose(gray[:, 0], _ring_blur_fourier(theta, beta), rtol=0, atol=1e-13)
    rgb = preintegrated(theta, 0.5, profile="gaussian", sigma_mm=(2.0, 1.0, 0.5))
    np.testing.assert_allclose(rgb[:, 1], gray[:, 0], atol=1e-15)
    assert rgb[-1, 0] > rgb[-1, 1] > rgb[-1, 2]


@pytest.mark.parametrize("params, match", [
    ({"profile": "gaussian"}, "sigma_mm: required"),
    ({"profile": "skin", "sigma_mm": 1.0}, "sigma_mm: only"),
    ({"profile": "dipole"}, "profile: expected 'skin' or 'gaussian'"),
    ({"profile": "gaussian", "sigma_mm": -1.0}, "sigma_mm: expected"),
    ({"profile": "gaussian", "sigma_mm": (1.0, 2.0)}, "sigma_mm: expected"),
])
def test_preintegrated_bad_params(params, match):
    with pytest.raises(ValueError, match=match):
        preintegrated(0.0, 0.1, **params)


def test_negative_curvature_refused():
    with pytest.raises(ValueError, match="kappa_per_mm"):
        preintegrated(0.0, -0.1)
    with pytest.raises(ValueError, match="kappa_per_mm"):
        cdrf(0.0, -0.1, l_d_mm=1.0)
    with pytest.raises(ValueError, match="l_d_mm"):
        cdrf(0.0, 0.1, l_d_mm=-1.0)


# --------------------------------------------------------------------------- CDRF as a LUT
def test_cdrf_lut_rows():
    lut = baseline_lut("cdrf", width=181, height=64, l_d_mm=10.0)
    v = lut.values[:, :, 0].astype(np.float64)
    sigma = 10.0 * lut.kappa_centres_per_mm()
    # every row keeps the clamped cosine's mean over the circle (midpoint rule on [0, pi])
    err = np.abs(v.mean(axis=1) - 1 / np.pi)
    assert err.max() < 1e-5
    assert err[sigma > 0.05].max() < 2e-7     # float32 storage; the quadrature itself is exact there
    assert np.all(np.diff(v, axis=1) <= 1e-7) and np.all(np.diff(v[:, 0]) <= 1e-7)


def test_cdrf_no_nan_kappa_0_to_10():
    kappa = np.linspace(0.0, 10.0, 101)[:, None]
    for l_d in (0.0, 0.1, 2.0, 12.0, 50.0):
        out = cdrf(THETA[None, :], kappa, l_d_mm=l_d)
        assert np.all(np.isfinite(out)) and np.all((out >= 0) & (out <= 1))


# --------------------------------------------------------------------------- dispatch and files
ALL = [("lambert", {}), ("wrap", {"w": 0.5}), ("cdrf", {"l_d_mm": 10.0}), ("preintegrated", {}),
       ("preintegrated", {"profile": "gaussian", "sigma_mm": (2.0, 1.0, 0.5)})]


@pytest.mark.parametrize("name, params", ALL)
@pytest.mark.parametrize("u_axis", ["theta", "ndotl"])
def test_baseline_lut_format(name, params, u_axis):
    lut = baseline_lut(name, width=37, height=9, kappa_max_per_mm=0.5, u_axis=u_axis, **params)
    assert lut.values.shape == (9, 37, 3) and lut.values.dtype == np.float32
    assert lut.u_axis == u_axis and lut.view_falloff == {"model": "none"} and lut.measured_kappa_per_mm == ()
    assert lut.source["baseline"] == name
    func = bl.BASELINES[name][0]
    expected = func(lut.theta_centres_rad()[None, :], lut.kappa_centres_per_mm()[:, None], **params)
    np.testing.assert_allclose(lut.values, expected, rtol=0, atol=1e-7)
    # the formula is 1 at kappa = 0, theta = 0
    np.testing.assert_allclose(func(np.zeros((1, 1)), np.zeros((1, 1)), **params), 1.0, atol=0)


@pytest.mark.parametrize("name, params", ALL)
def test_baseline_exr_round_trip(tmp_path, name, params):
    lut = baseline_lut(name, width=46, height=12, **params)
    back = read_lut(write_lut(lut, tmp_path / "lut.exr"))
    np.testing.assert_array_equal(back.values, lut.values)
    assert back.source == {"baseline": name, "params": {k: (list(v) if isinstance(v, tuple) else v)
                                                        for k, v in params.items()}}
    half = read_lut(write_lut(lut, tmp_path / "half.exr", half=True))
    np.testing.assert_allclose(half.values, lut.values, rtol=2**-11, atol=2**-24)


def test_baseline_lut_errors():
    with pytest.raises(ValueError, match=r"lambert, wrap, cdrf, preintegrated.*did you mean 'cdrf'"):
        baseline_lut("cdfr", width=8, height=4)
    with pytest.raises(ValueError, match="cdrf needs l_d_mm"):
        baseline_lut("cdrf", width=8, height=4)
    with pytest.raises(ValueError, match=r"wrap does not take l_d_mm \(accepted: w\)"):
        baseline_lut("wrap", width=8, height=4, w=0.5, l_d_mm=3.0)
    with pytest.raises(ValueError, match="width"):
        baseline_lut("lambert", width=1, height=4)
    with pytest.raises(ValueError, match="u_axis"):
        baseline_lut("lambert", width=8, height=4, u_axis="phi")


# --------------------------------------------------------------------------- CLI
def _parser():
    parser = argparse.ArgumentParser(prog="lut")
    sub = parser.add_subparsers(dest="command", required=True)
    lut_cli.add_baseline_command(sub)
    return parser


def test_cli_baseline_writes_lut(tmp_path, capsys):
    out = tmp_path / "cdrf.exr"
    args = _parser().parse_args(["baseline", "cdrf", "--out", str(out), "--width", "30", "--height", "5",
                                 "--kappa-max", "0.1", "--param", "l_d_mm=8"])
    assert args.func(args) == 0
    lut = read_lut(out)
    assert lut.values.shape == (5, 30, 3) and lut.kappa_max_per_mm == 0.1
    assert lut.source["params"] == {"l_d_mm": 8.0}
    assert "wrote" in capsys.readouterr().out


def test_cli_baseline_per_channel_param(tmp_path):
    out = tmp_path / "pi.exr"
    args = _parser().parse_args(["baseline", "preintegrated", "--out", str(out), "--width", "8", "--height", "3",
                                 "--u-axis", "ndotl", "--half",
                                 "--param", "profile=gaussian", "--param", "sigma_mm=2,1,0.5"])
    assert args.func(args) == 0
    assert read_lut(out).u_axis == "ndotl"


@pytest.mark.parametrize("argv, message", [
    (["baseline", "lamberd", "--out", "x.exr"], "did you mean 'lambert'"),
    (["baseline", "wrap", "--out", "x.exr", "--param", "w"], "expected KEY=VALUE"),
    (["baseline", "wrap", "--out", "x.exr", "--param", "w=-2"], "w: expected"),
])
def test_cli_baseline_user_errors(tmp_path, capsys, argv, message):
    argv = [a if a != "x.exr" else str(tmp_path / a) for a in argv]
    args = _parser().parse_args(argv)
    assert args.func(args) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("name, param", [("wrap", "w=0.5"), ("cdrf", "l_d_mm=8")])
def test_cli_baseline_without_param_uses_the_viewers_defaults(tmp_path, capsys, name, param):
    """``lut baseline wrap`` / ``cdrf`` with no --param write the LUT the viewer draws (w = 0.5, l_d = 8 mm):
    the same texels as with the parameter given."""
    from lut.baselines import DEFAULT_PARAMS
    from viewer.scene import BASELINE_DEFAULTS

    assert BASELINE_DEFAULTS == DEFAULT_PARAMS
    for argv, out in (([], tmp_path / "default.exr"), (["--param", param], tmp_path / "given.exr")):
        args = _parser().parse_args(["baseline", name, "--out", str(out), "--width", "31", "--height", "8", *argv])
        assert args.func(args) == 0
    assert param in capsys.readouterr().out
    np.testing.assert_array_equal(read_lut(tmp_path / "default.exr").values, read_lut(tmp_path / "given.exr").values)


def test_cli_baseline_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    args = _parser().parse_args(["baseline", "lambert", "--out", str(blocker / "lut.exr")])
    assert args.func(args) == 1
    err = capsys.readouterr().err
    assert "cannot write the LUT" in err and "Traceback" not in err
