"""lut/build.py and lut/resolution.py: the LUT builder against known truth, and the size search.

Truth: the simulator's physical profile (``core.dipole.exitance_profile``, dipole in a
wax-like sphere) at any radius. The builder gets only the paper's 8 radii (50..15 mm), like the
rig, and is compared with the truth at radii in between. Errors are quoted in 8-bit steps (1/255
of the LUT's scale, kappa = 0, theta = 0 being 1).
"""
from __future__ import annotations

import numpy as np
import pytest

from core.splines import METHODS
from lut.build import (MASK_EXTRAPOLATED, MASK_FILLED, MASK_MEASURED, STEP_8BIT, ProfileRow, build_lut,
                       compare_methods, lut_function)
from lut.io import Lut, sample_lut, sample_uv
from lut.resolution import bilinear_matrix, choose_size, reconstruct, reconstruction_error

PAPER_RADII = (50, 45, 40, 35, 30, 25, 20, 15)
THETA = np.arange(0.5, 180.0, 1.0)                  # calibrate's 1-degree bins


def _row(kappa, values, *, stderr=None, span=(0.0, 180.0), theta=THETA):
    values = np.asarray(values, float)
    values = values[:, None] if values.ndim == 1 else values
    se = np.full_like(values, 1e-3) if stderr is None else np.asarray(stderr, float).reshape(values.shape)
    measured = (theta >= span[0]) & (theta <= span[1])
    return ProfileRow(float(kappa), theta, values, se, measured, span)


@pytest.fixture(scope="module")
def sim():
    """Gray phi = 0 profiles of the simulated wax at the 8 paper radii and at 9 radii in between."""
    from core.dipole import exitance_profile
    from core.radiance import Medium

    medium = Medium.from_lengths()

    def gray(radius):
        theta, m = exitance_profile(radius, medium, n_theta=181, n_psi=61)
        return np.interp(THETA, np.degrees(theta), m.mean(axis=1))
    rows = [_row(1.0 / r, gray(r), stderr=1e-4 * np.ones(THETA.size)) for r in PAPER_RADII]
    truth_k = np.linspace(1.0 / 50, 1.0 / 15, 9)[1:-1] + 0.0011
    truth = np.stack([gray(1.0 / k) for k in truth_k])
    return rows[::-1], truth_k, truth


def _errors_steps(rows, truth_k, truth, method):
    f = lut_function(rows, method=method)
    got = f(THETA, truth_k)[..., 0]
    return float(np.abs(got - truth / f.amplitude[0]).max() / STEP_8BIT)


# --------------------------------------------------------------------------- against the truth
def test_methods_against_the_physical_truth_between_the_paper_radii(sim):
    rows, truth_k, truth = sim
    err = {m: _errors_steps(rows, truth_k, truth, m) for m in METHODS}
    print("max error between the paper radii, 8-bit steps:", {m: round(e, 3) for m, e in err.items()})
    # measured: knot-aware 0.13, paper-literal 0.48, centripetal 0.13, pchip 0.08
    assert err["knot-aware"] < 0.25 and err["pchip"] < 0.25 and err["centripetal"] < 0.25
    assert err["uniform"] > 0.4 and err["uniform"] > 2.5 * err["knot-aware"]


def test_paper_literal_error_on_the_real_spacing_in_8bit_steps(sim):
    """The index-uniform spline against knot-aware on the real 7.5-fold uneven kappa spacing."""
    rows = sim[0]
    cmp = compare_methods(rows, width=181, height=64)
    uni = cmp["paper-literal" if "paper-literal" in cmp else "uniform"]
    print("paper-literal vs knot-aware:", round(uni["max_steps_8bit"], 2), "steps max,",
          [round(g["max_steps_8bit"], 2) for g in uni["by_interval"]])
    # measured on the simulated wax: 0.58 steps max (anchor gap 0..0.02 /mm), up to 0.53 between spheres;
    # its error against the truth is 0.48 steps where knot-aware has 0.13 (test above), and on a
    # straight ramp over the LUT it is 5 steps (test_splines)
    assert uni["max_steps_8bit"] > 0.4
    assert uni["by_interval"][0]["kappa_per_mm"] == [0.0, 0.02]
    assert cmp["knot-aware"]["max_abs"] == 0.0 and cmp["knot-aware"]["cells_changed"] == 0


def test_rows_at_the_measured_radii_are_the_profiles(sim):
    rows, _, _ = sim
    f = lut_function(rows)
    for r in rows:
        got = f(THETA, [r.kappa_per_mm])[0, :, 0]
        np.testing.assert_allclose(got, r.values[:, 0] / f.amplitude[0], atol=1e-9)


