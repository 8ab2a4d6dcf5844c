"""The profile's model terms that cover what the separable view model and the theta fill leave out
(calibrate.profiles: view_trend_rel, view_back_rel, pole_fill_alternative), each
checked from a known truth; their coverage on Monte Carlo physics is tests/calibrate/test_mc_accuracy.py's."""
from __future__ import annotations

import math

import numpy as np
import pytest

from calibrate.profiles import (BACK_TILT_PRIOR, bin_samples, fresnel_falloff, pole_fill_alternative,
                                view_back_rel, view_trend_rel)

FRES = {"model": "fresnel", "eta": 1.44}


def _bins(extra, *, tilt=None, n_tilt=1, n=200_000, flat=False):
    """One light at 90 deg: theta seen at phi = |90 - theta| + U(0, 20); P = cos-like (``flat``: 1), V Fresnel,
    times extra(phi)."""
    rng = np.random.default_rng(5)
    th = rng.uniform(0.0, 180.0, n)
    ph = np.abs(90.0 - th) + rng.uniform(0.0, 20.0, th.size)
    keep = ph < 79.0
    th, ph = th[keep], ph[keep]
    p = np.ones_like(th) if flat else np.maximum(np.cos(np.radians(th)), 0.0) + 0.05
    v = p * fresnel_falloff(np.radians(ph), eta=1.44) * extra(np.radians(ph))
    tl = None if tilt is None else tilt(th, ph)
    return bin_samples(np.radians(th), np.radians(ph), v[:, None], theta_bin_deg=2.0, phi_bin_deg=2.0,
                       tilt=tl, n_tilt=n_tilt)


def test_view_trend_is_zero_for_a_separable_view_and_recovers_a_planted_drift():
    """Noise-free separable data, P constant (so the bins' spread in theta does not enter): the trend term
    is below 0.5 % everywhere (a bin's mean of V over its pixels is not V at the bin's mean phi; 0.29 %
    measured). With exp(-0.1 phi^2) left out of V, each row's phi = 0 value is off by
    0.1 <phi^2>: the term recovers it within 10 % (rows with 5 phi bins or more)."""
    flat = view_trend_rel(_bins(lambda ph: np.ones_like(ph), flat=True), FRES, phi_max_deg=80.0, prefer_normal_deg=None)
    assert np.all(flat < 0.005), flat.max()
    b = _bins(lambda ph: np.exp(-0.1 * ph ** 2), flat=True)
    got = view_trend_rel(b, FRES, phi_max_deg=80.0, prefer_normal_deg=None, pooled=False)
    _assert_pooled_is_the_rms_of_the_rows_around(b, got)
    n = b.count.astype(float)
    x = np.nan_to_num(b.phi_mean_rad) ** 2
    w = n * fresnel_falloff(np.nan_to_num(b.phi_mean_rad), eta=1.44) ** 2
    want = 0.1 * (w * x).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    rows = (n > 0).sum(axis=1) >= 5
    np.testing.assert_allclose(got[rows], want[rows], rtol=0.10)


def _assert_pooled_is_the_rms_of_the_rows_around(b, per_row):
    """The term calibrate uses (pooled) is, at each row with data, the RMS of the rows' own estimates over
    the row and TREND_POOL_BINS on each side, those with an estimate (with a drift planted: > 0); 0 where none."""
    from calibrate.profiles import TREND_POOL_BINS
    pooled = view_trend_rel(b, FRES, phi_max_deg=80.0, prefer_normal_deg=None)
    est = per_row > 0
    assert est.sum() > 20
    for i in np.nonzero(b.count.sum(axis=1) > 0)[0]:
        near = [r for r in range(max(0, i - TREND_POOL_BINS), min(est.size, i + TREND_POOL_BINS + 1)) if est[r]]
        want = np.sqrt(np.mean(per_row[near] ** 2)) if near else 0.0
        assert pooled[i] == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_view_back_is_the_prior_where_the_view_leans_towards_the_light_and_zero_where_a_sweep_saw_the_tilt():
    """tilt = +1 on every pixel: the term is BACK_TILT_PRIOR times the weighted mean sin(phi), within 1e-9
    of that computed here; tilt = -1: zero; both classes at every bin (two lights): zero."""
    ones = lambda ph: np.ones_like(ph)  # noqa: E731
    plus = _bins(ones, tilt=lambda th, ph: np.ones_like(th), n_tilt=3)
    got = view_back_rel(plus, FRES, phi_max_deg=80.0, prefer_normal_deg=None)
    phi = np.nan_to_num(plus.phi_mean_rad)
    w = plus.count * fresnel_falloff(phi, eta=1.44) ** 2
    want = BACK_TILT_PRIOR * (w * np.sin(phi)).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert got.max() > 0.1
    minus = _bins(ones, tilt=lambda th, ph: -np.ones_like(th), n_tilt=3)
    assert np.all(view_back_rel(minus, FRES, phi_max_deg=80.0, prefer_normal_deg=None) == 0)
    both = _bins(ones, tilt=lambda th, ph: np.where(np.arange(th.size) % 2 == 0, 1.0, -1.0), n_tilt=3)
    assert np.all(view_back_rel(both, FRES, phi_max_deg=80.0, prefer_normal_deg=None) == 0)


