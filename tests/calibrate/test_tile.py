"""The flat tile: its kappa = 0 row recovered from simulated shots against the simulator's flat truth.

Figures when this was written (640 px, spheres 50, 30, 20 mm and a 30 mm tile, default tile angles
with the light at 90 deg, so theta 10-85 deg is seen at phi 80-5 deg):

- diffusion only (``single_scatter=False``: the view law is exactly Fresnel): every measured angle
  within 0.30 % of the truth; its standard error 0.03-0.14 % (pixels), the view-fit term (the
  fitted eta one standard error off) 0-0.45 %, largest at phi = 80 deg; the filled row within
  0.52 % of the row's maximum (at theta 13.5, the knot-aware spline on 10-deg spacing);
- with single scattering (the simulator's default), the measured angles read 0.3-2.3 % high (most
  at phi 50-60 deg): the tile is seen only with the view leaning away from the light, where single
  scattering makes the falloff differ from the separable Fresnel law the spheres fitted; the same
  with a 3-angle sweep (30, 60, 90 deg: every theta within phi 20 deg): within 0.5 %.
  Those are outside this file's checks (tools/tile_check.py prints them).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from acquire.engine import run_capture
from core.errors import UserError
from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, make_sim_rig


def _tile_session(folder, *, radii=(50, 30, 20), tile_angles=None, width_px=640, exposures=(0.25,), **sim):
    s = plan_session(folder, radii_mm=radii, darks=1, exposures_s=exposures, tile_size_mm=30.0,
                     tile_angles_deg=tile_angles)
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=width_px, seed=5, **sim)), s).status == "complete"
    return folder


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A 3-sphere session with a tile, diffusion only, calibrated (about 15 s: capture 9, calibrate 5)."""
    from calibrate.pipeline import CalibrationOptions, calibrate_session
    folder = _tile_session(tmp_path_factory.mktemp("tile") / "s", single_scatter=False)
    return folder, calibrate_session(folder, CalibrationOptions(workers=1))


def _truth_row(folder):
    import json
    t = json.loads((folder / "truth.json").read_text())
    return np.array(t["theta_deg"]), np.array(t["tiles"][0]["profile_phi0"]["gray"])


def test_tile_row_matches_the_flat_truth(calibrated):
    folder, res = calibrated
    (tile,) = res.tiles
    th, truth = _truth_row(folder)
    assert len(tile.knots) == 9
    for k in tile.knots:
        true = np.interp(k["theta_deg"], th, truth)
        err = abs(k["value"][0] - true)
        # pixel statistics and the fitted view law's own uncertainty: all the knot rests on here
        sigma = math.hypot(k["stderr"][0], k["view_model_stderr"][0])
        assert err <= 3.0 * sigma, (k, true)
        assert err <= 0.01 * true, (k, true)        # and never more than 1 % (0.57 % measured, at phi = 80)
    p = tile.profile
    true = np.interp(p.theta_deg, th, truth)
    lit = p.theta_deg < 90.0
    # the filled row (the spline on the ratio to cos T, knots 10 deg apart): 0.61 % of the maximum
    # measured, at theta = 0 (it follows the knot at 10 deg, seen at phi = 80); within 3 sigma of its
    # stated uncertainty (pixels, view fit, fill) everywhere, and under 1 % of the maximum
    err = np.abs(p.corrected[lit, 0] - true[lit])
    assert np.max(err) < 0.01 * true.max()
    sigma = np.sqrt(p.stderr[lit, 0] ** 2 + p.model_stderr[lit, 0] ** 2)
    assert np.all(err <= 3.0 * sigma + 1e-6 * true.max())
    assert np.all(p.corrected[~lit] == 0.0) and np.all(p.measured[~lit])
    assert tile.theta_measured_deg == (pytest.approx(10.0, abs=0.01), 180.0)
    assert not p.measured[p.theta_deg < 9.5].any() and p.measured[np.argmin(np.abs(p.theta_deg - 40.5))]
    assert set(p.model_terms) == {"view_model", "view_fit", "fill"}


