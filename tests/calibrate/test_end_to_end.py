"""`calibrate` end to end on simulated sessions with known truth, and on bad input."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from app.calibrate_cli import main as calibrate_main
from lut.io import read_lut, sample_lut
from tests.conftest import load_truth, row_errors, user_error_line


def test_profiles_recover_truth(sample_calibration):
    folder, result = sample_calibration
    errors = row_errors(load_truth(folder), result)
    # measured on the 640 px sample: 0.4-0.8 % relative RMS per row (worst r20: 0.77 %)
    for sid, e in errors.items():
        assert e < 0.02, (sid, e)
    for s in result.spheres:
        lo, hi = s.theta_measured_deg
        assert lo < 35 and hi > 145            # the view-falloff cut at phi = 80 deg limits the lit end
        assert np.all(np.isfinite(s.profile.corrected)) and np.all(s.profile.corrected >= 0)


def test_gaussian_view_model_is_worse_on_physical_data(sample_calibration, tmp_path):
    """The paper's Gaussian on Fresnel-shaped falloff: the recovered rows are visibly further off."""
    from calibrate.pipeline import CalibrationOptions, calibrate_session
    folder, auto = sample_calibration
    gauss = calibrate_session(folder, CalibrationOptions(view_model="gaussian"))
    e_auto = row_errors(load_truth(folder), auto)
    e_gauss = row_errors(load_truth(folder), gauss)
    assert auto.falloff.params["model"] == "fresnel"
    assert np.mean(list(e_gauss.values())) > 1.5 * np.mean(list(e_auto.values()))


def test_cli_writes_every_output(sample_session, capsys):
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sample_session.rglob("*.dng")}
    assert calibrate_main([str(sample_session), "-q"]) == 0
    out = capsys.readouterr().out
    calib = sample_session / "calib"
    for name in ("summary.json", "profiles.csv", "lut.exr", "lut.json", "lut_sigma.exr", "lut_mask.png"):
        assert (calib / name).is_file() and str(calib / name) in out
    assert not list(calib.glob(".*part*"))
    assert {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sample_session.rglob("*.dng")} == before
    summary = json.loads((calib / "summary.json").read_text())
    assert summary["format"] == "cdrf-calibration/1"
    for key in ("light_direction", "view_falloff", "spheres", "warnings"):
        assert key in summary
    for s in summary["spheres"]:
        for key in ("id", "radius_mm", "kappa_per_mm", "beta_deg", "centre_mm", "theta_measured_deg",
                    "silhouette", "pixels_used", "warnings"):
            assert key in s
    lut = read_lut(calib / "lut.exr")
    assert (lut.width, lut.height) == (181, 64)
    # docs/FORMATS.md scale: kappa = 0, theta = 0 is 1 on the continuous table; the first texel sits half a
    # texel in (kappa 0.00055 /mm, theta 0.5 deg), where the rows' slope moves it (measured -0.86 %)
    from lut.build import anchor_eta_from, lut_function
    from lut.calibration import read_calibration
    cal = read_calibration(calib)
    f = lut_function(cal.rows, anchor_eta=anchor_eta_from(cal.view_falloff))
    assert f.raw([0.0], [0.0])[0, 0, 0] == pytest.approx(1.0, abs=1e-9)
    assert sample_lut(lut, 0.0, 0.0)[0] == pytest.approx(1.0, abs=0.015)
    assert np.all(np.isfinite(lut.values)) and lut.values.min() >= 0
    meta = json.loads((calib / "lut.json").read_text())
    assert meta["format"] == "cdrf-lut/1" and len(meta["measured_kappa_per_mm"]) == 8
    header = (calib / "profiles.csv").read_text().splitlines()[0]
    assert header.startswith("sphere_id,radius_mm,theta_deg,radiance,radiance_corrected,stderr,n_pixels,state")


def _snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _fail(folder, capsys, *expected):
    before = _snapshot(folder)
    first = user_error_line(calibrate_main([str(folder), "-q"]), capsys, *expected)
    assert _snapshot(folder) == before                      # nothing written, nothing changed
    return first


def _edit_toml(folder, old, new):
    p = folder / "session.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def test_bad_input_missing_session(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    _fail(tmp_path / "s", capsys, "session.toml", "missing")


def test_bad_input_malformed_and_version(sample_session, capsys):
    _edit_toml(sample_session, 'format = "cdrf-session/1"', 'format = "cdrf-session/9"')
    _fail(sample_session, capsys, "session.toml", "format", "cdrf-session/1")
    _edit_toml(sample_session, 'format = "cdrf-session/9"', 'format = "cdrf-session/1"\n[[[')
    _fail(sample_session, capsys, "session.toml", "malformed TOML")


def test_bad_input_missing_outside_notraw_truncated(sample_session, capsys):
    shot = "raw/r30_cross_250ms.dng"
    _edit_toml(sample_session, shot, "raw/r30_missing.dng")
    _fail(sample_session, capsys, "r30_missing.dng", "missing")
    _edit_toml(sample_session, "raw/r30_missing.dng", "../elsewhere.dng")
    _fail(sample_session, capsys, "session.toml", "shots[", "outside the session folder")
    _edit_toml(sample_session, "../elsewhere.dng", "raw/notes.dng")
    (sample_session / "raw" / "notes.dng").write_text("these are my notes, not a raw file\n" * 50)
    _fail(sample_session, capsys, "notes.dng", "not a RAW file")
    data = (sample_session / shot).read_bytes()
    (sample_session / "raw" / "cut.dng").write_bytes(data[:40000])
    _edit_toml(sample_session, "raw/notes.dng", "raw/cut.dng")
    _fail(sample_session, capsys, "cut.dng")


def test_bad_input_sphere_not_found_and_frame_edge(sample_session, capsys):
    # a copy of the dark frame named as a sphere's shot: nothing in it rises above the background (the
    # dark frame itself would be one file for two shots, refused before: tests/calibrate/test_shot_integrity.py)
    import shutil
    shutil.copy(sample_session / "raw" / "dark_250ms_00.dng", sample_session / "raw" / "dark_copy.dng")
    _edit_toml(sample_session, "raw/r30_cross_250ms.dng", "raw/dark_copy.dng")
    first = _fail(sample_session, capsys, "dark_copy.dng", "sphere r30", "no sphere found")
    assert first


def test_frame_edge_rejected(tmp_path, capsys):
    from tests.conftest import make_sim_session
    # a 50 mm sphere at 320 mm is about 73 px in radius on a 320 px frame: centred 62 mm right, it is cut off
    folder = make_sim_session(tmp_path / "edge", radii=(50,), width_px=320, darks=0,
                              centres_mm={"r50": [62.0, 0.0, 320.0]})
    _fail(folder, capsys, "r50", "touches the frame edge")


def test_turntable_angles_are_averaged_and_their_spread_reported(tmp_path):
    from calibrate.outputs import summary_dict
    from calibrate.pipeline import calibrate_session
    from tests.conftest import make_sim_session
    folder = make_sim_session(tmp_path / "tt", radii=(30, 20), width_px=480, turntable=(0.0, 180.0))
    res = calibrate_session(folder)
    for s in res.spheres:
        assert len(s.fits) == 2 and len(s.shots) == 2
        # a homogeneous simulated sphere: the spread between the two angles is photon noise (measured 0.2 %)
        assert s.spread_rel is not None and 0 < s.spread_rel < 0.03
    assert all("turntable_spread_rel" in s for s in summary_dict(res)["spheres"])
