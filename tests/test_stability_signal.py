"""Stability of the calibration on extreme signals (issue 7): clipping, darkness, noise, few or odd spheres.

Each case states what it must give: a number within a tolerance, a named warning, or a clear
UserError; none may give NaN, a crash or a silent wrong number. Sessions are 640 px wide.

Profile error: ``acquire.sim.truth.row_errors``, the relative RMS of each sphere's phi = 0 row over
its measured theta range against the simulator's truth, one global scale. LUT error: the
calibrated 181 x 64 table against the one ``lut.build.build_lut`` makes from the true profiles,
after one global scale (see ``_lut_error``).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from acquire.sim.truth import row_errors
from calibrate.pipeline import CalibrationOptions, CalibrationResult, calibrate_session
from lut.build import MASK_EXTRAPOLATED, ProfileRow, build_lut, lut_function
from app.calibrate_job import build_products
from tests.conftest import load_truth, make_sim_session


# --------------------------------------------------------------------------- helpers
def _scaled_rows(folder: Path, result: CalibrationResult):
    """(sphere id, true row, recovered row * k, stderr * k) over each measured range, one global scale k
    (the scaling of acquire.sim.truth.row_errors, kept here because the stderr is needed too)."""
    truth = load_truth(folder)
    tt = np.array(truth["theta_deg"])
    rows = []
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        true = np.interp(s.profile.theta_deg, tt, t["profile_phi0"]["gray"])
        lo, hi = s.theta_measured_deg
        m = (s.profile.theta_deg >= lo) & (s.profile.theta_deg <= hi)
        rows.append((s.spec.id, true[m], s.profile.corrected[m, 0], s.profile.stderr[m, 0]))
    k = sum(np.dot(t, e) for _, t, e, _ in rows) / sum(np.dot(e, e) for _, _, e, _ in rows)
    return [(sid, t, k * e, k * se) for sid, t, e, se in rows]


def _row_errors(folder: Path, result: CalibrationResult) -> dict[str, float]:
    return row_errors(load_truth(folder), result)


def _assert_finite(result: CalibrationResult) -> None:
    for s in result.spheres:
        assert np.all(np.isfinite(s.profile.corrected)) and np.all(s.profile.corrected >= 0), s.spec.id
        assert np.all(np.isfinite(s.profile.stderr)) and np.all(s.profile.stderr >= 0), s.spec.id
        assert all(math.isfinite(v) for v in s.theta_measured_deg), s.spec.id


def _truth_lut(folder: Path, *, width=181, height=64):
    truth = load_truth(folder)
    th = np.array(truth["theta_deg"])
    rows = [ProfileRow(1.0 / s["radius_mm"], th, np.array(s["profile_phi0"]["gray"])[:, None],
                       np.zeros((th.size, 1)), np.ones(th.size, bool), (0.0, 180.0)) for s in truth["spheres"]]
    return build_lut(rows, width=width, height=height)


def _lut_error(folder: Path, built) -> tuple[float, float, float]:
    """|k calibrated - true| on the LUT scale (1 = kappa 0, theta 0): (RMS over all cells, RMS and
    max over the cells the mask calls measured), after one least-squares scale k over the measured
    cells. The scale takes out the flat anchor's normalisation, which is a convention (truth.json
    has no flat profile) and not a measurement; the filled lit pole (theta < 20 deg) dominates the
    all-cell figure."""
    from lut.build import MASK_MEASURED

    ref = _truth_lut(folder).lut.values.astype(float)
    got = built.lut.values.astype(float)
    m = built.mask == MASK_MEASURED
    assert m.any()
    k = float(np.sum(ref[m] * got[m]) / np.sum(got[m] * got[m]))
    d = np.abs(k * got - ref).max(axis=2)
    return float(np.sqrt(np.mean(d ** 2))), float(np.sqrt(np.mean(d[m] ** 2))), float(d[m].max())


# --------------------------------------------------------------------------- clipping
def test_clipped_lit_side_single_exposure(tmp_path):
    """One 0.7 s exposure: about 10 % of each sphere (its lit side) is clipped.

    Must give: the named warning '% of sphere pixels clipped ... they are left out' per sphere;
    the clipped theta bins not claimed as measured (the range starts above 35 deg instead of
    about 21); the rest of each row within 2.5 % (measured 1.2 / 1.7 %).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=0, exposures=(0.7,))
    res = calibrate_session(folder)
    _assert_finite(res)
    clipped = [w for w in res.warnings if "of sphere pixels clipped" in w and "left out" in w]
    assert len(clipped) == 2, res.warnings
    for s in res.spheres:
        assert s.theta_measured_deg[0] > 35.0, (s.spec.id, s.theta_measured_deg)
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.025, (sid, e)


