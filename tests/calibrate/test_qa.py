"""Every QA warning fires on a case made to trigger it and stays quiet on a clean session."""
from __future__ import annotations

import numpy as np

from calibrate import qa
from app.calibrate_cli import main as calibrate_main
from calibrate.pipeline import calibrate_session
from tests.conftest import make_sim_session


def test_clean_sample_is_quiet(sample_calibration):
    _, result = sample_calibration
    assert result.warnings == ()
    assert all(s.warnings == () for s in result.spheres)


def _warnings(folder):
    return calibrate_session(folder).warnings


def test_saturation_and_under_exposure(tmp_path):
    hot = _warnings(make_sim_session(tmp_path / "hot", radii=(30,), width_px=320, exposures=(0.7,), darks=0))
    assert any("clipped in every exposure" in w and "limit 0.5%" in w for w in hot), hot
    dim = _warnings(make_sim_session(tmp_path / "dim", radii=(30,), width_px=320, exposures=(0.01,), darks=0))
    assert any("under-exposed" in w and "limit 10%" in w for w in dim), dim


def test_ambient_light(tmp_path):
    w = _warnings(make_sim_session(tmp_path / "amb", radii=(30,), width_px=320, darks=0, ambient=0.003))
    assert any("ambient light" in x for x in w), w


def test_sphere_off_expected_distance(tmp_path):
    w = _warnings(make_sim_session(tmp_path / "far", radii=(30,), width_px=320, darks=0, distance_mm=420.0))
    assert any("from the nominal 300 mm" in x for x in w), w


def test_strict_turns_warnings_into_failure(tmp_path, capsys):
    folder = make_sim_session(tmp_path / "s", radii=(30,), width_px=320, exposures=(0.01,), darks=0)
    assert calibrate_main([str(folder), "-q"]) == 0
    assert calibrate_main([str(folder), "-q", "--strict"]) == 1
    assert "--strict" in capsys.readouterr().err


def test_check_functions_fire_and_stay_quiet():
    theta = np.arange(180) + 0.5
    # coverage
    count = np.full(180, 20)
    assert qa.check_theta_coverage(theta, count, (20.0, 160.0), where="s") == []
    count[100:110] = 1
    assert "fewest 10 px at 100-110 deg" in qa.check_theta_coverage(theta, count, (20.0, 160.0), where="s")[0]
    # plausibility: a falling tail is fine, a bump past 90 deg is not
    fall = np.exp(-theta / 30.0)
    se = np.full(180, 1e-4)
    meas = np.ones(180, bool)
    assert qa.check_profile_plausible(theta, fall, se, meas, where="s") == []
    bump = fall + 0.05 * np.exp(-((theta - 140) / 8) ** 2)
    assert "rises by" in qa.check_profile_plausible(theta, bump, se, meas, where="s")[0]
    # noise alone does not fire
    rng = np.random.default_rng(0)
    noisy = fall + rng.normal(0, 1e-4, 180)
    assert qa.check_profile_plausible(theta, noisy, se, meas, where="s") == []
    # position, exposure, ambient, separability
    assert qa.check_position(320.0, 300.0, 3.0, where="s") == []
    assert "off the optical axis" in qa.check_position(320.0, 300.0, 20.0, where="s")[0]
    assert qa.check_exposure(8000, 15000, where="s") == []
    assert qa.check_ambient(0.0, 8000, where="s") == []
    assert qa.check_separability([{"phi_deg": 61.0, "rms_log": 0.1, "mean_log": 0.01, "bins": 50}]) == []
    msg = qa.check_separability([{"phi_deg": 61.0, "rms_log": 0.1, "mean_log": -0.2, "bins": 50}])[0]
    assert "-18% at phi 61 deg" in msg
