"""The sphere centre's stated uncertainty and the geometry_uncertain warning (issues 13 and 15).

Tolerance (issue 15): each sphere's centre within 0.3 mm of the truth, or a ``geometry_uncertain``
warning naming that sphere and what to do. ``SphereFit.centre_stderr_mm`` is the jackknife over 12
sectors of the outline combined with the half-range of the limb model's alternatives
(``calibrate.silhouette.LIMB_ALTERNATIVES``); figures: bench/bench_geometry.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from acquire.sim.truth import load_truth
from calibrate import qa, silhouette
from calibrate.pipeline import calibrate_session
from core.optics import PinholeCamera, conic_to_ellipse, sphere_conic
from tests.calibrate.conftest import clean_session

TOL_MM = 0.3


def _errors(folder, res):
    truth = {s["id"]: np.asarray(s["centre_mm"]) for s in load_truth(folder)["spheres"]}
    return {s.spec.id: float(np.linalg.norm(np.asarray(s.fit.centre_mm) - truth[s.spec.id])) for s in res.spheres}


def test_defocus_and_cup_at_640px_calibrate_within_tolerance_or_say_so(tmp_path):
    """Issue 15's silent failure: 4 px of defocus and a dark cup hiding 15 % of each outline at 640 px
    left the 25 mm sphere 0.66-0.9 mm off without a word. Measured (seed 4): r40 0.070 mm (stated
    uncertainty 0.16 mm, silent), r25 0.33 mm (0.33 mm, warned), r15 0.064 mm (0.35 mm, warned); with the
    limb model's fixed lit profile 0.081 (0.15), 0.90 (0.32) and 1.20 mm (0.43), 2.8 sigma. Each
    sphere is within 0.3 mm or warned about, the warning names the sphere, its value is its stated
    uncertainty (above the 0.3 mm limit) and it says to refocus; a warned sphere's error is within 3
    of its stated uncertainties (measured at most 1.0)."""
    folder = clean_session(tmp_path / "s", 640, "wax", (40, 25, 15), seed=4, defocus_px=4.0, support_cover=0.15)
    res = calibrate_session(folder)
    err = _errors(folder, res)
    warned = {w.sphere: w for w in res.warnings if w.code == "geometry_uncertain"}
    for s in res.spheres:
        if s.spec.id not in warned:
            assert err[s.spec.id] < TOL_MM, (s.spec.id, err, res.warnings)
            continue
        w = warned[s.spec.id]
        assert w.limit == TOL_MM and w.value == pytest.approx(s.fit.centre_stderr_mm) and w.value > TOL_MM
        assert "refocus" in str(w) and "uncertain by" in str(w), str(w)
        assert err[s.spec.id] < 3.0 * s.fit.centre_stderr_mm, (s.spec.id, err, s.fit.centre_stderr_mm)
    assert {"r25", "r15"} <= set(warned), (err, res.warnings)      # the two spheres that are off
    assert err["r40"] < TOL_MM


def test_check_geometry_needs_a_cause_and_says_what_to_do():
    # below the tolerance: silent, whatever the cause
    assert qa.check_geometry(0.25, where="s", sphere="r25", occluded=True, edge_width_px=5.0) == []
    # above it on a sharp, unhidden outline whose parts only scatter (noise): left to the stated uncertainty
    assert qa.check_geometry(0.5, where="s", sphere="r15", limb_stderr_mm=0.1) == []
    w = qa.check_geometry(0.5, where="s", sphere="r15", occluded=True, limb_stderr_mm=0.1)[0]
    assert (w.code, w.sphere, w.value, w.limit) == ("geometry_uncertain", "r15", 0.5, 0.3)
    assert "rotate the cup" in str(w) and "0.49 mm" in str(w)        # the parts' share: sqrt(0.5^2 - 0.1^2)
    # the whole uncertainty summary.json states (edge term included) is quoted beside the evidence, not instead
    stated = qa.check_geometry(0.5, where="s", occluded=True, limb_stderr_mm=0.1, stated_mm=0.73)[0]
    assert "as summary.json states it, 0.73 mm" in str(stated) and stated.value == 0.5
    assert "summary.json states" not in str(w)
    assert "refocus" in str(qa.check_geometry(0.4, where="s", edge_width_px=4.8)[0])
    limb = qa.check_geometry(0.4, where="s", limb_stderr_mm=0.35, radius_px=44.0)[0]
    assert "photograph it larger" in str(limb) and "44 px" in str(limb)
    # an uncertainty that could not be measured (too few edge points to jackknife) is never silent
    unknown = qa.check_geometry(float("inf"), where="s", sphere="r15")
    assert len(unknown) == 1 and "too few edge points" in str(unknown[0])
    assert qa.check_geometry(float("nan"), where="s")[0].code == "geometry_uncertain"


def test_the_jackknife_uses_fewer_sectors_on_a_short_outline_never_zero():
    # 20 edge points (the fit accepts 12): 5 sectors of 4, a finite, positive spread; 11 points: infinite
    cam = PinholeCamera.from_sensor(width_px=640, height_px=427, sensor_width_mm=23.5, focal_length_mm=50.0)
    centre = np.array([3.0, -2.0, 400.0])
    conic = sphere_conic(cam, centre, 20.0)
    (cx, cy), (a, b), ang = conic_to_ellipse(conic)
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 2 * np.pi, 20))
    pts = np.stack([cx + a * np.cos(t), cy + a * np.sin(t)], axis=1) + rng.normal(0, 0.1, (20, 2))
    se = silhouette._jackknife_centre_stderr(cam, pts, 20.0, centre)
    assert np.isfinite(se) and se > 0
    assert silhouette._jackknife_centre_stderr(cam, pts[:11], 20.0, centre) == np.inf


def test_mc_wax_forward_at_640px_within_tolerance_or_stated_as_not_placed(tmp_path):
    """Monte Carlo physics (forward-scattering wax, g 0.8), one light at 90 deg, 640 px, 40 and 25 mm: each
    centre within the issue's 0.3 mm, or stated too uncertain for it (two standard uncertainties of the
    distance above 0.3 mm: the report's beta section names it, "Not placed to 0.3 mm"), and within 2 stated
    sigma either way; no geometry warning (a clean session). Measured (seed 4): r40 0.016 mm (stated 0.085),
    r25 0.088 mm (0.118), both within 0.3 mm. With the limb model's fixed lit profile they were 0.280 mm
    (0.176) and 0.355 mm (0.242), the 25 mm sphere named as not placed; on the simulator's first, bin-by-bin
    field 0.178 / 0.154 mm."""
    folder = tmp_path / "s"
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    s = plan_session(folder, radii_mm=(40, 25), darks=1, exposures_s=(0.25,))
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=640, seed=4, physics="mc", mc_medium="wax_forward")),
                       s).status == "complete"
    res = calibrate_session(folder)
    err = _errors(folder, res)
    for sp in res.spheres:
        stated = float(np.hypot(sp.fit.depth_stderr_mm, sp.fit.lateral_stderr_mm))
        assert err[sp.spec.id] < TOL_MM or 2 * sp.fit.depth_stderr_mm > TOL_MM, (sp.spec.id, err, stated)
        assert err[sp.spec.id] <= 2 * stated, (sp.spec.id, err, stated)
    assert err["r40"] < TOL_MM, err
    assert not [w for w in res.warnings if w.code == "geometry_uncertain"], res.warnings


def test_image_profile_recovers_the_exitance_it_was_rendered_with():
    """``image_profile`` (the limb model's optional own-image lit profile) on a noiseless render of a
    known exitance M(theta) = max(cos theta, 0)^1.5 + 0.05 through the exit Fresnel law: within 1 % of
    the peak over 30-180 deg (measured 0.37 %), the scale being the render's T(0) / pi. Below ~25 deg
    (seen only beyond 75 deg of view, with the light at 90 deg) it is held flat: 3 % low at 20 deg,
    12 % at 0 deg."""
    from core.fresnel import fresnel_transmittance
    from core.optics import PinholeCamera
    from core.radiance import SphereRadiance
    from core.render import render_sphere
    from calibrate.silhouette import image_profile

    cam = PinholeCamera.from_sensor(width_px=640, height_px=456, sensor_width_mm=23.4, focal_length_mm=34.0)
    t = np.linspace(0.0, np.pi, 181)
    m = np.maximum(np.cos(t), 0.0) ** 1.5 + 0.05
    model = SphereRadiance(t, m[:, None] * np.ones(3), 1.44, "fresnel")
    centre, light = np.array([0.0, 0.0, 320.0]), np.array([-1.0, 0.0, 0.0])
    img = render_sphere(cam, centre_mm=centre, radius_mm=25.0, light_dir=light, model=model)[..., 1]
    th, prof = image_profile(img, cam, centre, 25.0, light, 1.44)
    scale = fresnel_transmittance(1.0, 1.44) / np.pi
    sel = th >= np.radians(30)
    assert np.max(np.abs(prof[sel] / scale - np.interp(th[sel], t, m))) < 0.01


def _limb_model_render(radius_mm, light, background=0.0, noise=1e-4, seed=1):
    """A noiseless-but-for-``noise`` render of the limb model's own law (max(cos theta, 0) + 0.03 through
    the exit Fresnel law at 1.44) at 640 px, a grey ``background`` (a fraction of the peak) behind it."""
    from core.radiance import SphereRadiance
    from core.render import render_sphere

    cam = PinholeCamera.from_sensor(width_px=640, height_px=456, sensor_width_mm=23.4, focal_length_mm=34.0)
    t = np.linspace(0.0, np.pi, 181)
    model = SphereRadiance(t, (np.maximum(np.cos(t), 0.0) + 0.03)[:, None] * np.ones(3), 1.44, "fresnel")
    centre = np.array([3.0, -2.0, 320.0])
    img = render_sphere(cam, centre_mm=centre, radius_mm=radius_mm, light_dir=light, model=model)[..., 1]
    ys, xs = np.mgrid[0:cam.height_px, 0:cam.width_px].astype(np.float64)
    ang = np.arccos(np.clip(cam.rays(xs, ys) @ (centre / np.linalg.norm(centre)), -1.0, 1.0))
    cov = np.clip(0.5 + (np.arcsin(radius_mm / np.linalg.norm(centre)) - ang) * cam.focal_px, 0.0, 1.0)
    peak = float(img.max())
    img = img + background * peak * (1.0 - cov) + np.random.default_rng(seed).normal(0.0, noise * peak, img.shape)
    return cam, centre, img.astype(np.float32)


@pytest.mark.parametrize("radius, tol", [(25.0, 0.1), (15.0, 0.2)])
def test_a_grey_background_is_modelled_where_the_image_reads_it(radius, tol, monkeypatch):
    """The limb model's own law rendered with a background at 1.5 % of the peak behind it, light at 90 deg,
    640 px: the corrected centre within 0.1 mm (25 mm sphere) and 0.2 mm (15 mm), with the fixed lit
    profile and with the image's (measured 0.046 / 0.047 and 0.110 / 0.150 mm). Before, with the sphere's
    level less the background and the model's level a band's median, the fixed law itself was 0.6-0.8 mm
    off its own render: the modelled background was 4-9 % off, and where the dim limb comes near the
    background the step's moment swings with it."""
    light = np.array([-1.0, 0.0, 0.0])
    cam, centre, img = _limb_model_render(radius, light, background=0.015)
    for profile in ("fixed", "image"):
        monkeypatch.setattr(silhouette, "LIMB_PROFILE", profile)
        fit = silhouette.fit_sphere_silhouette(img, cam, radius, light_direction=light, limb_uncertainty=False)
        assert np.linalg.norm(fit.centre_mm - centre) < tol, (profile, fit.centre_mm - centre)


