"""Stability of the calibration on extreme geometry (issue 7), and geometry properties (hypothesis).

Each case states what it must give: a number within a tolerance, a named warning, or a clear
UserError; none may give NaN, a crash or a silent wrong number. Simulated sessions are small
(320-640 px) so the whole file stays within a few tens of seconds.

Profile error is ``acquire.sim.truth.row_errors``: the relative RMS of each sphere's phi = 0 row
over its measured theta range against the simulator's truth, one global scale for all rows.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from core.errors import UserError
from core.optics import PinholeCamera, angle_between, conic_to_ellipse, intersect_sphere, sphere_conic
from acquire.plan import light_direction_from_angle
from acquire.sim.truth import row_errors
from app.calibrate_cli import main as calibrate_main
from calibrate.pipeline import CalibrationResult, calibrate_session
from tests.conftest import load_truth, make_sim_session, user_error_line

PHI_MAX_DEG = 80.0        # CalibrationOptions' default: bins seen more obliquely are not used
BIN_DEG = 1.0             # CalibrationOptions' default theta bin


# --------------------------------------------------------------------------- helpers
def _truth_by_id(folder: Path) -> dict:
    return {s["id"]: s for s in load_truth(folder)["spheres"]}


def _row_errors(folder: Path, result: CalibrationResult) -> dict[str, float]:
    return row_errors(load_truth(folder), result)


def _assert_finite(result: CalibrationResult) -> None:
    for s in result.spheres:
        assert np.all(np.isfinite(s.fit.centre_mm)) and math.isfinite(s.fit.beta_rad), s.spec.id
        assert np.all(np.isfinite(s.profile.corrected)) and np.all(s.profile.corrected >= 0), s.spec.id
        assert np.all(np.isfinite(s.profile.stderr)), s.spec.id
        assert all(math.isfinite(v) for v in s.theta_measured_deg), s.spec.id


def _truth_camera(folder: Path) -> PinholeCamera:
    t = load_truth(folder)
    w, h = t["image_size_px"]
    return PinholeCamera(int(w), int(h), float(t["focal_px"]), *map(float, t["principal_point_px"]))


def _geometric_theta_range(folder: Path, sphere_id: str, light_dir, *, phi_max_deg=PHI_MAX_DEG) -> tuple[float, float]:
    """(min, max) theta (deg) over the true sphere's visible pixels seen at phi <= phi_max."""
    cam = _truth_camera(folder)
    t = _truth_by_id(folder)[sphere_id]
    (ex, ey), (a, _), _ = t["ellipse"]["centre_px"], t["ellipse"]["axes_px"], None
    ys, xs = np.mgrid[max(int(ey - a - 2), 0):min(int(ey + a + 3), cam.height_px),
                      max(int(ex - a - 2), 0):min(int(ex + a + 3), cam.width_px)]
    rays = cam.rays(xs.astype(float), ys.astype(float))
    hit, n = intersect_sphere(rays, t["centre_mm"], t["radius_mm"])
    ok = np.isfinite(hit)
    ld = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
    theta = np.degrees(angle_between(n[ok], np.broadcast_to(ld, n[ok].shape)))
    phi = np.degrees(angle_between(n[ok], -rays[ok]))
    theta = theta[phi <= phi_max_deg]
    return float(theta.min()), float(theta.max())


def _fails_cleanly(folder: Path, capsys, *expected: str) -> str:
    """The CLI exits 1 with one message containing ``expected``, no traceback."""
    return user_error_line(calibrate_main([str(folder), "-q", "--no-report"]), capsys, *expected)


