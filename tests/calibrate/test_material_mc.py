"""The material fit with the Monte Carlo forward model (calibrate.material, forward "mc") on Monte Carlo truth.

Truth: the medium's Monte Carlo rows, made independently of what the fit reads -- the fit sees the
committed rig tables' phi = 0 rows of the 15-50 mm spheres (acquire/sim/mc_tables, their own seeds); the
rows it predicts are checked against tests/data/mc_small_rows.npz (3, 5, 8, 10 mm, 1.2M photons a run,
other seeds; tools/make_mc_truth_rows.py); the forward model is the surrogate (core/mc_surrogate, a grid of
yet other runs, interpolated). What is shared is the physics (a homogeneous medium with a Henyey-Greenstein
phase in a smooth dielectric sphere), not a run or an approximation: this shows that the fit recovers a
medium and predicts its small spheres, not that a real material is homogeneous (the fit's chi^2 and its
per-row residuals say that, tests/calibrate/test_material.py).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from calibrate.material import fit_material

SMALL_ROWS = Path(__file__).resolve().parents[1] / "data" / "mc_small_rows.npz"
FIT_RADII = (15, 20, 25, 30, 35, 40, 45, 50)
MEDIA = ("wax", "wax_forward", "skin1")


def _table_rows(medium: str, radii):
    from acquire.sim.mctable import truth_rows
    return truth_rows(medium, radii)


def _small_truth(medium: str, radius: float):
    from core.mcsurrogate import read
    _, arrays = read(SMALL_ROWS, format="cdrf-mc-rows/1")
    v = np.stack([arrays[f"{medium}_r{radius:g}_c{c}_phi0"] for c in range(3)], axis=1)
    se = np.stack([arrays[f"{medium}_r{radius:g}_c{c}_phi0_se"] for c in range(3)], axis=1)
    return v, se


def rel_rms(pred, truth, *, floor: float = 0.01) -> np.ndarray:
    """Per channel sqrt(mean((p - t)^2) / mean(t^2)) over the bins >= ``floor`` of the channel's maximum."""
    sel = truth >= floor * truth.max(axis=0)
    return np.array([math.sqrt(np.mean((pred[:, c] - truth[:, c])[sel[:, c]] ** 2) / np.mean(truth[sel[:, c], c] ** 2))
                     for c in range(truth.shape[1])])


@pytest.fixture(scope="module")
def fits():
    out = {}
    for m in MEDIA:
        header, rows = _table_rows(m, FIT_RADII)
        out[m] = header, rows, fit_material(rows, forward="mc", g=header["g"], eta=header["eta"])
    return out


def _truth_parameters(header):
    s, a = np.array(header["sigma_s_prime_per_mm"]), np.array(header["sigma_a_per_mm"])
    return 1.0 / np.sqrt(3.0 * a * (s + a)), 1.0 / (s + a)


def _z(f, header):
    ld, mfp = _truth_parameters(header)
    z = np.concatenate([(np.array(f.diffusion_length_mm) - ld) / np.array(f.diffusion_length_stderr),
                        (np.array(f.transport_mfp_mm) - mfp) / np.array(f.transport_mfp_stderr)])
    rel = np.concatenate([np.array(f.diffusion_length_mm) / ld - 1, np.array(f.transport_mfp_mm) / mfp - 1])
    return np.abs(z), np.abs(rel)


def test_fitted_media_within_their_stated_uncertainty(fits):
    """Issue 17: the fitted parameters within their stated uncertainty of the simulated ones in >= 90 % of
    cases (two standard uncertainties): 17 of the 18 (94 %). wax and skin1: all 12 (diffusion length and
    transport mfp per channel) within 2 sigma (measured max |z| 0.76 / 1.40) and 5 % (measured 0.7 / 2.6 %).
    wax_forward (g 0.8): 5 of 6 within 2 sigma, all within 3 (its blue mfp 1.3 % low, 2.28 sigma) and 3 %
    (measured 1.7 %). With the surrogates at 100k / 200k photons a node it was 15 of 18 (wax_forward's mfp
    3 % low in every channel, 2.2-2.8 sigma; skin1's blue mfp 16 % off): their nodes' noise."""
    z_all = []
    for m in ("wax", "skin1"):
        header, _, f = fits[m]
        z, rel = _z(f, header)
        z_all += list(z)
        assert f.forward == "mc" and f.inside_model and abs(f.g - header["g"]) < 1e-9
        assert np.all(np.isfinite(z)) and np.all(z <= 2.0) and np.all(rel < 0.05), (m, np.round(z, 2), np.round(rel, 3))
    header, _, f = fits["wax_forward"]
    z, rel = _z(f, header)
    z_all += list(z)
    assert f.inside_model and np.sum(z <= 2.0) >= 5 and np.all(z <= 3.0) and np.all(rel < 0.03), (np.round(z, 2), rel)
    assert np.mean(np.array(z_all) <= 2.0) >= 0.9, np.round(z_all, 2)