def test_clipped_lit_side_rescued_by_the_bracket(tmp_path):
    """The same 0.7 s shot with a 0.05 s one beside it: nothing is clipped in every exposure.

    Must give: no clip warning, the lit side measured again (range from below 30 deg), rows
    within 1.5 % (measured 0.65 / 0.98 %).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=1, exposures=(0.05, 0.7))
    res = calibrate_session(folder)
    _assert_finite(res)
    assert not [w for w in res.warnings if "clipped" in w], res.warnings
    for s in res.spheres:
        assert s.theta_measured_deg[0] < 30.0
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.015, (sid, e)


def test_heavily_clipped_sphere_is_a_clear_error_about_clipping(tmp_path):
    """One 3 s exposure: the lit half of the sphere is clipped.

    Must give: a UserError naming the sphere that says it is clipped, or a calibration that
    carries the named '% of sphere pixels clipped' warning; not a message blaming darkness.
    """
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=640, darks=0, exposures=(3.0,))
    try:
        res = calibrate_session(folder)
    except UserError as err:
        assert "sphere r50" in err.what and "clipped" in err.what, err.message()
    else:
        _assert_finite(res)
        assert any("of sphere pixels clipped" in w for w in res.warnings), res.warnings


# --------------------------------------------------------------------------- darkness and noise
def test_near_black_back_side(tmp_path):
    """A 3 ms exposure: the brightest pixel at 0.7 % of the white level, the back side a few DN.

    Must give: the named 'under-exposed' warning for each sphere; rows within 3 % (measured
    1.6 / 2.1 %); no negative or NaN value on the dark back; there the reported standard errors
    cover the actual errors (RMS of error / stderr below 2).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=1, exposures=(0.003,))
    res = calibrate_session(folder)
    _assert_finite(res)
    assert sum("under-exposed" in w for w in res.warnings) == 2, res.warnings
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.03, (sid, e)
    for s in res.spheres:
        back = s.profile.theta_deg > 150
        assert np.all(s.profile.corrected[back, 0] >= 0)
    for sid, t, e, se in _scaled_rows(folder, res):
        z = (e - t) / se
        n = len(t)
        back = np.arange(n) > n * 0.7
        assert np.sqrt(np.mean(z[back] ** 2)) < 2.0, sid


def test_one_shot_session_without_darks(tmp_path):
    """One exposure per sphere, no bracket, no dark frame.

    Must give: rows within 2 % (measured 0.75-1.0 %), no warning, and the LUT against the one built
    from the true profiles within 1 % RMS and 3 % max over its measured cells, 3 % RMS over all
    (measured 0.36 %, 2.4 %, 2.2 %: the filled lit pole dominates the last).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30, 15), width_px=640, darks=0, exposures=(0.25,))
    res = calibrate_session(folder)
    _assert_finite(res)
    assert res.warnings == ()
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.02, (sid, e)
    rms_all, rms, worst = _lut_error(folder, build_products(res).built)
    assert rms < 0.01 and worst < 0.03 and rms_all < 0.03, (rms, worst, rms_all)


def test_strong_read_noise_is_carried_into_the_uncertainty(tmp_path):
    """Read noise 200 DN (100x the default): per-pixel noise comparable to the back side's signal.

    Must give: rows within 3 % (measured 1.1 / 1.6 %), and standard errors that describe the
    actual errors: RMS of (error / stderr) between 0.5 and 2 (measured 1.15 / 1.2).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=1,
                              sensor={"read_noise_dn": 200.0})
    res = calibrate_session(folder)
    _assert_finite(res)
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.03, (sid, e)
    for sid, t, e, se in _scaled_rows(folder, res):
        z = np.sqrt(np.mean(((e - t) / se) ** 2))
        assert 0.5 < z < 2.0, (sid, z)