def test_view_trend_recovers_a_planted_p1_anisotropy_along_the_rows():
    """One light's geometry, tilt = -cot(theta) cot(phi) (clipped to [-1, 1]), P constant, and the first-order
    anisotropy exp(0.2 sin(phi) tilt) left out of V: each row's phi = 0 value is off by 0.2 |<sin(phi) tilt>|,
    and the term (regressed on sin(phi) tilt) recovers it within 10 % (rows with 5 phi bins or more);
    the term is below 0.5 % where nothing was planted."""
    def tilt(th, ph):
        return np.clip(-1.0 / np.tan(np.radians(th)) / np.tan(np.radians(np.maximum(ph, 1e-3))), -1.0, 1.0)

    rng = np.random.default_rng(11)
    th = rng.uniform(1.0, 179.0, 200_000)
    ph = np.abs(90.0 - th) + rng.uniform(0.0, 20.0, th.size)
    keep = ph < 79.0
    th, ph = th[keep], ph[keep]
    tl = tilt(th, ph)
    base = fresnel_falloff(np.radians(ph), eta=1.44)
    for a in (0.0, 0.2):
        v = base * np.exp(a * np.sin(np.radians(ph)) * tl)
        b = bin_samples(np.radians(th), np.radians(ph), v[:, None], theta_bin_deg=2.0, phi_bin_deg=2.0,
                        tilt=tl, n_tilt=3)
        got = view_trend_rel(b, FRES, phi_max_deg=80.0, prefer_normal_deg=None, pooled=False)
        if a == 0.0:
            assert np.all(view_trend_rel(b, FRES, phi_max_deg=80.0, prefer_normal_deg=None) < 0.005), got.max()
            continue
        _assert_pooled_is_the_rms_of_the_rows_around(b, got)
        n = b.count.astype(float)
        x = np.sin(np.nan_to_num(b.phi_mean_rad)) * np.nan_to_num(b.tilt_mean)
        w = n * fresnel_falloff(np.nan_to_num(b.phi_mean_rad), eta=1.44) ** 2
        want = a * np.abs((w * x).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300))
        rows = ((n > 0).sum(axis=1) >= 5) & (want > 0.01)
        np.testing.assert_allclose(got[rows], want[rows], rtol=0.10)


def test_pole_fill_alternative_vanishes_on_a_line_in_cos_theta_and_measures_a_flat_fill():
    """Measured from 30 deg on, P = 1 + cos(theta): the line in cos(theta) reproduces it, so filling the pole
    with P itself gives a term below 1e-12; filling it flat at P(30 deg) gives the gap's true difference."""
    th = np.arange(0.5, 180.0, 1.0)
    p = (1.0 + np.cos(np.radians(th)))[:, None]
    measured = th > 30.0
    assert np.all(pole_fill_alternative(th, p, measured) < 1e-12)
    flat = p.copy()
    flat[~measured] = p[measured][0]
    got = pole_fill_alternative(th, flat, measured)
    np.testing.assert_allclose(got[~measured, 0], (p - flat)[~measured, 0], atol=1e-12)
    assert np.all(got[measured] == 0)


def test_pole_fill_line_recovers_a_line_in_cos_theta_and_carries_the_bins_stderr():
    """Known truth P = 1 + cos(theta) measured from 30 deg on: the gap at the lit pole is filled by the line in
    cos(theta) through the 10 nearest measured bins, exactly (1e-12); with noise of 1 % on those bins, the
    stated stderr of each filled bin matches the spread of 4000 noisy fills within 5 %. No gap, or fewer
    than 10 measured bins: no line (the spline's fill stays)."""
    from calibrate.profiles import POLE_FIT_BINS, pole_fill_line

    th = np.arange(0.5, 180.0, 1.0)
    p = (1.0 + np.cos(np.radians(th)))[:, None]
    se = np.full_like(p, 0.01)
    measured = th > 30.0
    vals, err = pole_fill_line(th, p, se, measured)
    lo = int(np.argmax(measured))
    assert vals.shape == (lo, 1)
    np.testing.assert_allclose(vals, p[:lo], atol=1e-12)
    rng = np.random.default_rng(3)
    fills = np.array([pole_fill_line(th, p + rng.normal(size=p.shape) * se, se, measured)[0][:, 0]
                      for _ in range(4000)])
    np.testing.assert_allclose(fills.std(axis=0), err[:, 0], rtol=0.05)
    assert pole_fill_line(th, p, se, np.ones_like(measured)) is None
    few = np.zeros_like(measured)
    few[40:40 + POLE_FIT_BINS - 1] = True
    assert pole_fill_line(th, p, se, few) is None
