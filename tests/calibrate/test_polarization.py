"""Cross-polarization QA: a 2 % leak is flagged, 0.2 % is not; the light direction from the highlight."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.calibrate_cli import main as calibrate_main
from calibrate.pipeline import CalibrationOptions, calibrate_session
from calibrate.polarization import fresnel_polarization_leak
from tests.conftest import make_sim_session


def _session(tmp_path, leak, **kw):
    return make_sim_session(tmp_path / f"leak{leak}", radii=(40, 20), width_px=640,
                            polarizations=("cross", "parallel"),
                            specular={"strength": 4.0, "width_deg": 4.0, "leak": leak}, **kw)


def test_two_percent_leak_flagged_point_two_not(tmp_path):
    bad = calibrate_session(_session(tmp_path, 0.02), CalibrationOptions(check_polarization=True))
    good = calibrate_session(_session(tmp_path, 0.002), CalibrationOptions(check_polarization=True))
    assert any("cross-polarization leak" in w and "limit 1.0%" in w for w in bad.warnings), bad.warnings
    assert not any("leak" in w for w in good.warnings), good.warnings
    for s in bad.spheres:
        # measured: 2.02 % +- 0.24 % (r40), 2.02 % +- 0.54 % (r20)
        assert abs(s.polarization.leak - 0.02) < 3 * s.polarization.leak_stderr + 0.002
    for s in good.spheres:
        assert abs(s.polarization.leak - 0.002) < 3 * s.polarization.leak_stderr + 0.002
        # dichromatic check: the specular excess has the illuminant's chromaticity, not the material's
        assert s.polarization.specular_to_illuminant_xy < 0.005
        assert np.linalg.norm(np.subtract(s.polarization.subsurface_xy, s.polarization.specular_xy)) > 0.01


@pytest.mark.parametrize("light", [(-1.0, 0.0, 0.0), (-0.6, 0.25, -0.76)])
def test_light_direction_from_highlight_within_half_a_degree(tmp_path, light):
    from dataclasses import replace

    from acquire.session import read_session, write_session
    true = np.array(light) / np.linalg.norm(light)
    folder = make_sim_session(tmp_path / "s", radii=(40, 20), width_px=640, polarizations=("cross", "parallel"),
                              specular={"strength": 4.0, "width_deg": 4.0, "leak": 0.0}, light_direction=light)
    # the session file states a light 2 deg off the one the simulator used
    rot = math.radians(2.0)
    stated = (true[0] * math.cos(rot) - true[2] * math.sin(rot), true[1], true[0] * math.sin(rot) + true[2] * math.cos(rot))
    s = read_session(folder)
    write_session(replace(s, light=replace(s.light, direction=stated)))
    res = calibrate_session(folder, CalibrationOptions(check_polarization=True))
    for sp in res.spheres:
        got = np.array(sp.polarization.light_direction)
        err = math.degrees(math.acos(min(1.0, float(got @ true))))
        assert err < 0.5, (sp.spec.id, err)                    # measured 0.04-0.4 deg
        assert sp.polarization.light_disagreement_deg == pytest.approx(2.0, abs=0.5)
    assert any("from the session's direction" in w for w in res.warnings)


def test_no_parallel_shot_when_the_check_is_asked_for(sample_session, capsys):
    assert calibrate_main([str(sample_session), "-q", "--check-polarization"]) == 1
    err = capsys.readouterr().err
    assert "--check-polarization" in err and "parallel" in err and "Traceback" not in err


def test_lens_only_polarizer_expected_leak():
    # at normal incidence s and p reflect alike: a lens polarizer passes half; at Brewster, none
    assert fresnel_polarization_leak(0.0, 1.44) == pytest.approx(0.5)
    assert fresnel_polarization_leak(math.atan(1.44), 1.44) == pytest.approx(0.0, abs=1e-12)