@pytest.fixture(scope="module")
def read_noise_session(tmp_path_factory):
    return make_sim_session(tmp_path_factory.mktemp("rn") / "s", radii=(50, 30), width_px=1280, darks=1,
                            sensor={"read_noise_dn": 200.0})


@pytest.mark.parametrize("stride", [1, 2])
def test_strong_read_noise_per_channel_uncertainty(read_noise_session, stride):
    """The same in R and B at 1280 px: R and B are resampled at the quad centres, which correlates
    neighbouring quads (not quads a stride apart); their standard errors account for it only where
    it applies. RMS of (error / stderr) within 0.7-1.3 for spheres of 10k pixels or more (measured
    0.74-1.05 with every quad, 1.02-1.12 with every 2nd; widened at stride 2 too it would be
    0.64-0.70 by the factor; without the widening at stride 1, 1.19-1.68), rows within 3 % (measured
    0.8-1.6 %)."""
    res = calibrate_session(read_noise_session, CalibrationOptions(channels="rgb", pixel_stride=stride))
    _assert_finite(res)
    truth = load_truth(read_noise_session)
    tt = np.array(truth["theta_deg"])
    checked = 0
    for ci, ch in ((0, "R"), (2, "B")):
        rows = []
        for s in res.spheres:
            t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
            true = np.interp(s.profile.theta_deg, tt, t["profile_phi0"][ch])
            lo, hi = s.theta_measured_deg
            m = (s.profile.theta_deg >= lo) & (s.profile.theta_deg <= hi)
            rows.append((s, true[m], s.profile.corrected[m, ci], s.profile.stderr[m, ci]))
        k = sum(np.dot(t, e) for _, t, e, _ in rows) / sum(np.dot(e, e) for _, _, e, _ in rows)
        for s, t, e, se in rows:
            err = np.sqrt(np.mean((k * e - t) ** 2) / np.mean(t ** 2))
            assert err < 0.03, (ch, s.spec.id, err)
            if s.pixels_used >= 10_000:
                z = np.sqrt(np.mean(((k * e - t) / (k * se)) ** 2))
                assert 0.7 < z < 1.3, (ch, s.spec.id, stride, z)
                checked += 1
    assert checked >= 2


def test_a_stride_that_leaves_too_few_pixels_is_named(tmp_path):
    """An explicit --pixel-stride on small spheres: below 5000 pixels a sphere's rows and errors rest
    on too little (at 640 px, every 2nd quad of a 30 mm sphere leaves 1.4k and its errors were 40x
    understated): a warning says so."""
    folder = make_sim_session(tmp_path / "s", radii=(30,), width_px=640, darks=0)
    res = calibrate_session(folder, CalibrationOptions(pixel_stride=2))
    assert any("--pixel-stride" in w and "fewer than 5000" in w for w in res.warnings), res.warnings
    assert not any("--pixel-stride" in w for w in calibrate_session(folder).warnings)


def test_noise_that_drowns_the_sphere_is_a_clear_error(tmp_path):
    """Read noise 100 DN on a 20 ms shot: nothing rises above the noise.

    Must give: a UserError naming the sphere ('no sphere found').
    """
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=640, darks=1, exposures=(0.02,),
                              sensor={"read_noise_dn": 100.0})
    with pytest.raises(UserError, match="sphere r50: no sphere found"):
        calibrate_session(folder)


# --------------------------------------------------------------------------- which spheres
def test_single_sphere(tmp_path):
    """One 30 mm sphere: the falloff comes from it alone; the LUT has one measured row and the anchor.

    Must give: its row within 2 % (measured 1.0 %), a finite LUT, every row above 1/30 /mm
    flagged extrapolated (and holding the 1/30 row), one measured kappa.
    """
    folder = make_sim_session(tmp_path / "s", radii=(30,), width_px=640, darks=0)
    res = calibrate_session(folder)
    _assert_finite(res)
    assert _row_errors(folder, res)["r30"] < 0.02
    built = build_products(res).built
    v = built.lut.values
    assert np.all(np.isfinite(v)) and v.min() >= 0
    assert built.lut.measured_kappa_per_mm == pytest.approx((1 / 30,))
    k = built.lut.kappa_centres_per_mm()
    above = k > 1 / 30 + 1e-12
    assert above.any() and np.all(built.mask[above] == MASK_EXTRAPOLATED)
    assert np.all(built.mask[~above] != MASK_EXTRAPOLATED)
    assert np.allclose(v[above], v[above][:1], atol=1e-6)       # held, not extrapolated freely