# --------------------------------------------------------------------------- strong perspective
def test_far_off_axis_spheres_keep_their_geometry_and_are_flagged(tmp_path):
    """14 and 18 deg off the optical axis at 320 mm: the silhouettes are ellipses (3-5 % elongated).

    Must give: 3D centre within 0.8 mm, beta within 0.03 deg, profile rows within 2.5 %, and the
    named warning 'off the optical axis' for the 18 deg sphere only (limit 15 deg).
    Measured: centre 0.41 / 0.65 mm, profile 0.7 / 0.4 %.
    """
    folder = make_sim_session(tmp_path / "s", radii=(30, 15), width_px=640, darks=0,
                              centres_mm={"r30": [70.0, 40.0, 320.0], "r15": [88.0, 54.0, 320.0]})
    truth = _truth_by_id(folder)
    for sid in ("r30", "r15"):                            # the premise: strong perspective
        a, b = truth[sid]["ellipse"]["axes_px"]
        assert a / b > 1.025
    res = calibrate_session(folder)
    _assert_finite(res)
    for s in res.spheres:
        t = truth[s.spec.id]
        assert np.linalg.norm(s.fit.centre_mm - t["centre_mm"]) < 0.8, s.spec.id
        assert abs(math.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.03, s.spec.id
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.025, (sid, e)
    off = [w for w in res.warnings if "off the optical axis" in w]
    assert len(off) == 1 and "r15_" in off[0] and "limit 15 deg" in off[0], res.warnings


def test_sphere_nearly_filling_the_frame(tmp_path):
    """A 50 mm sphere at 226 mm fills 92 % of the frame height (210 px radius on 456 rows).

    Must give: centre within 0.5 mm, profile within 2 %, and the named warning that the fitted
    distance is 25 % from the session's nominal 300 mm (it is: the sphere was put closer).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=640, darks=0,
                              centres_mm={"r50": [0.0, 0.0, 226.0]})
    t = _truth_by_id(folder)["r50"]
    h = load_truth(folder)["image_size_px"][1]
    assert 2 * t["ellipse"]["axes_px"][0] > 0.9 * h
    res = calibrate_session(folder)
    _assert_finite(res)
    s = res.spheres[0]
    assert np.linalg.norm(s.fit.centre_mm - t["centre_mm"]) < 0.5
    assert abs(math.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.03
    assert _row_errors(folder, res)["r50"] < 0.02
    assert any("fitted distance" in w and "nominal 300 mm" in w for w in res.warnings), res.warnings


def test_tiny_sphere_below_20_px(tmp_path, capsys):
    """A 15 mm sphere at 800 mm: 17 px radius.

    Beside a normal sphere it must give its distance within 1 %, beta within 0.02 deg, its profile
    within 3 % and the named warning 'too few pixels' (measured: 0.5 %, 1.0 %). Alone, nothing is
    left to fit the view falloff: a clear UserError (exit 1, no traceback).
    """
    folder = make_sim_session(tmp_path / "pair", radii=(50, 15), width_px=640, darks=0,
                              centres_mm={"r15": [0.0, 0.0, 800.0]})
    t = _truth_by_id(folder)["r15"]
    assert t["ellipse"]["axes_px"][0] < 20
    res = calibrate_session(folder)
    _assert_finite(res)
    s = next(s for s in res.spheres if s.spec.id == "r15")
    assert abs(s.fit.distance_mm / t["distance_mm"] - 1) < 0.01
    assert abs(math.degrees(s.fit.beta_rad) - t["beta_deg"]) < 0.02
    assert _row_errors(folder, res)["r15"] < 0.03
    assert any("sphere r15: too few pixels" in w for w in res.warnings), res.warnings

    alone = make_sim_session(tmp_path / "alone", radii=(15,), width_px=640, darks=0,
                             centres_mm={"r15": [0.0, 0.0, 800.0]})
    try:
        res = calibrate_session(alone)
    except UserError as exc:
        assert "cannot fit the view falloff" in exc.what, exc.message()
        _fails_cleanly(alone, capsys, "session.toml", "cannot fit the view falloff")
    else:   # what issue 7 asks for instead (see test_stability_numerics): the paper's c, with a warning
        _assert_finite(res)
        assert any("93.32" in w or "paper" in w for w in res.warnings), res.warnings


# --------------------------------------------------------------------------- occlusion
def _occlude(folder: Path, sphere_id: str, *, fraction: float, seed: int = 0) -> None:
    """Overwrite the bottom ``fraction`` of a sphere's diameter in its DNG with background-level values.

    What a dark object (a holder, a finger) in front of the sphere does: black level + dark
    current + read noise, rewritten as a real DNG through the simulator's writer.
    """
    import tifffile

    from acquire.sim.dng import write_dng
    from acquire.sim.render import Sensor

    t = _truth_by_id(folder)[sphere_id]
    (cx, cy), (a, _) = t["ellipse"]["centre_px"], t["ellipse"]["axes_px"]
    sensor = Sensor()
    for p in sorted((folder / "raw").glob(f"{sphere_id}_*.dng")):
        mosaic = tifffile.imread(p)
        rows = np.arange(mosaic.shape[0])[:, None]
        occ = np.broadcast_to(rows > cy + (1 - 2 * fraction) * a, mosaic.shape)
        bg = np.rint(sensor.black_level_dn + 1.0 + np.random.default_rng(seed).normal(0.0, sensor.read_noise_dn,
                                                                                        mosaic.shape))
        write_dng(p, np.where(occ, bg, mosaic).astype(np.uint16), black_level=sensor.black_level_dn,
                  white_level=sensor.white_level_dn, as_shot_neutral=sensor.as_shot_neutral, exposure_s=0.25,
                  iso=100)
    # as if the occluder had been there at capture: the journal records the files as they now are
    # (calibrate refuses a RAW whose size or sha256 differs from its journal record)
    import json

    from acquire.journal import file_sha256
    j = folder / "journal.jsonl"
    recs = [json.loads(line) for line in j.read_text().splitlines()]
    for r in recs:
        f = folder / r["file"]
        r.update(bytes=f.stat().st_size, sha256=file_sha256(f))
    j.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))


@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    folder = make_sim_session(tmp_path_factory.mktemp("occ") / "s", radii=(50, 30), width_px=640, darks=0, seed=9)
    _occlude(folder, "r50", fraction=0.25)
    return folder, calibrate_session(folder)


def test_partial_occlusion_keeps_the_geometry(occluded):
    """The bottom quarter of the 50 mm sphere hidden: the visible arc still fixes the sphere.

    Must give: 3D centre within 0.5 mm and beta within 0.02 deg (measured 0.18 mm, 0.002 deg),
    finite profiles; the other sphere unaffected (profile within 2 %).
    """
    folder, res = occluded
    truth = _truth_by_id(folder)
    _assert_finite(res)
    s = next(s for s in res.spheres if s.spec.id == "r50")
    assert np.linalg.norm(s.fit.centre_mm - truth["r50"]["centre_mm"]) < 0.5
    assert abs(math.degrees(s.fit.beta_rad) - truth["r50"]["beta_deg"]) < 0.02
    assert s.fit.arc_fraction < 0.6                        # the fit saw only part of the outline
    assert _row_errors(folder, res)["r30"] < 0.02


def test_partial_occlusion_is_not_a_silent_wrong_profile(occluded):
    """Must give: the occluded sphere's profile within 2 % of the truth, or a named warning
    (occlusion / outline / silhouette / background inside the sphere)."""
    folder, res = occluded
    err = _row_errors(folder, res)["r50"]
    named = [w for w in res.warnings if "r50" in w and any(k in str(w).lower() for k in
                                                           ("occlu", "outline", "silhouette", "background"))]
    assert err < 0.02 or named, (err, res.warnings)


# --------------------------------------------------------------------------- frame edge
def _centre_y_for_gap(gap_px: float, *, radius_mm=50.0, z_mm=320.0, width_px=320) -> float:
    """The centre height y (mm, +y down, so negative: up) at which the silhouette's top sits ``gap_px`` below row 0."""
    from scipy.optimize import brentq

    from acquire.plan import plan_session
    from acquire.sim.rig import SimConfig, sim_camera_model

    cam = sim_camera_model(plan_session(Path("/nonexistent"), radii_mm=(radius_mm,)), SimConfig(width_px=width_px))

    def top(y_mm):
        (_, ey), (a, _), _ = conic_to_ellipse(sphere_conic(cam, [0.0, -y_mm, z_mm], radius_mm))
        return (ey - a) - gap_px
    return -float(brentq(top, 0.0, 60.0))


@pytest.mark.parametrize("gap_px", [0.8, 1.5])
def test_silhouette_touching_the_frame_edge_is_rejected(tmp_path, capsys, gap_px):
    """Silhouette top within the 2 px edge margin of row 0 (not cut off, just touching).

    Must give: a UserError naming the sphere and 'touches the frame edge' (exit 1, no traceback).
    """
    y = _centre_y_for_gap(gap_px)
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=320, darks=0, centres_mm={"r50": [0.0, y, 320.0]})
    with pytest.raises(UserError, match="sphere r50: .*touches the frame edge"):
        calibrate_session(folder)
    _fails_cleanly(folder, capsys, "r50_cross_250ms.dng", "sphere r50", "touches the frame edge")