def test_scale_kappa0_theta0_is_one_and_does_not_depend_on_width(sim):
    rows = sim[0]
    a = build_lut(rows, width=181, height=64)
    b = build_lut(rows, width=7, height=3)
    np.testing.assert_allclose(a.anchor_amplitude, b.anchor_amplitude, rtol=1e-12)
    # the first texel centre sits half a texel away from kappa = 0, theta = 0, where the rows' slope
    # across kappa moves it (measured: +0.27 % with pchip, -0.1 % with knot-aware)
    assert float(sample_lut(a.lut, 0.0, 0.0)[0]) == pytest.approx(1.0, abs=0.01)
    assert lut_function(rows)([0.0], [0.0])[0, 0, 0] == pytest.approx(1.0, abs=1e-12)


# --------------------------------------------------------------------------- steep, noisy, monotone
def _steep_rows():
    """A profile that switches on between two spheres: the transmitted glow of a thin part."""
    base = np.maximum(np.cos(np.radians(THETA)), 0.0)
    glow = np.exp(-((THETA - 120.0) / 15.0) ** 2)
    return [_row(1.0 / r, base + (0.8 * glow if r <= 30 else 0.0)) for r in PAPER_RADII]


@pytest.mark.parametrize("method", METHODS)
def test_negatives_never_leave_the_builder(method):
    b = build_lut(_steep_rows(), method=method)
    assert b.lut.values.min() >= 0.0 and np.all(np.isfinite(b.lut.values)) and np.all(np.isfinite(b.sigma))
    if method != "pchip":
        assert b.report["clamped_negative_cells"] > 0 and b.report["max_negative_clamped"] > 0
    else:       # monotone across kappa: what is clamped comes from the theta resampling alone
        assert b.report["clamped_negative_cells"] == b.report["clamped_negative_theta_samples"]


def test_steep_profile_pchip_stays_within_the_bracketing_spheres_knot_aware_rings():
    rows = _steep_rows()
    col = int(np.argmin(np.abs(THETA - 120.0)))
    knots = np.array([r.kappa_per_mm for r in rows])
    vals = np.array([r.values[col, 0] for r in rows])
    k = np.linspace(knots[0], knots[-1], 400)
    ring = {}
    for m in ("pchip", "knot-aware", "centripetal"):
        f = lut_function(rows, method=m)
        got = f.raw([THETA[col]], k)[:, 0, 0] * f.amplitude[0]
        seg = np.clip(np.searchsorted(knots, k, side="right") - 1, 0, knots.size - 2)
        lo, hi = np.minimum(vals[seg], vals[seg + 1]), np.maximum(vals[seg], vals[seg + 1])
        ring[m] = max((got - hi).max(), (lo - got).max())
    assert ring["pchip"] <= 1e-12
    assert ring["knot-aware"] > 0.02 and ring["centripetal"] < 0.5 * ring["knot-aware"]


def test_monotone_in_kappa_stays_monotone_with_pchip(sim):
    rows = sim[0]
    vals = np.stack([r.values[:, 0] for r in rows])
    cols = np.all(np.diff(vals, axis=0) > 0, axis=0) | np.all(np.diff(vals, axis=0) < 0, axis=0)
    assert cols.sum() > 100                    # most columns are monotone in kappa
    f = lut_function(rows, method="pchip")
    k = np.linspace(rows[0].kappa_per_mm, rows[-1].kappa_per_mm, 300)
    got = f.raw(THETA[cols], k)[..., 0]
    steps = np.diff(got, axis=0) * np.sign(vals[-1, cols] - vals[0, cols])
    assert steps.min() >= -1e-12


