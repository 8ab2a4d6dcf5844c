"""calibrate against physics it does not assume: sessions rendered from the committed Monte Carlo wax
tables (core/mc.py, checked against adding-doubling in tests/acquire/test_mc.py).

The full figures, every medium and both rigs, are bench/bench_mc_accuracy.py's; these tests hold the
parts this version fixed against that truth, at the figures measured (issue 13): the flat limit from
the rows' trend, the consensus outline of a light sweep, and a budget whose 2 sigma covers the error
on 90 % of the strong cells (the truth's own Monte Carlo SE counted). The issue's targets that are not
reached yet (rows within 4 % / 1.5 %) are not asserted as if they were.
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
from app.calibrate_job import build_products, profile_rows

RADII_MM = (50, 45, 40, 35, 30, 25, 20, 15)


def _mc_session(folder, radii, light_angles=None, medium="wax"):
    s = plan_session(folder, radii_mm=radii, darks=1, light_angles_deg=light_angles)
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


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    folder, truth = _mc_session(tmp_path_factory.mktemp("mcwax") / "single", RADII_MM)
    return truth, calibrate_session(folder)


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
    the truth's own Monte Carlo SE included: 96.3 % with the whole budget (the issue's 90 %, held at 90 %),
    15.7 % with the pixel term alone (held below 40 %: the model terms do the work; the budget before them,
    29.6 %). The median sigma / value over the strong cells is 4.3 % (0.44 % before the model terms of
    docs/METHOD.md): held below 6 %, so the coverage is not bought by a sigma that says nothing. On the
    simulator's first, bin-by-bin rendering (mc_smoothing "bin") it was 90.9 % at 4.4 %; on the smoother
    field (closer to a 10x-photon run) 89.3 % at 3.8 %, until a filled bin carried its measured
    neighbours' view terms and the row trend was pooled over the rows its slope rests on (96.3 %)."""
    truth, result = single
    total, pixel, median = _coverage(truth, build_products(result).built)
    assert total >= 0.90 and pixel < 0.40, (total, pixel)
    assert median < 0.06, median


@pytest.mark.parametrize("medium, floor, median_max", [("wax_forward", 0.90, 0.07), ("skin1", 0.90, 0.08)])
def test_the_budget_covers_the_error_on_the_other_monte_carlo_media(tmp_path, medium, floor, median_max):
    """The same settings on the two other media with tables, one light at 90 deg (bench/bench_mc_accuracy.py):
    forward-scattering wax (g = 0.8) 93.2 % within 2 sigma at a median sigma of 4.7 % (held: 90 %, 7 %),
    skin1 93.0 % at 7.1 % (held: 90 %, 8 %); without the two changes of the test above 88.0 % and 89.6 %.
    About 4 s each."""
    folder, truth = _mc_session(tmp_path / medium, RADII_MM, medium=medium)
    total, _, median = _coverage(truth, build_products(calibrate_session(folder)).built)
    assert total >= floor and median < median_max, (total, median)


def test_a_light_sweep_shares_one_outline_per_pose(tmp_path):
    """With 5 light angles each group used to fit its own outline and the first was reported: the 15 mm
    sphere lit from 30 deg was 3.6 mm off. The pose's consensus on these three spheres: 0.088, 0.089,
    0.111 mm (held at the issue's 0.3 mm), beta within 0.002 deg (held at 0.05)."""
    folder, truth = _mc_session(tmp_path / "sweep", (40, 25, 15), light_angles=(30.0, 60.0, 90.0, 120.0, 150.0))
    result = calibrate_session(folder)
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        assert np.linalg.norm(np.asarray(s.fit.centre_mm) - np.asarray(t["centre_mm"])) < 0.3, s.spec.id
        assert abs(np.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.05, s.spec.id