def test_silhouette_clear_of_the_frame_edge_is_accepted(tmp_path):
    """The same sphere 8 px clear of the top row: accepted, centre within 0.5 mm."""
    y = _centre_y_for_gap(8.0)
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=320, darks=0, centres_mm={"r50": [0.0, y, 320.0]})
    res = calibrate_session(folder)
    _assert_finite(res)
    assert np.linalg.norm(res.spheres[0].fit.centre_mm - _truth_by_id(folder)["r50"]["centre_mm"]) < 0.5


# --------------------------------------------------------------------------- light direction
def _check_theta_range(folder: Path, res: CalibrationResult, angle_deg: float) -> None:
    """theta_measured_deg lies inside what the geometry allows and inside paper eq. 2 generalised.

    With the light at angle a from the camera direction, the visible cap (half-angle 90 - beta
    about the view axis) holds theta in [max(0, a - (90 - beta)), min(180, a + (90 - beta))];
    pixels seen beyond phi_max narrow it further.
    """
    ld = light_direction_from_angle(angle_deg)
    truth = _truth_by_id(folder)
    for s in res.spheres:
        beta = truth[s.spec.id]["beta_deg"]
        lo, hi = s.theta_measured_deg
        g_lo, g_hi = _geometric_theta_range(folder, s.spec.id, ld)
        assert g_lo - BIN_DEG <= lo < hi <= g_hi + BIN_DEG, (s.spec.id, (lo, hi), (g_lo, g_hi))
        assert max(0.0, angle_deg - (90 - beta)) - BIN_DEG <= lo, (s.spec.id, lo)
        assert hi <= min(180.0, angle_deg + (90 - beta)) + BIN_DEG, (s.spec.id, hi)
        # the measured flags agree with the span
        m = s.profile.measured
        assert s.profile.theta_deg[m].min() >= lo and s.profile.theta_deg[m].max() <= hi