def test_a_dark_side_darker_than_the_background_is_an_edge_of_the_other_sign():
    """Skin-like: the dark side (glow 0.03 of the peak, less at the grazing limb) in front of a background at
    15 % of the peak is darker than it. Its outline is a step of the other sign and is kept (before, a step
    had to fall outwards, and none of these was): of the edge points, more than 30 % lie on the unlit side
    (measured 61 %), and the centre is within 0.1 mm (measured 0.014 mm)."""
    light = np.array([-1.0, 0.0, 0.0])
    cam, centre, img = _limb_model_render(25.0, light, background=0.15)
    fit = silhouette.fit_sphere_silhouette(img, cam, 25.0, light_direction=light)
    away = fit.edge_points_px[:, 0] > fit.ellipse_centre_px[0] + 5.0      # the light comes from -x
    assert away.mean() > 0.3, away.mean()
    assert np.linalg.norm(fit.centre_mm - centre) < 0.1, fit.centre_mm - centre


def test_image_profile_carries_the_lit_side_beyond_its_bins():
    """The light 5 deg from the camera: the outline is the terminator (theta 85-95 deg), which the image
    shows only beyond 75 deg of view. Beyond its last bin the profile follows the lit side's
    cos theta + 0.03 from that bin, not held flat: at 90 deg it is below half its value at 70 deg (the
    rendered law: 0.03 / (cos 70 + 0.03) = 0.08; measured 0.084). Held flat, the dipole's centres came
    out 0.8-1.6 mm off (test_stability_geometry)."""
    from calibrate.silhouette import image_profile

    light = np.array([-np.sin(np.radians(5.0)), 0.0, -np.cos(np.radians(5.0))])
    cam, centre, img = _limb_model_render(25.0, light, noise=0.0)
    th, prof = image_profile(img, cam, centre, 25.0, light, 1.44)
    at = {d: float(np.interp(np.radians(d), th, prof)) for d in (70.0, 90.0, 120.0)}
    assert at[90.0] < 0.5 * at[70.0], at
    assert at[120.0] <= at[90.0] and np.all(prof >= 0.0) and np.all(np.isfinite(prof)), at