def test_lut_takes_the_tile_as_the_measured_flat_row(calibrated):
    from lut.build import MASK_FILLED, MASK_MATERIAL, MASK_MEASURED, MASK_VIEW_MODEL
    from app.calibrate_job import build_products

    folder, res = calibrated
    b = build_products(res).built
    assert b.report["flat_limit"]["method"] == "measured"
    assert any("measured on tile tile" in n for n in b.report["notes"])
    assert b.lut.measured_kappa_per_mm[0] == 0.0
    # row 0 (kappa 0.00055 /mm, all but on the tile's row): its shape is the tile's truth, 1 at theta = 0
    th, truth = _truth_row(folder)
    theta = (np.arange(b.lut.values.shape[1]) + 0.5) / b.lut.values.shape[1] * 180.0
    shape = np.interp(theta, th, truth) / truth[0]
    assert np.max(np.abs(b.lut.values[0, :, 0] - shape)) < 0.01
    # mask: row 0 lies between the tile and the 50 mm sphere, measured where both were (the tile from
    # theta 10, seen at phi 80-30 below theta 60: on the view model), filled below: from the fitted material
    # where the 50 mm sphere's lit pole was (calibrate.steps.material_pole_fills; this dipole world's rows lie
    # within 5 % of the fitted Monte Carlo medium, so it was)
    lo = max(s.theta_measured_deg[0] for s in res.spheres if s.spec.radius_mm == 50)
    lit_measured = (theta > lo + 1.0) & (theta < 85.0)
    assert np.all(np.isin(b.mask[0, lit_measured], (MASK_MEASURED, MASK_VIEW_MODEL)))
    r50 = next(s for s in res.spheres if s.spec.radius_mm == 50)
    pole = MASK_MATERIAL if r50.spec.id in res.pole_fill["spheres"] else MASK_FILLED
    assert res.pole_fill["fill"] == ("material" if pole == MASK_MATERIAL else "line")
    assert np.all(b.mask[0, theta < 9.5] == pole)
    assert np.all(b.mask[0, (theta > 66.0) & (theta < 85.0)] != MASK_FILLED)
    # without the tile the spheres' trend sets kappa = 0 again
    b2 = build_products(replace(res, tiles=[])).built
    assert b2.report["flat_limit"]["method"] == "trend"


def test_summary_csv_and_lut_build_carry_the_tile(calibrated, tmp_path):
    from calibrate.outputs import profiles_csv, summary_dict
    from lut.calibration import read_profiles_csv

    folder, res = calibrated
    s = summary_dict(res)
    (t,) = s["tiles"]
    assert t["id"] == "tile" and len(t["angles"]) == 9 and t["theta_measured_deg"] == [10.0, 180.0]
    assert 0 < t["uncertainty_rel_max"]["pixel"] < 0.01
    (tmp_path / "profiles.csv").write_text(profiles_csv(res))
    rows, _ = read_profiles_csv(tmp_path / "profiles.csv", s)
    assert rows[0].kappa_per_mm == 0.0
    np.testing.assert_allclose(rows[0].values, res.tiles[0].profile.corrected, rtol=1e-5, atol=1e-3)


