"""calibrate against physics it does not assume: sessions rendered from the committed Monte Carlo
tables (core/mc.py, checked against adding-doubling in tests/acquire/test_mc.py) of the wax, the g = 0.8
wax and skin1, 640 px, the 8 radii 15-50 mm, as bench/bench_mc_accuracy.py makes them.

These tests hold issue 13's accuracy targets (one light: worst row <= 4 %, interpolated rows <= 5 %, flat-limit
rows <= 3 % on every medium; a 5-angle sweep: worst row <= 1.5 %, interpolated and flat-limit rows <= 2 %), the
flat limit from the rows' trend, the consensus outline of a light sweep, and a budget whose 2 sigma covers the
error on 90 % of the strong cells (the truth's own Monte Carlo SE counted). The one target not reached, the
sphere centre within 0.3 mm on skin1 (its 25 mm sphere 0.42 mm with one light, 0.57 mm with a sweep; the waxes
0.21-0.29 mm), is printed by bench_mc_accuracy and not asserted as if it were; the light sweep's consensus is
held to 0.3 mm on the wax.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from acquire.engine import run_capture
from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, make_sim_rig
from calibrate.pipeline import calibrate_session
from lut.build import ProfileRow, lut_function
from app.calibrate_job import build_products, flat_shape_of, profile_rows

RADII_MM = (50, 45, 40, 35, 30, 25, 20, 15)


def _mc_session(folder, radii, light_angles=None, medium="wax", exposures_s=(0.25,)):
    s = plan_session(folder, radii_mm=radii, darks=1, light_angles_deg=light_angles, exposures_s=exposures_s)
    write_session(s)
    s = read_session(folder)
    rig = make_sim_rig(s, SimConfig(width_px=640, seed=2031, physics="mc", mc_medium=medium))
    assert run_capture(rig, s).status == "complete"
    return folder, json.loads((folder / "truth.json").read_text())


def _rel_rms(got, true):
    m = true >= 0.05 * true.max()
    return float(np.sqrt(np.mean((got[m] - true[m]) ** 2) / np.mean(true[m] ** 2)))


def _truth_lut(truth):
    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    rows = []
    for sp in list(truth["spheres"]) + list(truth["rows"]):
        v = np.asarray(sp["profile_phi0"]["gray"], dtype=np.float64)[:, None]
        rows.append(ProfileRow(1.0 / sp["radius_mm"], tt, v, np.zeros_like(v), np.ones(tt.size, bool), (0.0, 180.0)))
    return lut_function(rows)


SWEEP_DEG = (30.0, 60.0, 90.0, 120.0, 150.0)
_CALIBRATED: dict = {}
_FOLDERS: dict = {}


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """(medium, "single" | "sweep") -> (truth, calibration result), each session made and calibrated once
    (skin1's sweep at 0.25 + 1 s, as bench_mc_accuracy: at 0.25 s alone its 150-deg crescents are dark)."""
    def get(medium, setup):
        if (medium, setup) not in _CALIBRATED:
            folder = tmp_path_factory.mktemp(f"mc_{medium}_{setup}") / "s"
            exposures = (0.25, 1.0) if (medium, setup) == ("skin1", "sweep") else (0.25,)
            folder, truth = _mc_session(folder, RADII_MM, light_angles=SWEEP_DEG if setup == "sweep" else None,
                                        medium=medium, exposures_s=exposures)
            _CALIBRATED[(medium, setup)] = (truth, calibrate_session(folder))
            _FOLDERS[(medium, setup)] = folder
        return _CALIBRATED[(medium, setup)]
    return get


@pytest.fixture(scope="module")
def single(calibrated):
    return calibrated("wax", "single")


def _global_scale(truth, result):
    tt = np.asarray(truth["theta_deg"])
    num = den = 0.0
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        true = np.interp(s.profile.theta_deg, tt, t["profile_phi0"]["gray"])
        m = true >= 0.05 * true.max()
        num += float(np.dot(true[m], s.profile.corrected[m, 0]))
        den += float(np.dot(s.profile.corrected[m, 0], s.profile.corrected[m, 0]))
    return num / den


def test_the_flat_limit_follows_the_rows_trend_on_monte_carlo_wax(single):
    """The 60 and 500 mm rows (no sphere photographed there) read from the LUT against the MC truth:
    with the trend 1.76 / 2.94 % (held at 3.5 %); the flattest sphere's energy, this project's old
    anchor, puts the 500 mm row 12.5 % off (held above 9 %: the test fails if it comes back)."""
    truth, result = single
    tt = np.asarray(truth["theta_deg"])
    k = _global_scale(truth, result)
    errs = {}
    for limit in ("trend", "energy"):
        f = lut_function(profile_rows(result), flat_limit=limit, anchor_eta=result.falloff.params.get("eta"))
        amp = float(f.amplitude[0])
        errs[limit] = {row["radius_mm"]: _rel_rms(f.raw(tt, [1.0 / row["radius_mm"]])[0, :, 0] * amp * k,
                                                  np.asarray(row["profile_phi0"]["gray"]))
                       for row in truth["rows"] if row["radius_mm"] in (60.0, 500.0)}
    assert max(errs["trend"].values()) < 0.035, errs
    assert errs["energy"][500.0] > 0.09, errs
    built = build_products(result).built
    assert built.report["flat_limit"]["method"] == "trend"


def _truth_se_lut(truth, built):
    """The truth LUT and its own Monte Carlo standard error on the LUT's cells: the 13 truth rows, each with
    the table's relative SE of the channel mean (tools/make_mc_tables.py), through the same builder."""
    from acquire.sim.mctable import radius_key, read_tables, table_path
    from lut.build import build_lut

    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    _, arrays = read_tables(table_path(truth["medium"]))
    rows = []
    for sp in list(truth["spheres"]) + list(truth["rows"]):
        v = np.asarray(sp["profile_phi0"]["gray"], dtype=np.float64)
        key = radius_key(sp["radius_mm"])
        mean = np.mean([arrays[f"{key}_c{c}_phi0"] for c in range(3)], axis=0)
        se = np.sqrt(np.sum([arrays[f"{key}_c{c}_phi0_se"] ** 2 for c in range(3)], axis=0)) / 3
        tb = (np.arange(mean.size) + 0.5) * 180.0 / mean.size
        rows.append(ProfileRow(1.0 / sp["radius_mm"], tt, v[:, None],
                               (np.interp(tt, tb, se / np.maximum(mean, 1e-300)) * v)[:, None],
                               np.ones(tt.size, bool), (0.0, 180.0)))
    h, w = built.lut.values.shape[:2]
    b = build_lut(rows, width=w, height=h)
    return b.lut.values[..., 0].astype(np.float64), b.sigma_terms["pixel"][..., 0].astype(np.float64)


def _coverage(truth, built):
    """(share of strong cells within 2 sqrt(sigma^2 + SE_truth^2), the same with the pixel term alone,
    the median sigma / value over the strong cells)."""
    ref, se = _truth_se_lut(truth, built)
    got = built.lut.values[..., 0].astype(np.float64)
    strong = ref >= 0.05 * ref.max(axis=1, keepdims=True)
    k = float(np.sum(ref[strong] * got[strong]) / np.sum(got[strong] ** 2))

    def cover(sigma):
        return float(np.mean(np.abs(k * got[strong] - ref[strong])
                             <= 2.0 * np.sqrt((k * sigma[strong]) ** 2 + se[strong] ** 2)))

    median = float(np.median((built.sigma[..., 0] / np.maximum(built.lut.values[..., 0], 1e-12))[strong]))
    return (cover(built.sigma[..., 0].astype(np.float64)),
            cover(built.sigma_terms["pixel"][..., 0].astype(np.float64)), median)


def test_the_budget_covers_the_error_on_monte_carlo_wax(single):
    """Strong cells (truth >= 5 % of its row's maximum) where |LUT - truth| <= 2 sqrt(sigma^2 + SE_truth^2),
    the truth's own Monte Carlo SE included: 94.7 % with the whole budget (the issue's 90 %, held at 90 %),
    29.0 % with the pixel term alone (held below 40 %: the model terms do the work; the budget before them,
    29.6 %). The median sigma / value over the strong cells is 4.2 % (0.44 % before the model terms of
    docs/METHOD.md): held below 6 %, so the coverage is not bought by a sigma that says nothing. On the
    simulator's first, bin-by-bin rendering (mc_smoothing "bin") it was 90.9 % at 4.4 %; on the smoother
    field (closer to a 10x-photon run) 89.3 % at 3.8 %, until a filled bin carried its measured
    neighbours' view terms and the row trend was pooled over the rows its slope rests on."""
    truth, result = single
    total, pixel, median = _coverage(truth, build_products(result).built)
    assert total >= 0.90 and pixel < 0.40, (total, pixel)
    assert median < 0.06, median


@pytest.mark.parametrize("medium, floor, median_max", [("wax_forward", 0.90, 0.07), ("skin1", 0.90, 0.09)])
def test_the_budget_covers_the_error_on_the_other_monte_carlo_media(calibrated, medium, floor, median_max):
    """The same settings on the two other media with tables, one light at 90 deg (bench/bench_mc_accuracy.py):
    forward-scattering wax (g = 0.8) 96.4 % within 2 sigma at a median sigma of 5.2 % (held: 90 %, 7 %),
    skin1 96.7 % at 7.7 % (held: 90 %, 9 %; the lit pole's fill from the fitted medium carries the line's
    disagreement, 7.0 % with the line alone); before a filled bin carried its measured neighbours' view terms
    and the row trend was pooled, 88.0 % and 89.6 %. About 4 s each."""
    truth, result = calibrated(medium, "single")
    total, _, median = _coverage(truth, build_products(result).built)
    assert total >= floor and median < median_max, (total, median)


def _accuracy(truth, result) -> tuple[float, dict]:
    """(worst measured row, {18, 27, 60, 500 mm: the LUT's row}) relative RMS where the truth is >= 5 % of the
    row's maximum, after the one global scale of the measured rows: bench/bench_mc_accuracy.py's figures (the
    truth of the rows no sphere photographs from its independent 1.2M-photon runs, tests/data/mc_extra_rows.npz)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    from acquire.sim.truth import row_errors
    from bench_mc_accuracy import truth_row
    from lut.build import anchor_eta_from

    tt = np.asarray(truth["theta_deg"])
    k = _global_scale(truth, result)
    f = lut_function(profile_rows(result), anchor_eta=anchor_eta_from(dict(result.falloff.params)),
                     flat_shape=flat_shape_of(result))
    amp = float(np.ravel(f.amplitude)[0])
    extra = {row["radius_mm"]: _rel_rms(f.raw(tt, [1.0 / row["radius_mm"]])[0, :, 0] * amp * k,
                                        truth_row(truth, row["radius_mm"])[0]) for row in truth["rows"]
             if row["radius_mm"] in (18.0, 27.0, 60.0, 500.0)}
    return max(row_errors(truth, result, region="significant").values()), extra


@pytest.mark.parametrize("medium", ["wax", "wax_forward", "skin1"])
def test_one_light_meets_the_accuracy_targets_on_every_medium(calibrated, medium):
    """Issue 13's targets with one light at 90 deg, the same settings for every medium: worst measured row
    <= 4 %, interpolated rows (18, 27 mm) <= 5 %, flat-limit rows (60, 500 mm) <= 3 %. Measured (worst row;
    18 / 27; 60 / 500 mm, against independent 1.2M-photon truth): wax 2.4; 2.5 / 1.1; 1.0 / 1.5 %; g = 0.8 wax 3.4;
    2.8 / 1.5; 1.9 / 1.2 %; skin1 2.4; 2.2 / 1.5; 2.2 / 2.3 % (against the rig tables' own rows the g = 0.8 wax's
    60 mm row read 2.5 %). Before the simulator's field was smoothed with pooled weights and the lit pole
    filled from the fitted medium and the line through pole_fit_bins, skin1's worst row was 5.4 % and the g =
    0.8 wax's 60 mm row 4.1 %."""
    truth, result = calibrated(medium, "single")
    worst, extra = _accuracy(truth, result)
    assert result.flat_shape is None             # the medium's lit pole is an extrapolation: Ft cos(theta) stays
    assert worst <= 0.04, worst
    assert max(extra[18.0], extra[27.0]) <= 0.05, extra
    assert max(extra[60.0], extra[500.0]) <= 0.03, extra
    if medium != "wax":                      # the medium explains these rows: the pole comes from it
        assert result.pole_fill["fill"] == "material", result.pole_fill


@pytest.mark.parametrize("medium", ["wax", "wax_forward", "skin1"])
def test_a_sweep_meets_the_row_target_on_every_medium(calibrated, medium):
    """With a 5-angle sweep (30-150 deg) the worst measured row within issue 13's 1.5 %: measured wax 1.2, g =
    0.8 wax 1.3, skin1 0.9 % (2.1 / 2.8 / 4.1 % when the simulator's field read 4-17 % low at the poles, the
    cell-weighted smoothing), and the interpolated rows (18, 27 mm) within its 2 %: measured wax 0.9 / 0.7, g = 0.8
    wax 1.4 / 1.0, skin1 0.8 / 0.7 % against independent 1.2M-photon truth (tests/data/mc_extra_rows.npz; the
    g = 0.8 wax's 18 mm row read 2.2 % against the rig table's own row, whose noise is 1.2 %), and the flat-limit
    rows (60, 500 mm) within its 2 %: measured wax 0.7 / 1.1, g = 0.8 wax 1.6 / 1.1, skin1 0.9 / 0.6 %, the flat
    limit's theta shape from the fitted medium (calibrate.steps.material_flat_shape: every sphere's lit pole was
    photographed); with the slab's Ft cos(theta) the waxes' 500 mm rows read 2.46 / 2.40 %. The budget covers the
    error on 98-100 % of the strong cells (held at 90 %; 94-99 % with Ft cos(theta), whose shape error it left out)."""
    truth, result = calibrated(medium, "sweep")
    worst, extra = _accuracy(truth, result)
    assert worst <= 0.015, worst
    assert max(extra[18.0], extra[27.0]) <= 0.02, extra
    assert result.flat_shape is not None and result.flat_shape["source"] == "material"
    assert max(extra[60.0], extra[500.0]) <= 0.02, extra
    total, _, _ = _coverage(truth, build_products(result).built)
    assert total >= 0.90, total


def test_a_light_sweep_shares_one_outline_per_pose(calibrated):
    """With 5 light angles each group used to fit its own outline and the first was reported: the 15 mm
    sphere lit from 30 deg was 3.6 mm off. The pose's consensus on the wax sweep's 8 spheres: at most 0.28 mm
    (0.15 mm with the limb model's fixed lit profile; held at the issue's 0.3 mm), beta within 0.004 deg (held
    at 0.05)."""
    truth, result = calibrated("wax", "sweep")
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        assert np.linalg.norm(np.asarray(s.fit.centre_mm) - np.asarray(t["centre_mm"])) < 0.3, s.spec.id
        assert abs(np.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.05, s.spec.id


def test_the_lit_pole_from_the_medium_is_marked_and_survives_the_calib_folder(calibrated, tmp_path):
    """skin1 with one light: the lit pole's gap of every sphere comes from the fitted medium (summary.json
    ``pole_fill``); profiles.csv says ``material`` for those bins, ``lut build`` reads them back as such, and
    the LUT's mask marks the cells they feed 4 ("from the fitted material", lut_mask.png 192), with their
    uncertainty in the budget's ``by_mask.material``."""
    from app.calibrate_job import write_products
    from lut.build import MASK_EXTRAPOLATED, MASK_MATERIAL, build_lut
    from lut.calibration import read_calibration

    truth, result = calibrated("skin1", "single")
    assert result.pole_fill["fill"] == "material"
    assert result.pole_fill["spheres"] == sorted(s.spec.id for s in result.spheres)
    products = build_products(result)
    out = tmp_path / "calib"
    write_products(result, products, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pole_fill"]["fill"] == "material" and summary["options"]["pole_fill"] == "material"
    states = {line.split(",")[7] for line in (out / "profiles.csv").read_text().splitlines()[1:]}
    assert states == {"measured", "filled", "material"}
    cal = read_calibration(out)
    for row, s in zip(sorted(cal.rows, key=lambda r: r.kappa_per_mm),
                      sorted(result.spheres, key=lambda s: 1.0 / s.spec.radius_mm)):
        np.testing.assert_array_equal(row.material, s.profile.material)
        assert row.material[:int(np.argmax(s.profile.measured))].all() and not row.material[s.profile.measured].any()
    mask = build_lut(cal.rows).mask
    assert (mask == MASK_MATERIAL).any() and np.array_equal(mask == MASK_MATERIAL, products.built.mask == MASK_MATERIAL)
    lit = (np.arange(mask.shape[1]) + 0.5) / mask.shape[1] * 180.0 < 15.0
    spheres = ~np.any(mask == MASK_EXTRAPOLATED, axis=1)           # above the 15 mm sphere: its row, held
    assert np.all(products.built.mask[np.ix_(spheres, lit)] == MASK_MATERIAL)
    assert products.built.report["uncertainty"]["by_mask"]["material"]["cells"] > 0


def test_the_material_through_calibrate_with_a_sweep_meets_issue_17(calibrated):
    """Issue 17 through the whole pipeline: the g = 0.8 wax's sweep session calibrated with --channels rgb, the
    medium fitted as calibrate --material does (app.calibrate_job.fit_rows_material: eta the surrogate's nearest
    the Fresnel view fit's, g from the rows), one global scale to the truth's units from the 15-50 mm rows (the rig tables'). Its
    rows at 3, 5, 8, 10 mm against independent Monte Carlo truth (tests/data/mc_small_rows.npz) within issue
    17's 5 / 4 / 3 / 3 %: measured 3.9 / 1.9 / 1.5 / 1.9 % (bench/bench_material_mc.py --pipeline; wax 4.9 / 2.1
    / 1.5 / 1.6, skin1 3.1 / 2.5 / 2.1 / 2.1 %). The rows do not tell g 0.5 from 0.8 here (reduced chi^2 0.98
    and 0.99), and the lower one is the wrong g: taken alone its 3 mm row read 7.1 % off; both candidates are
    kept (calibrate.material.CANDIDATES_TOLD_APART), their mean is the row and their spread is in its sigma,
    which covers the truth in >= 90 % of the strong bins (measured 100 %). With one light the same fit reads
    4.5-8.7 % at 3 mm and 2.5-4.6 % at 8-10 mm (the one-light rows' lit-side shape; its sigma covers 88-100 %)."""
    from acquire.sim.mctable import truth_rows
    from app.calibrate_job import fit_rows_material, profile_rows
    from calibrate.options import CalibrationOptions
    from core.mcsurrogate import read
    from pathlib import Path

    truth, _ = calibrated("wax_forward", "sweep")
    result = calibrate_session(_FOLDERS[("wax_forward", "sweep")], options=CalibrationOptions(channels="rgb"))
    rows = [r for r in profile_rows(result) if r.kappa_per_mm > 0]
    fit = fit_rows_material(rows, dict(result.falloff.params))
    assert {fit.g} | {f.g for f in fit.equivalent} == {0.5, 0.8}, (fit.g, fit.alternatives)
    _, table = truth_rows("wax_forward", [1.0 / r.kappa_per_mm for r in rows])   # per unit irradiance
    num = den = 0.0
    for r, t in zip(rows, table):
        tv = np.stack([np.interp(r.theta_deg, t.theta_deg, t.values[:, c]) for c in range(3)], axis=1)
        num += float(np.sum(tv[r.measured] * r.values[r.measured]))
        den += float(np.sum(r.values[r.measured] ** 2))
    _, small = read(Path(__file__).resolve().parents[1] / "data" / "mc_small_rows.npz", format="cdrf-mc-rows/1")
    theta = (np.arange(45) + 0.5) * 4.0
    for radius, target in {3.0: 0.05, 5.0: 0.04, 8.0: 0.03, 10.0: 0.03}.items():
        tv = np.stack([small[f"wax_forward_r{radius:g}_c{c}_phi0"] for c in range(3)], axis=1)
        tse = np.stack([small[f"wax_forward_r{radius:g}_c{c}_phi0_se"] for c in range(3)], axis=1)
        pred, s_fit, s_model = (a * num / den for a in fit.row_uncertainty(radius, theta))
        sel = tv >= 0.01 * tv.max(axis=0)
        err = max(float(np.sqrt(np.mean((pred[:, c] - tv[:, c])[sel[:, c]] ** 2) / np.mean(tv[sel[:, c], c] ** 2)))
                  for c in range(3))
        assert err <= target, (radius, err)
        strong = tv >= 0.05 * tv.max(axis=0)
        sig = np.sqrt(s_fit ** 2 + s_model ** 2 + tse ** 2)
        assert np.mean((np.abs(pred - tv) / sig)[strong] <= 2.0) >= 0.9, radius


def test_the_flat_shape_survives_the_calib_folder(calibrated, tmp_path):
    """The wax sweep's flat limit shape from the fitted medium is in summary.json (``flat_shape``), ``lut build``
    on the calib folder rebuilds the same LUT from it (values to float32, the flat-limit term alike), and a
    summary.json whose flat_shape is not a shape is refused in one line naming the file and the key."""
    from app.calibrate_job import write_products
    from core.errors import UserError
    from lut.calibration import read_calibration
    from lut.rebuild import rebuild_from_calibration

    _, result = calibrated("wax", "sweep")
    products = build_products(result)
    out = tmp_path / "calib"
    write_products(result, products, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flat_shape"]["source"] == "material" and summary["lut"]["flat_limit"]["shape"] == "given"
    size = products.built.lut.values.shape[1::-1]
    again = rebuild_from_calibration(out, tmp_path / "lut", size=size).built
    # the calib folder stores the rows to the digits profiles.csv keeps: the same LUT to 1e-5 of its scale (1
    # at kappa = 0, theta = 0), where dropping flat_shape moves the cells near kappa = 0 by over 1e-2
    assert float(np.max(np.abs(again.lut.values - products.built.lut.values))) < 1e-5
    assert float(np.max(np.abs(again.sigma_terms["flat_limit"] - products.built.sigma_terms["flat_limit"]))) < 1e-5
    plain = dict(summary)
    del plain["flat_shape"]
    (out / "summary.json").write_text(json.dumps(plain))
    without = rebuild_from_calibration(out, tmp_path / "lut0", size=size).built
    assert float(np.max(np.abs(without.lut.values[0] - products.built.lut.values[0]))) > 1e-2
    summary["flat_shape"]["shape"][0] = 0.5
    (out / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(UserError) as exc:
        read_calibration(out)
    assert "summary.json" in str(exc.value.where) and "flat_shape" in exc.value.message() \
        and "\n" not in exc.value.message()
