"""Clean simulated sessions shared by the QA matrix and the real-rig condition tests."""
from __future__ import annotations

import pytest

MEDIA = {
    "wax": {},
    "short": dict(diffusion_length_mm=(4.0, 3.0, 2.0), transport_mfp_mm=0.5, eta=1.3),
    "long": dict(diffusion_length_mm=(30.0, 20.0, 12.0), transport_mfp_mm=4.0, eta=1.55),
}


def clean_session(folder, width_px, medium, radii, exposures=(0.25,), polarizations=("cross",), light_angles=None,
                  darks=1, seed=3, **sim):
    """Plan and capture a simulated session (``sim``: SimConfig fields, e.g. a condition) into ``folder``."""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    s = plan_session(folder, radii_mm=radii, darks=darks, exposures_s=exposures, polarizations=polarizations,
                     light_angles_deg=light_angles)
    write_session(s)
    s = read_session(folder)
    rig = make_sim_rig(s, SimConfig(width_px=width_px, seed=seed, **{**MEDIA[medium], **sim}))
    assert run_capture(rig, s).status == "complete"
    return folder


@pytest.fixture(scope="session")
def sharp_24mp(tmp_path_factory):
    """A clean 24 MP (6000 px) session, one 25 mm sphere, one exposure, and its calibration."""
    from calibrate.pipeline import calibrate_session
    folder = clean_session(tmp_path_factory.mktemp("sharp24") / "s", 6000, "wax", (25,), darks=0)
    return folder, calibrate_session(folder)