def test_face_corners_and_inner_part_on_a_rendered_tile():
    from core.optics import PinholeCamera
    from acquire.sim.tile import face_corners_mm, render_tile, slab_model
    from core.radiance import Medium, SphereRadiance
    from calibrate.tile import find_face, homography, inner_mask

    cam = PinholeCamera.from_sensor(width_px=640, height_px=456, sensor_width_mm=23.4, focal_length_mm=34.0)
    m = Medium.from_lengths()
    model = slab_model(SphereRadiance(np.zeros(2), np.zeros((2, 3)), m.eta), m, single=False, g=0.5)
    centre = np.array([6.0, -3.0, 320.0])
    for angle in (0.0, 40.0, 75.0):
        img = render_tile(cam, centre_mm=centre, size_mm=30.0, turntable_deg=angle, light_dir=[-1.0, 0.0, 0.0],
                          model=model)
        gray = img.mean(axis=2)
        half = gray.reshape(228, 2, 320, 2).mean(axis=(1, 3))          # the quads' plane
        face = find_face(half, where="test")
        true = (cam.project(face_corners_mm(centre, 30.0, angle)) - 0.5) / 2.0   # full px -> quad coordinates
        order = np.argsort(np.arctan2(true[:, 1] - true[:, 1].mean(), true[:, 0] - true[:, 0].mean()))
        true = true[order]
        got = face.corners_px[np.argsort(np.arctan2(face.corners_px[:, 1] - face.corners_px[:, 1].mean(),
                                                    face.corners_px[:, 0] - face.corners_px[:, 0].mean()))]
        assert np.max(np.abs(got - true)) < 0.6, (angle, got, true)
        # the inner part: every quad used lies within the true face's inner 20-80 % (0.25-0.75 asked)
        inner = inner_mask(half.shape, face.corners_px)
        h = homography(true, np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
        ys, xs = np.nonzero(inner)
        w = h[2, 0] * xs + h[2, 1] * ys + h[2, 2]
        uv = np.column_stack([(h[0, 0] * xs + h[0, 1] * ys + h[0, 2]) / w, (h[1, 0] * xs + h[1, 1] * ys + h[1, 2]) / w])
        assert inner.sum() > 20 and np.all((uv > 0.2) & (uv < 0.8)), angle


def test_a_face_out_of_frame_or_too_small_is_refused():
    from calibrate.tile import find_face

    img = np.zeros((100, 120))
    img[30:70, 0:40] = 1000.0                    # touches the left border
    with pytest.raises(UserError, match="touches the image border"):
        find_face(img, where="shot.dng")
    img = np.zeros((100, 120))
    img[40:44, 40:44] = 1000.0
    with pytest.raises(UserError, match="the face covers 16 quads"):
        find_face(img, where="shot.dng")
    with pytest.raises(UserError, match="no face found"):
        find_face(np.zeros((50, 50)), where="shot.dng")


def _tile_only(folder):
    """The session's tile shots and corrections, for calibrate.tile.tile_samples alone."""
    from calibrate.frames import read_corrections
    s = read_session(folder)
    return s, s.tiles[0], s.tile_shots("tile"), read_corrections(s)


def test_a_clipped_or_cut_face_is_refused_with_one_line(tmp_path):
    from calibrate.pipeline import CalibrationOptions
    from calibrate.tile import tile_samples

    # 8 s exposure: the face is clipped in the only exposure
    folder = _tile_session(tmp_path / "clip", radii=(50,), tile_angles=(30.0,), width_px=320, exposures=(8.0,))
    s, tile, shots, corr = _tile_only(folder)
    with pytest.raises(UserError) as exc:
        tile_samples(s, tile, shots, corr, CalibrationOptions(), lambda m: None)
    text = str(exc.value)
    assert "clipped in every exposure" in text and "\n" not in text.split("\n  hint")[0], text



def test_calibrate_refuses_a_tile_half_out_of_the_frame(tmp_path, capsys):
    from app.calibrate_cli import main as calibrate_main
    from tests.conftest import user_error_line

    folder = tmp_path / "cut"
    s = plan_session(folder, radii_mm=(50, 30), darks=1, tile_size_mm=30.0, tile_angles_deg=(30.0,))
    write_session(s)
    s = read_session(folder)
    cfg = SimConfig(width_px=320, seed=5, centres_mm={"tile": [105.0, 0.0, 320.0]})
    assert run_capture(make_sim_rig(s, cfg), s).status == "complete"
    line = user_error_line(calibrate_main([str(folder), "-q"]), capsys, "tile_cross_tt030p0_250ms.dng",
                           "tile tile: the face touches the image border (out of frame)")
    assert not (folder / "calib" / "lut.exr").exists(), line


def test_a_face_darker_at_its_rim_is_flagged_and_a_uniform_one_is_not(calibrated):
    """Edge losses (a tile too small for its material) show as a rim darker than the centre of the
    inner part; the simulated slab is uniform (rim and centre agree within 0.3 %, under 2 standard
    errors at every angle: no warning)."""
    from calibrate.tile import UNIFORMITY_LIMIT, uniformity

    _, res = calibrated
    assert not any("inner part's rim" in w for w in res.warnings)
    smp = next(x for x in res.tiles[0].samples if x.turntable_deg == 50.0)     # theta 40, 300 pixels
    d, se = uniformity(smp, res.falloff.params)
    assert abs(d) < 0.003 and se < 0.002 and abs(d) < 4 * se
    dimmed = replace(smp, values=smp.values * (1.0 - 0.12 * smp.radius[:, None]))   # 3 % down at the rim
    d2, se2 = uniformity(dimmed, res.falloff.params)
    assert d2 < -UNIFORMITY_LIMIT and abs(d2) > 4 * se2