def test_noisy_profiles_sigma_matches_the_scatter_of_rebuilds(sim):
    """Per-cell sigma propagated through the (linear) knot-aware spline equals the Monte Carlo scatter."""
    rows = sim[0]
    rng = np.random.default_rng(3)
    se = [0.02 * r.values[:, 0] + 1e-4 for r in rows]
    noisy_rows = [_row(r.kappa_per_mm, r.values[:, 0], stderr=s) for r, s in zip(rows, se)]
    ref = build_lut(noisy_rows, width=45, height=16)
    amp = ref.anchor_amplitude
    draws = []
    for _ in range(60):
        pert = [_row(r.kappa_per_mm, r.values[:, 0] + rng.normal(0, s), stderr=s) for r, s in zip(rows, se)]
        f = lut_function(pert)
        draws.append(f.raw((np.arange(45) + 0.5) / 45 * 180, ref.lut.kappa_centres_per_mm())[..., 0]
                     * f.amplitude[0] / amp[0])
    scatter = np.std(draws, axis=0)
    sig = ref.sigma[..., 0]
    interior = (ref.lut.kappa_centres_per_mm() > 0.021)[:, None] & (sig > 1e-3)
    ratio = np.median(scatter[interior] / sig[interior])
    assert 0.8 < ratio < 1.25, ratio
    for m in METHODS:
        b = build_lut(pert, method=m, width=45, height=16)
        assert np.all(np.isfinite(b.lut.values)) and b.lut.values.min() >= 0


# --------------------------------------------------------------------------- rows, channels, mask
def test_duplicate_radii_become_one_inverse_variance_row():
    base = np.maximum(np.cos(np.radians(THETA)), 0.0) + 0.05
    a = _row(0.04, base, stderr=np.full(THETA.size, 0.01))
    b = _row(0.04, base + 0.3, stderr=np.full(THETA.size, 0.02))
    c = _row(0.02, base)
    built = build_lut([a, c, b], width=180, height=8, kappa_max_per_mm=0.04)
    assert built.report["notes"][0] == "2 spheres share kappa 0.0400/mm: averaged into one row"
    # two distinct curvatures are too few for the flat limit's trend: the energy anchor, said so
    assert built.report["flat_limit"]["method"] == "energy" and "too few for a trend" in built.report["notes"][1]
    assert built.lut.measured_kappa_per_mm == (0.02, 0.04)
    f = lut_function([a, b, c])
    got = f.raw(THETA, [0.04])[0, :, 0] * f.amplitude[0]
    np.testing.assert_allclose(got, base + 0.3 * (1 / 0.02 ** 2) / (1 / 0.01 ** 2 + 1 / 0.02 ** 2), atol=1e-9)


def test_rgb_rows_keep_their_channels_and_gray_is_their_mean():
    base = np.maximum(np.cos(np.radians(THETA)), 0.0)[:, None] * np.array([1.0, 0.8, 0.5]) + 0.01
    rows = [_row(1.0 / r, base * (1 + 0.01 * r)) for r in PAPER_RADII]
    rgb = build_lut(rows, gray=False)
    assert rgb.lut.extra["channels_meaning"] == "rgb"
    for c in range(3):                  # each channel is its own LUT, 1 at kappa = 0, theta = 0
        alone = build_lut([_row(r.kappa_per_mm, r.values[:, c]) for r in rows]).lut.values[..., 0]
        np.testing.assert_allclose(rgb.lut.values[..., c], alone, atol=1e-6)
    assert rgb.anchor_amplitude[0] > 1.5 * rgb.anchor_amplitude[2]
    gray = build_lut(rows, gray=True)
    assert gray.lut.extra["channels_meaning"] == "gray" and gray.anchor_amplitude.shape == (1,)
    mean_rows = [_row(r.kappa_per_mm, r.values.mean(axis=1)) for r in rows]
    np.testing.assert_allclose(gray.lut.values, build_lut(mean_rows).lut.values, atol=1e-6)


def test_mask_measured_filled_extrapolated():
    rows = [_row(1.0 / r, np.maximum(np.cos(np.radians(THETA)), 0.0) + 0.01, span=(20.0, 160.0)) for r in PAPER_RADII]
    b = build_lut(rows, width=180, height=70)
    k = b.lut.kappa_centres_per_mm()
    theta = np.degrees(b.lut.theta_centres_rad())
    assert np.all(b.mask[k > 1 / 15] == MASK_EXTRAPOLATED) and b.report["extrapolated_rows"] == int((k > 1 / 15).sum())
    assert np.all(b.mask[k < 0.02] == MASK_FILLED)                   # between the flat anchor and r = 50
    inside = (k > 0.021) & (k < 0.066)
    assert np.all(b.mask[np.ix_(inside, (theta > 21) & (theta < 159))] == MASK_MEASURED)
    assert np.all(b.mask[np.ix_(inside, theta < 19)] == MASK_FILLED)
    np.testing.assert_array_equal(b.lut.values[k > 1 / 15], np.repeat(b.lut.values[k > 1 / 15][:1], (k > 1 / 15).sum(), 0))


