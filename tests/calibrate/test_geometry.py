"""Silhouette and 3D fit against the simulator's truth (issue: centre 0.1 px, 3D 0.5 mm, beta 0.05 deg)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.optics import PinholeCamera, angle_between, conic_to_ellipse, intersect_sphere, sphere_conic
from calibrate.pipeline import calibrate_session
from tests.conftest import load_truth


@pytest.fixture(scope="module")
def hires(hires_session):
    return load_truth(hires_session), calibrate_session(hires_session)


def test_silhouette_centre_3d_centre_and_beta(hires):
    truth, result = hires
    by_id = {s["id"]: s for s in truth["spheres"]}
    for s in result.spheres:
        t = by_id[s.spec.id]
        # ellipse centre (full-resolution px): measured worst 0.023 px at 1280 px wide (0.043 px with the
        # limb model's fixed lit profile)
        assert np.hypot(*np.subtract(s.fit.ellipse_centre_px, t["ellipse"]["centre_px"])) < 0.1
        # 3D centre: measured worst 0.067 mm (mostly along the view axis; 0.11 mm with the fixed profile)
        assert np.linalg.norm(s.fit.centre_mm - np.array(t["centre_mm"])) < 0.5
        # beta = asin(r / d): measured worst 0.0006 deg
        assert abs(math.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.05
        assert s.fit.rms_px < 0.3


def test_sample_session_geometry(sample_calibration):
    """The 640 px sample, half the resolution of the hires session: worst measured 0.085 px and 0.23 mm
    (0.094 px and 0.36 mm with the limb model's fixed lit profile).

    The limits here guard against regressions at that resolution; the issue's 0.1 px is asserted
    on the 1280 px session above, where the fitted edge has twice the pixels.
    """
    folder, result = sample_calibration
    truth = load_truth(folder)
    by_id = {s["id"]: s for s in truth["spheres"]}
    for s in result.spheres:
        t = by_id[s.spec.id]
        assert np.hypot(*np.subtract(s.fit.ellipse_centre_px, t["ellipse"]["centre_px"])) < 0.15
        assert np.linalg.norm(s.fit.centre_mm - np.array(t["centre_mm"])) < 0.5
        assert abs(math.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.05


def test_textbook_geometry():
    cam = PinholeCamera.from_sensor(width_px=641, height_px=481, sensor_width_mm=23.4, focal_length_mm=34.0)
    c = np.array([0.0, 0.0, 300.0])
    # the ray through the image of the centre hits the sphere where the normal points back at the camera
    ray = cam.rays(np.array(cam.cx), np.array(cam.cy))
    t, n = intersect_sphere(ray, c, 50.0)
    assert t == pytest.approx(250.0) and n == pytest.approx([0, 0, -1])
    # an on-axis sphere projects to a circle of radius f tan(beta)
    (ex, ey), (a, b), _ = conic_to_ellipse(sphere_conic(cam, c, 50.0))
    assert (ex, ey) == pytest.approx((cam.cx, cam.cy))
    assert a == pytest.approx(b) and a == pytest.approx(cam.focal_px * math.tan(math.asin(50 / 300)))
    # an off-axis sphere: an ellipse elongated along the radial direction
    (_, _), (a, b), ang = conic_to_ellipse(sphere_conic(cam, np.array([80.0, 0.0, 300.0]), 50.0))
    assert a > b and (ang < 1e-6 or abs(ang - 180) < 1e-6)
    # angles stay exact and finite at 0 and 180 deg, where arccos of a rounded dot product fails
    v = np.array([0.0, 0.0, 1.0])
    w = np.array([1e-9, 0.0, 1.0])
    w /= np.linalg.norm(w)
    assert angle_between(v, w) == pytest.approx(1e-9, rel=1e-6)
    assert angle_between(v, -v) == pytest.approx(math.pi)


def test_lens_distortion_is_modelled(tmp_path):
    """A barrel-distorted camera (k1 = -0.15): with the session's coefficients the 3D centres hold."""
    from dataclasses import replace

    from acquire.session import read_session, write_session
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    folder = tmp_path / "dist"
    s = plan_session(folder, radii_mm=(40, 20), darks=0)
    s = replace(s, camera=replace(s.camera, distortion=(-0.15, 0.02, 0.0, 0.0, 0.0)))
    write_session(s)
    s = read_session(folder)
    run_capture(make_sim_rig(s, SimConfig(width_px=800, seed=4, off_axis_mm=35.0)), s)
    truth = {t["id"]: t for t in load_truth(folder)["spheres"]}
    res = calibrate_session(folder)
    for sp in res.spheres:
        # measured: 0.16 mm worst with the coefficients; ignoring them: 1.5 mm
        assert np.linalg.norm(sp.fit.centre_mm - truth[sp.spec.id]["centre_mm"]) < 0.6
    write_session(replace(s, camera=replace(s.camera, distortion=None)))
    wrong = calibrate_session(folder)
    worst = max(np.linalg.norm(sp.fit.centre_mm - truth[sp.spec.id]["centre_mm"]) for sp in wrong.spheres)
    assert worst > 1.0
