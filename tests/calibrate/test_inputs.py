"""Inputs beyond camera RAW: linear 16-bit TIFF and float EXR accepted; 8-bit sRGB only with a flag."""
from __future__ import annotations

import numpy as np
import pytest

from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, SimWorld
from app.calibrate_cli import main as calibrate_main
from calibrate.pipeline import CalibrationOptions, calibrate_session
from tests.conftest import load_truth, row_errors


def _rgb_session(tmp_path, kind):
    """Two spheres rendered by the simulator straight to linear RGB images of the given kind."""
    import tifffile

    folder = tmp_path / kind
    s = plan_session(folder, radii_mm=(40, 20), darks=0)
    s = s.with_shots([sh.__class__(**{**sh.__dict__, "file": sh.file.replace(".dng", "." + kind)}) for sh in s.shots])
    write_session(s)
    s = read_session(folder)
    world = SimWorld(s, SimConfig(width_px=640, seed=3))
    rng = np.random.default_rng(0)
    (folder / "raw").mkdir()
    for shot in s.shots:
        world.state.update(sphere=shot.sphere, on=True)
        rad = world.radiance_image() * world.sensor.dn_per_radiance_s * shot.exposure_s * 4
        rad = rad + rng.normal(0, 3.0, rad.shape)
        path = folder / shot.file
        if kind == "tif":
            tifffile.imwrite(path, np.clip(np.rint(rad), 0, 65535).astype(np.uint16))
        elif kind == "exr":
            import OpenEXR
            OpenEXR.File({"type": OpenEXR.scanlineimage},
                         {"RGB": np.ascontiguousarray(rad.astype(np.float32))}).write(str(path))
        else:
            from calibrate.color import colour_science
            colour = colour_science()
            import cv2
            enc = np.asarray(colour.cctf_encoding(np.clip(rad / rad.max(), 0, 1), function="sRGB"))
            cv2.imwrite(str(path), np.rint(enc * 255).astype(np.uint8)[..., ::-1])
    import json
    (folder / "truth.json").write_text(json.dumps(world.truth()))
    return folder


def _worst_row_error(folder, result):
    return max(row_errors(load_truth(folder), result).values())


@pytest.mark.parametrize("kind", ["tif", "exr"])
def test_linear_rgb_images(tmp_path, kind):
    folder = _rgb_session(tmp_path, kind)
    res = calibrate_session(folder)
    assert res.warnings == ()
    assert _worst_row_error(folder, res) < 0.02          # measured about 0.5 %


def test_srgb_8bit_needs_the_flag(tmp_path, capsys):
    folder = _rgb_session(tmp_path, "png")
    assert calibrate_main([str(folder), "-q"]) == 1
    err = capsys.readouterr().err
    assert "8-bit image" in err and "--allow-srgb" in err and "Traceback" not in err
    res = calibrate_session(folder, CalibrationOptions(allow_srgb=True))
    assert any("8-bit sRGB input decoded" in w for w in res.warnings)
    assert _worst_row_error(folder, res) < 0.1           # 8 bits: the dark side is coarse (measured 2.3 %)


def test_luminance_and_rgb_channels(sample_session):
    lum = calibrate_session(sample_session, CalibrationOptions(channels="luminance"))
    rgb = calibrate_session(sample_session, CalibrationOptions(channels="rgb"))
    assert lum.spheres[0].profile.corrected.shape[1] == 1 and rgb.spheres[0].profile.corrected.shape[1] == 3
    # wax: red scatters furthest, so its back side glows most, relative to the lit side
    p = rgb.spheres[-1].profile
    back = (p.theta_deg > 120) & (p.theta_deg < 150)
    rel = p.corrected[back].mean(axis=0) / p.corrected[p.theta_deg < 40].mean(axis=0)
    assert rel[0] > rel[1] > rel[2]


def test_fast_mode_geometry(sample_calibration):
    folder, full = sample_calibration
    fast = calibrate_session(folder, CalibrationOptions(fast=True))
    truth = {s["id"]: s for s in load_truth(folder)["spheres"]}
    for s in fast.spheres:
        # measured on the 640 px sample: worst 3D centre error 0.56 mm with --fast (0.35 mm without);
        # the profiles barely notice (worst row 0.67 % against 0.71 %)
        assert np.linalg.norm(s.fit.centre_mm - truth[s.spec.id]["centre_mm"]) < 1.0
    assert _worst_row_error(folder, fast) < 0.02


def test_colour_science_leaves_numpy_printing_alone():
    """In a fresh interpreter (colour may already be imported here): import colour switches numpy to
    legacy printing, our import must not."""
    import subprocess
    import sys
    code = ("import numpy as np; from calibrate.color import colour_science; colour_science(); "
            "print(np.get_printoptions()['legacy'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"
    raw = ("import numpy as np, colour; print(np.get_printoptions()['legacy'])")
    assert subprocess.run([sys.executable, "-c", raw], capture_output=True, text=True,
                          check=True).stdout.strip() != "False"             # the side effect being undone