def test_rows_above_the_most_curved_sphere_carry_the_straight_continuation_as_their_interpolation_term():
    """Above kappa = 1/15 the table holds the 15 mm row; its interpolation term there is how far the line
    through the 20 and 15 mm rows moves on: |P15 - P20| / (1/15 - 1/20) (kappa - 1/15), on the LUT's scale,
    within 1e-6 relative (float32 storage)."""
    base = np.maximum(np.cos(np.radians(THETA)), 0.0) + 0.05
    rows = [_row(1.0 / r, base * (1.0 + 3.0 / r)) for r in PAPER_RADII]
    b = build_lut(rows, width=180, height=70)
    k = b.lut.kappa_centres_per_mm()
    over = k > 1 / 15
    assert over.sum() >= 2
    slope = (base * (1 + 3 / 15) - base * (1 + 3 / 20)) / (1 / 15 - 1 / 20) / b.anchor_amplitude[0]
    want = np.abs(slope[None, :] * (k[over] - 1 / 15)[:, None])
    got = b.sigma_terms["interpolation"][over][..., 0]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


def test_grid_equals_build_and_bad_input_is_a_value_error(sim):
    rows = sim[0]
    b = build_lut(rows, width=33, height=9, method="pchip")
    np.testing.assert_allclose(lut_function(rows, method="pchip").grid(33, 9), b.lut.values, atol=1e-6)
    with pytest.raises(ValueError, match="method"):
        build_lut(rows, method="bezier")
    with pytest.raises(ValueError, match="rows"):
        build_lut([])
    with pytest.raises(ValueError, match="width"):
        build_lut(rows, width=1)
    bad = ProfileRow(0.02, THETA, np.full((THETA.size, 1), np.nan), np.ones((THETA.size, 1)),
                     np.ones(THETA.size, bool), (0.0, 180.0))
    with pytest.raises(ValueError, match="NaN"):
        build_lut([bad])


# --------------------------------------------------------------------------- resolution
def test_reconstruct_is_the_shader_lookup():
    rng = np.random.default_rng(5)
    v = rng.uniform(0, 1, (7, 13, 3))
    rec = reconstruct(v, 40, 30)
    u = (np.arange(40) + 0.5) / 40
    w = (np.arange(30) + 0.5) / 30
    uu, ww = np.meshgrid(u, w)
    np.testing.assert_allclose(rec, sample_uv(v, uu, ww), atol=1e-12)
    np.testing.assert_allclose(bilinear_matrix(13, 40) @ v[0, :, 0], rec[0, :, 0] * 0 + reconstruct(v[:1], 40, 1)[0, :, 0])


def test_choose_size_is_within_the_limit_and_near_the_brute_force_optimum():
    def table(w, h):
        u = (np.arange(w) + 0.5) / w
        v = (np.arange(h) + 0.5) / h
        val = np.exp(-3 * u[None, :]) * (1 + 0.5 * np.sin(2.0 * v[:, None]))
        return np.repeat(val[..., None], 3, axis=2)
    full = (60, 40)
    ref = table(*full)
    limit = 4e-3
    c = choose_size(table, max_error=limit, full_size=full)
    assert c.max_error <= limit
    assert reconstruction_error(table(c.width, c.height), ref) == pytest.approx(c.max_error)
    brute = min(w * h for w in range(2, 61) for h in range(1, 41) if reconstruction_error(table(w, h), ref) <= limit)
    assert c.width * c.height <= 1.15 * brute
    with pytest.raises(ValueError, match="below what float16"):
        choose_size(table, max_error=1e-6, full_size=full, quantize="float16")


def test_max_error_size_meets_its_limit_through_sample_lut(sim):
    rows = sim[0]
    f = lut_function(rows)
    limit = 2.0 * STEP_8BIT
    c = choose_size(lambda w, h: f.grid(w, h), max_error=limit, full_size=(360, 140))
    small = build_lut(rows, width=c.width, height=c.height).lut
    full = Lut(values=f.grid(360, 140))
    theta = full.theta_centres_rad()[None, :]
    kappa = full.kappa_centres_per_mm()[:, None]
    err = np.abs(sample_lut(small, kappa, theta) - full.values).max()
    assert err <= limit + 1e-6                                   # float32 storage
    assert c.width * c.height < 0.25 * 360 * 140
    print("2-step LUT of the simulated wax:", c.describe())


@pytest.mark.parametrize("name", ["core.splines", "calibrate.profiles", "lut.build", "lut.resolution",
                                  "lut.fits", "lut.scene", "lut.export", "lut.shaders"])
def test_docstring_examples(name):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0