def _session_with_duplicate_radius(folder: Path) -> Path:
    """Spheres r30 and r30b, both 30 mm (plan_session refuses equal radii; the file format allows them)."""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    write_session(plan_session(folder, radii_mm=(30, 25, 15), darks=0))
    p = folder / "session.toml"
    p.write_text(p.read_text().replace('"r25"', '"r30b"').replace("raw/r25_", "raw/r30b_")
                 .replace("radius_mm = 25.0", "radius_mm = 30.0"))
    s = read_session(folder)
    assert [(x.id, x.radius_mm) for x in s.spheres] == [("r30", 30.0), ("r30b", 30.0), ("r15", 15.0)]
    assert run_capture(make_sim_rig(s, SimConfig(width_px=640, seed=3)), s).status == "complete"
    return folder


def test_two_spheres_of_the_same_radius(tmp_path):
    """Duplicate knots in the curvature interpolation: two 30 mm spheres.

    Must give: both rows within 2 % of the truth; one knot per curvature in the LUT (the two rows
    averaged, the named note '2 spheres share kappa' in the build report); the merged row lies
    between the two (inverse-variance mean); a finite LUT within 1 % RMS (3 % max) of the true
    one over its measured cells, 3 % RMS over all (measured 0.23 %, 1.5 %, 1.8 %).
    """
    folder = _session_with_duplicate_radius(tmp_path / "s")
    res = calibrate_session(folder)
    _assert_finite(res)
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.02, (sid, e)
    prod = build_products(res)
    built = prod.built
    assert any("2 spheres share kappa 0.0333" in n for n in built.report["notes"]), built.report
    assert built.lut.measured_kappa_per_mm == pytest.approx((1 / 30, 1 / 15))
    assert np.all(np.isfinite(built.lut.values))
    pair = [r for r in prod.rows if abs(r.kappa_per_mm - 1 / 30) < 1e-12]
    assert len(pair) == 2
    lo = np.minimum(pair[0].values, pair[1].values)[:, 0]
    hi = np.maximum(pair[0].values, pair[1].values)[:, 0]
    f = lut_function(prod.rows)
    merged = next(r for r in f.rows if abs(r.kappa_per_mm - 1 / 30) < 1e-12).values[:, 0]
    assert np.all((merged >= lo - 1e-9) & (merged <= hi + 1e-9))
    rms_all, rms, worst = _lut_error(folder, built)
    assert rms < 0.01 and worst < 0.03 and rms_all < 0.03, (rms, worst, rms_all)


def test_radii_outside_15_to_50_mm(tmp_path):
    """Spheres of 60 and 10 mm beside a 30 mm one (kappa 0.0167 and 0.1 /mm; the LUT ends at 0.07).

    Must give: every row within 2.5 % (measured 0.6-1.0 %); a finite LUT with no row flagged
    extrapolated (the 10 mm sphere bounds the domain from above), within 1 % RMS (5 % max: the
    10 mm sphere has 560 pixels) of the true LUT over its measured cells, 3 % RMS over all
    (measured 0.34 %, 3.4 %, 2.4 %).
    """
    folder = make_sim_session(tmp_path / "s", radii=(60, 30, 10), width_px=640, darks=0)
    res = calibrate_session(folder)
    _assert_finite(res)
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.025, (sid, e)
    built = build_products(res).built
    assert np.all(np.isfinite(built.lut.values)) and built.lut.values.min() >= 0
    assert built.report["extrapolated_rows"] == 0
    assert not np.any(built.mask == MASK_EXTRAPOLATED)
    assert built.lut.measured_kappa_per_mm == pytest.approx((1 / 60, 1 / 30, 1 / 10))
    rms_all, rms, worst = _lut_error(folder, built)
    assert rms < 0.01 and worst < 0.05 and rms_all < 0.03, (rms, worst, rms_all)
