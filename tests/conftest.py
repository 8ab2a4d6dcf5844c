"""Shared fixtures: the bundled sample session, and simulated sessions made from known truth."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "fixtures" / "sample_session"
REALDATA = ROOT.parent / "shared" / "realdata"


def make_sim_session(folder: Path, *, radii=(50, 30, 15), width_px=640, seed=5, darks=1, exposures=(0.25,),
                     polarizations=("cross",), turntable=(None,), light_direction=(-1.0, 0.0, 0.0), **sim) -> Path:
    """Plan and capture a simulated session into ``folder``; returns the folder."""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    s = plan_session(folder, radii_mm=radii, darks=darks, exposures_s=exposures, polarizations=polarizations,
                     turntable_deg=turntable, light_direction=light_direction)
    write_session(s)
    s = read_session(folder)
    rig = make_sim_rig(s, SimConfig(width_px=width_px, seed=seed, **sim))
    res = run_capture(rig, s)
    assert res.status == "complete"
    return folder


from acquire.sim.truth import load_truth, row_errors  # noqa: E402,F401  (shared with bench/)


def user_error_line(rc: int, capsys, *expected: str) -> str:
    """A command's exit ``rc`` was a user error: status 1, no traceback, and a first stderr line
    that holds every ``expected`` text; returns that line."""
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "Traceback" not in err
    first = err.strip().splitlines()[0]
    for e in expected:
        assert e in first, first
    return first


@pytest.fixture
def sample_session(tmp_path) -> Path:
    """A private copy of the bundled sample session (tests may write calib/ into it)."""
    dst = tmp_path / "sample_session"
    shutil.copytree(SAMPLE, dst)
    return dst


@pytest.fixture(scope="session")
def hires_session(tmp_path_factory) -> Path:
    """Three spheres at 1280 px: the geometry tests' session (made once per test run)."""
    return make_sim_session(tmp_path_factory.mktemp("hires") / "s", radii=(50, 30, 15), width_px=1280, seed=11)


@pytest.fixture(scope="session")
def chromatic_session(tmp_path_factory) -> Path:
    """A strongly chromatic wax (diffusion lengths R 30, G 9, B 3 mm) with single scattering: its
    R, G, B view falloffs differ (blue, the least diffusive, keeps the most single scattering)."""
    return make_sim_session(tmp_path_factory.mktemp("chromatic") / "s", radii=(50, 30, 15), width_px=640, seed=5,
                            diffusion_length_mm=(30.0, 9.0, 3.0))


@pytest.fixture(scope="session")
def chromatic_calibration(chromatic_session):
    """``chromatic_session`` calibrated with ``--channels rgb --per-channel-falloff`` (read-only for tests)."""
    from calibrate.pipeline import CalibrationOptions, calibrate_session
    return calibrate_session(chromatic_session, CalibrationOptions(channels="rgb", per_channel_falloff=True))


@pytest.fixture(scope="session")
def sample_calibration(tmp_path_factory):
    """The sample session calibrated once with default options (read-only for tests)."""
    from calibrate.pipeline import calibrate_session
    dst = tmp_path_factory.mktemp("samplecal") / "sample_session"
    shutil.copytree(SAMPLE, dst)
    return dst, calibrate_session(dst)


@pytest.fixture(scope="session")
def sample_calib_folder(sample_calibration, tmp_path_factory):
    """The sample session's calib folder, as ``calibrate`` writes it (read-only for tests)."""
    from app.calibrate_job import build_products, write_products

    _, result = sample_calibration
    out = tmp_path_factory.mktemp("calib") / "calib"
    write_products(result, build_products(result), out)
    return out