# issue 17's targets at radii outside the measured set: 3, 5, 8, 10 mm -> 5, 4, 3, 3 % relative RMS
TARGETS = {3.0: 0.05, 5.0: 0.04, 8.0: 0.03, 10.0: 0.03}


def _assert_small_rows(f, medium: str) -> None:
    """The fit's rows at 3-10 mm within TARGETS (worst channel) and within 2 of their stated sigma (sigma_fit,
    sigma_model and the truth's SE) in >= 90 % of the strong bins (truth >= 5 % of the channel's maximum)."""
    theta = (np.arange(45) + 0.5) * 4.0
    for r, target in TARGETS.items():
        truth, se = _small_truth(medium, r)
        pred, s_fit, s_model = f.row_uncertainty(r, theta)
        err = rel_rms(pred, truth)
        assert np.all(err <= target), (r, np.round(err, 4))
        sig = np.sqrt(s_fit ** 2 + s_model ** 2 + se ** 2)
        strong = truth >= 0.05 * truth.max(axis=0)
        assert np.mean((np.abs(pred - truth) / sig)[strong] <= 2.0) >= 0.9, r


@pytest.mark.parametrize("medium", MEDIA)
def test_rows_below_the_spheres_against_monte_carlo_truth(fits, medium):
    """The fitted medium's own rows (one global scale, fitted on 15-50 mm) at 3-10 mm against independent
    Monte Carlo truth, worst channel, bins >= 1 % of the channel's maximum, within issue 17's target.
    Measured: wax 3.0 / 1.1 / 1.1 / 1.4 %, wax_forward 2.8 / 1.6 / 1.3 / 1.5 %, skin1 2.6 / 1.2 / 0.7 / 0.6 %
    (the truth's own noise 0.4-1.1 %, 2.5 % for the wax at 3 mm). With the surrogates at 100k / 200k photons a
    node and the truth at 300k, skin1 missed 3 mm (8.2 %) and wax_forward 10 mm (3.7 %). And the truth lies
    within 2 of the row's stated sigma (sigma_fit, sigma_model and the truth's SE) in >= 90 % of the strong bins
    (measured 94-100 %; 89-100 % before)."""
    _, _, f = fits[medium]
    _assert_small_rows(f, medium)


@pytest.mark.parametrize("medium", ["wax", "wax_forward"])
def test_a_g_the_rows_cannot_tell_apart_is_carried_not_guessed(medium):
    """g not given (eta given): the 15-50 mm rows do not tell g 0.5 from g 0.8 apart. On the g = 0.8 wax's truth
    rows the lower reduced chi^2 is the wrong g's (1.30 against 1.45) and taken alone it predicts the 3 mm row
    8.2 % off; on the wax the wrong g would be 8.1 % off. Both candidates are kept
    (calibrate.material.CANDIDATES_TOLD_APART): the rows beyond the spheres are their mean, within issue 17's
    targets (measured wax 4.6 / 2.0 / 1.5 / 1.6 %, g 0.8 wax 4.4 / 1.8 / 1.2 / 1.4 % at 3 / 5 / 8 / 10 mm), their
    sigma covers the truth in >= 90 % of the strong bins (measured 98-100 %), and the parameters' stated
    uncertainty holds the other candidate's too: all 6 within 2 sigma of the simulated ones."""
    header, rows = _table_rows(medium, FIT_RADII)
    f = fit_material(rows, forward="mc", eta=header["eta"])
    assert {f.g} | {e.g for e in f.equivalent} == {0.5, 0.8}, f.alternatives
    summary = f.to_summary()
    assert [e["g"] for e in summary["equivalent"]] == [e.g for e in f.equivalent] and "do not tell" in f.describe()
    z, _ = _z(f, header)
    assert np.all(z <= 2.0), np.round(z, 2)
    _assert_small_rows(f, medium)