def test_light_nearly_along_the_view_axis(tmp_path):
    """Light 5 deg from the camera: theta = phi nearly everywhere; the lit pole is seen head-on.

    Must give: theta_measured from about 0 up to at most a + 90 - beta (about 86 deg for r50),
    consistent with the visible geometry; beta within 0.03 deg; profile rows within 2 %
    (measured 0.93 / 1.05 %; 0.8 / 1.0 % with the limb model's fixed lit profile; with the image's held
    flat beyond its bins, 1.8 / 2.2 %, the centres 0.8 / 1.6 mm off); finite everywhere.
    """
    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=0,
                              light_direction=light_direction_from_angle(5.0))
    res = calibrate_session(folder)
    _assert_finite(res)
    _check_theta_range(folder, res, 5.0)
    truth = _truth_by_id(folder)
    for s in res.spheres:
        assert s.theta_measured_deg[0] <= 2.0                  # the pole facing the light is measured
        assert s.theta_measured_deg[1] >= 60.0
        assert abs(math.degrees(s.fit.beta_rad) - truth[s.spec.id]["beta_deg"]) < 0.03
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.02, (sid, e)


def test_light_behind_the_sphere(tmp_path):
    """Light 150 deg from the camera: only theta above about 70 deg faces the camera.

    Must give: theta_measured inside [a - (90 - beta), 180] and consistent with the geometry,
    reaching 180 deg; profile rows within 3 % over it (measured 2.0 / 2.1 %, the centres 0.04 / 0.07 mm off;
    with the limb model's fixed lit profile 1.3 / 1.9 % with the centres 0.84 / 0.72 mm off: the rows with
    the true geometry read 2.1 / 2.1 %); the LUT marks
    the unseen lit side as filled, not measured.
    """
    from lut.build import MASK_MEASURED
    from app.calibrate_job import build_products

    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=0,
                              light_direction=light_direction_from_angle(150.0))
    res = calibrate_session(folder)
    _assert_finite(res)
    _check_theta_range(folder, res, 150.0)
    for s in res.spheres:
        assert s.theta_measured_deg[0] >= 60.0 and s.theta_measured_deg[1] >= 179.0
    for sid, e in _row_errors(folder, res).items():
        assert e < 0.03, (sid, e)
    built = build_products(res).built
    theta = np.degrees(built.lut.theta_centres_rad())
    k = built.lut.kappa_centres_per_mm()
    row = int(np.argmin(np.abs(k - 1 / 30)))
    lo = max(s.theta_measured_deg[0] for s in res.spheres)
    assert not np.any(built.mask[row, theta < lo - 1] == MASK_MEASURED)


def test_light_nearly_opposite_the_view_is_a_clear_error(tmp_path, capsys):
    """Light 175 deg from the camera (back-lit): at 0.25 s the silhouette has almost no step.

    Must give: a UserError naming the sphere and saying it is too dark (exit 1, no traceback).
    """
    folder = make_sim_session(tmp_path / "s", radii=(50,), width_px=640, darks=0,
                              light_direction=light_direction_from_angle(175.0))
    with pytest.raises(UserError, match="sphere r50: .*too dark"):
        calibrate_session(folder)
    _fails_cleanly(folder, capsys, "sphere r50", "usable edge points")


# --------------------------------------------------------------------------- properties (hypothesis)
CAMERAS = st.builds(
    lambda w, f, dx, dy: PinholeCamera(w, int(w * 0.7), f, (w - 1) / 2 + dx, (w * 0.7 - 1) / 2 + dy),
    st.integers(320, 6000), st.floats(300.0, 12000.0), st.floats(-30.0, 30.0), st.floats(-30.0, 30.0))


