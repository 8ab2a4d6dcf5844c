"""The view-falloff fit: the paper's Gaussian recovered within its standard error, the Fresnel law likewise."""
from __future__ import annotations

import pytest

from calibrate.pipeline import CalibrationOptions, calibrate_session
from tests.conftest import make_sim_session


@pytest.mark.parametrize("c_deg", [93.32, 60.0])
def test_gaussian_c_recovered_within_its_stderr(tmp_path, c_deg):
    folder = make_sim_session(tmp_path / "g", radii=(50, 35, 20), width_px=640, view_model="gaussian",
                              view_c_deg=c_deg, single_scatter=False)      # a separable Gaussian world
    fit = calibrate_session(folder, CalibrationOptions(view_model="gaussian")).falloff
    # measured: 92.7 +- 2.5 deg for 93.32, 60.08 +- 0.29 deg for 60 (a fitted as well: 0.007, -0.002)
    assert abs(fit.params["c_deg"] - c_deg) < 2 * fit.stderr["c_deg_stderr"]
    assert abs(fit.params["a"]) < 2 * fit.stderr["a_stderr"] + 0.01
    assert fit.stderr["c_deg_stderr"] < 0.05 * c_deg


def test_fresnel_eta_and_auto_choice(sample_calibration):
    _, result = sample_calibration
    fit = result.falloff
    assert fit.params["model"] == "fresnel"                       # the simulator's physics: auto picks it
    # measured: eta 1.437 +- 0.012 against the true 1.44
    assert abs(fit.params["eta"] - 1.44) < 3 * fit.stderr["eta_stderr"]
    alt = result.falloff_alternatives
    assert alt["gaussian"].rms_log > 1.2 * alt["fresnel"].rms_log
    assert fit.residual_by_phi and all(abs(r["mean_log"]) < 0.05 for r in fit.residual_by_phi)
