"""QA that never cries wolf: a matrix of clean simulated sessions calibrates without one warning.

Three media (the default wax; a short-diffusion, low-index one; a long-diffusion, high-index one),
three image sizes (640 px, 2000 px, 24 MP), with and without exposure brackets, parallel shots and
light-angle sweeps. Before the QA was judged by evidence, the first case warned that "the highlight
puts the light 1.47 deg (r25) / 2.30 deg (r15) from the session's direction (limit 1 deg)": the
1 s shot clipped the lit side, whose clipped edge pulled the silhouettes 0.6 px towards the light,
and a mirror doubles the normals' error. Each warning's own case made to trigger it is in
test_qa.py, test_polarization.py and at the end of this file.
"""
from __future__ import annotations

import pytest

from calibrate import qa
from calibrate.pipeline import CalibrationOptions, calibrate_session
from tests.calibrate.conftest import clean_session

# (id, width px, medium, radii, exposures, polarizations, light angles, darks); the 24 MP case is
# the ``sharp_24mp`` fixture (shared with test_conditions.py)
CASES = [
    ("640-wax-bracket-parallel", 640, "wax", (40, 25, 15), (0.25, 1.0), ("cross", "parallel"), None, 1),
    ("640-short-sweep", 640, "short", (30, 15), (0.25,), ("cross",), (30, 90, 150), 1),
    ("640-long-all", 640, "long", (20,), (0.25, 1.0), ("cross", "parallel"), (60, 120), 1),
    ("640-wax-no-darks", 640, "wax", (35,), (0.25,), ("cross",), None, 0),
    ("2000-long-bracket-parallel", 2000, "long", (30,), (0.25, 1.0), ("cross", "parallel"), None, 1),
    ("2000-short-single", 2000, "short", (35,), (0.25,), ("cross",), None, 1),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_clean_session_is_silent(tmp_path, case):
    folder = clean_session(tmp_path / "s", *case[1:])
    res = calibrate_session(folder, CalibrationOptions())
    assert res.warnings == (), res.warnings
    for s in res.spheres:
        if s.polarization is not None:            # the highlight agrees with the session within its error
            assert s.polarization.light_disagreement_deg < 3 * s.polarization.light_stderr_deg, s.spec.id


def test_clean_24mp_is_silent(sharp_24mp):
    _, res = sharp_24mp
    assert res.warnings == (), res.warnings


def test_first_case_highlight_now_within_a_fraction_of_a_degree(tmp_path):
    """The issue's session: the light from each highlight within 0.5 deg of the truth (measured
    0.02-0.22 deg; before: 0.21, 1.47, 2.30 deg), each inside its stated error."""
    folder = clean_session(tmp_path / "s", *CASES[0][1:])
    res = calibrate_session(folder, CalibrationOptions(check_polarization=True))
    for s in res.spheres:
        assert s.polarization.light_disagreement_deg < 0.5, (s.spec.id, s.polarization)
    assert any(s.polarization.clipped_pixels > 0 for s in res.spheres)    # clipped highlights: left out


def test_thin_sector_warns_only_where_the_profile_is_uncertain():
    import numpy as np
    theta = np.arange(180) + 0.5
    count = np.full(180, 20)
    count[150:160] = 2
    count[150:160:2] = 3                      # half the bins measured (3 px or more)
    vals = np.exp(-theta / 40.0)
    precise = np.full(180, 1e-4)
    assert qa.check_theta_coverage(theta, count, (20.0, 170.0), where="s", values=vals, stderr=precise) == []
    vague = precise.copy()
    vague[150:160] = 0.2
    msg = qa.check_theta_coverage(theta, count, (20.0, 170.0), where="s", values=vals, stderr=vague)[0]
    assert "150-160 deg" in msg and "uncertain there by 6.4% of its peak" in msg and "photograph" in msg
    count[150:160] = [3, 0, 0, 0, 0, 0, 0, 0, 0, 3]      # precise where measured, but 2 bins in 10
    msg = qa.check_theta_coverage(theta, count, (20.0, 170.0), where="s", values=vals, stderr=precise)[0]
    assert "2 of its 10 theta bins measured" in msg


def test_separability_needs_the_miss_beyond_its_error():
    few_noisy = [{"phi_deg": 71.0, "rms_log": 0.3, "mean_log": 0.08, "bins": 12}]     # 0.9 sigma
    assert qa.check_separability(few_noisy) == []
    many = [{"phi_deg": 71.0, "rms_log": 0.1, "mean_log": 0.08, "bins": 400}]         # 16 sigma
    assert "16 sigma" in qa.check_separability(many)[0]


def test_ambient_needs_the_background_beyond_its_error():
    assert qa.check_ambient(50.0, 8000, where="s", background_stderr=20.0) == []      # 2.5 sigma
    assert "ambient light" in qa.check_ambient(50.0, 8000, where="s", background_stderr=2.0)[0]


def test_exposure_not_under_when_clipped_and_says_what_to_do():
    assert qa.check_exposure(500, 15000, where="s", clipped=True) == []
    assert "lengthen the exposure" in qa.check_exposure(500, 15000, where="s")[0]