@settings(max_examples=150, deadline=None)
@given(cam=CAMERAS, u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), depth=st.floats(1.0, 1e5))
def test_rays_and_project_round_trip(cam, u, v, depth):
    """project(t * rays(x, y)) = (x, y) to 1e-6 px for any depth t; rays are unit vectors."""
    x, y = u * (cam.width_px - 1), v * (cam.height_px - 1)
    r = cam.rays(np.array(x), np.array(y))
    assert np.linalg.norm(r) == pytest.approx(1.0, abs=1e-12)
    assert r[2] > 0
    back = cam.project(depth * r)
    assert np.allclose(back, [x, y], atol=1e-6, rtol=0)


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.05, 0.95), v=st.floats(0.05, 0.95), k1=st.floats(-0.2, 0.1))
def test_rays_and_project_round_trip_with_distortion(u, v, k1):
    """With OpenCV radial distortion (k1 in -0.2..0.1) the round trip holds to 1e-4 px."""
    cam = PinholeCamera.from_sensor(width_px=800, height_px=570, sensor_width_mm=23.4, focal_length_mm=34.0,
                                    distortion=(k1, 0.01, 0.0, 0.0, 0.0))
    x, y = u * 799, v * 569
    back = cam.project(200.0 * cam.rays(np.array([x]), np.array([y])))
    assert np.allclose(back[0], [x, y], atol=1e-4, rtol=0)


@settings(max_examples=150, deadline=None)
@given(cam=CAMERAS, x=st.floats(-0.5, 0.5), y=st.floats(-0.35, 0.35), z=st.floats(150.0, 3000.0),
       rel_r=st.floats(0.01, 0.5))
def test_sphere_conic_matches_the_projected_silhouette(cam, x, y, z, rel_r):
    """conic_to_ellipse(sphere_conic) is the image of the tangent cone, at any position.

    The silhouette is traced independently: rays at the half-angle beta = asin(r / d) about the
    sphere's direction, projected. Every traced point must lie on the ellipse (its normalised
    implicit value within 1e-7), the sphere centre's image must lie inside it, and the ellipse
    centre differs from it by the perspective shift (the ellipse is elongated radially).
    """
    c = np.array([x * z, y * z, z])
    r = rel_r * np.linalg.norm(c)
    d = np.linalg.norm(c)
    assume(r < 0.9 * d)
    beta = math.asin(r / d)
    u = c / d
    e1 = np.cross(u, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    psi = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    w = math.cos(beta) * u + math.sin(beta) * (np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2)
    assume(np.all(w[:, 2] > 0.05))                          # the whole cone in front of the camera
    pts = cam.project(w)
    (ex, ey), (a, b), ang = conic_to_ellipse(sphere_conic(cam, c, r))
    assert a >= b > 0 and math.isfinite(ang)
    t = math.radians(ang)
    dx, dy = pts[:, 0] - ex, pts[:, 1] - ey
    p = dx * math.cos(t) + dy * math.sin(t)
    q = -dx * math.sin(t) + dy * math.cos(t)
    assert np.allclose((p / a) ** 2 + (q / b) ** 2, 1.0, atol=1e-7)
    pc = cam.project(c) - [ex, ey]
    pp = pc[0] * math.cos(t) + pc[1] * math.sin(t)
    qq = -pc[0] * math.sin(t) + pc[1] * math.cos(t)
    assert (pp / a) ** 2 + (qq / b) ** 2 < 1.0


@settings(max_examples=200, deadline=None)
@given(a=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), delta=st.floats(1e-12, 1e-2),
       scale=st.sampled_from([1.0, 1.0 + 2 ** -52, 1.0 - 2 ** -53, 1.0 + 4e-16]))
def test_angle_between_near_zero_and_pi(a, delta, scale):
    """Vectors a small angle delta apart (dot product rounding to 1 or just beyond): angle_between
    gives delta to 1e-6 relative, and pi - delta for the opposite vector; never NaN."""
    a = np.array(a)
    assume(np.linalg.norm(a) > 0.1)
    a /= np.linalg.norm(a)
    perp = np.cross(a, [0.3, -0.5, 0.8])
    assume(np.linalg.norm(perp) > 0.1)
    perp /= np.linalg.norm(perp)
    b = (math.cos(delta) * a + math.sin(delta) * perp) * scale
    got = float(angle_between(a, b))
    assert got == pytest.approx(delta, rel=1e-6)
    opp = float(angle_between(a, -b))
    assert math.pi - opp == pytest.approx(delta, rel=1e-6)
