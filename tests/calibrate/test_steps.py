"""Each pure step of a calibration alone, on known truth (calibrate.steps, calibrate.warnings).

No session and no file: a sphere's image is made here in closed form (a ray, its hit on the
sphere, the normal), binned samples from a known profile and view falloff.
"""
from __future__ import annotations

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from core.errors import UserError
from core.optics import PinholeCamera
from calibrate.options import CalibrationOptions
from calibrate.profiles import bin_samples, fresnel_falloff, gaussian_falloff
from calibrate.silhouette import SphereFit
from calibrate.steps import (PixelAngles, build_profile, check_clipped, check_leak, check_view_model,
                             choose_view_model, pixel_angles, sample_sphere)
from calibrate.warnings import QaWarning, merge_warnings, messages, unique

HALF = PinholeCamera(320, 240, 400.0, 159.5, 119.5)
CENTRE = np.array([12.0, -8.0, 300.0])
RADIUS = 30.0
LIGHT = np.array([0.5, -0.3, -0.81])
LIGHT = LIGHT / np.linalg.norm(LIGHT)


def _fit(centre=CENTRE, radius=RADIUS) -> SphereFit:
    d = float(np.linalg.norm(centre))
    beta = float(np.arcsin(radius / d))
    a = HALF.focal_px * np.tan(beta)
    return SphereFit(centre_mm=centre, distance_mm=d, beta_rad=beta, ellipse_centre_px=tuple(HALF.project(centre)),
                     ellipse_axes_px=(a, a), ellipse_angle_deg=0.0, rms_px=0.0, edge_points_px=np.zeros((0, 2)),
                     arc_fraction=1.0, background=0.0, noise=1.0)


def _box(centre=CENTRE, radius=RADIUS):
    p = HALF.project(centre)
    a = HALF.focal_px * np.tan(np.arcsin(radius / np.linalg.norm(centre))) + 3
    return int(p[1] - a), int(p[1] + a), int(p[0] - a), int(p[0] + a)


def _closed_form(xs, ys, centre=CENTRE, radius=RADIUS, light=LIGHT):
    """theta, phi (radians) and a hit mask of the quads at (xs, ys): the pinhole ray through the quad,
    its nearer intersection with the sphere (the quadratic), the normal there."""
    d = np.stack([(xs - HALF.cx) / HALF.focal_px, (ys - HALF.cy) / HALF.focal_px, np.ones_like(xs, float)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    dc = d @ centre
    disc = dc ** 2 - centre @ centre + radius ** 2
    hit = disc >= 0
    t = dc - np.sqrt(np.maximum(disc, 0.0))
    n = (t[..., None] * d - centre) / radius
    theta = np.arccos(np.clip(n @ light, -1, 1))
    phi = np.arccos(np.clip(np.sum(n * -d, axis=-1), -1, 1))
    return theta, phi, hit


def _image(box, stride=1, profile=lambda t: 1.0 + np.cos(t)):
    """The strided box's radiance (rows, cols, 3): ``profile(theta)`` on the sphere, 0 beside it."""
    y0, y1, x0, x1 = box
    ys, xs = np.mgrid[y0:y1 + 1:stride, x0:x1 + 1:stride].astype(np.float64)
    theta, _, hit = _closed_form(xs, ys)
    rad = np.where(hit, profile(theta), 0.0)
    return np.repeat(rad[..., None], 3, axis=2)


# --------------------------------------------------------------------------- sampling a sphere
@pytest.mark.parametrize("stride", [1, 2])
def test_sampled_angles_are_the_closed_form_ones(stride):
    box = _box()
    s = sample_sphere(_image(box, stride), fit=_fit(), camera=HALF, box=box, radius_mm=RADIUS, light_direction=LIGHT,
                      margin_rad=1.0 / HALF.focal_px, stride=stride)
    a = s.angles
    assert isinstance(a, PixelAngles) and a.inside.shape == _image(box, stride).shape[:2]
    theta, phi, hit = _closed_form(a.xy[:, 0].astype(float), a.xy[:, 1].astype(float))
    assert hit.all()                                               # every sample is on the sphere
    assert np.abs(a.theta - theta).max() < 1e-9 and np.abs(a.phi - phi).max() < 1e-9
    # the samples cover the disc, less a one-pixel margin: its area in quads, to the rim's pixels
    r_px = HALF.focal_px * np.tan(_fit().beta_rad) - 1.0
    assert abs(a.theta.size * stride ** 2 / (np.pi * r_px ** 2) - 1) < 0.05
    # the values are the image's at those quads, the gray channel their mean
    assert np.allclose(s.values[:, 0], 1.0 + np.cos(a.theta)) and s.radiance.shape == (a.theta.size, 3)
    assert np.all(a.phi <= np.pi / 2 + 1e-9) and s.warnings == ()


def test_an_occluded_lit_side_is_left_out_and_said():
    box = _box()
    img = _image(box)
    y0, y1, x0, x1 = box
    img[:, : (x1 - x0) // 3] = 0.0                                 # a support in front of the left third
    s = sample_sphere(img, fit=_fit(), camera=HALF, box=box, radius_mm=RADIUS, light_direction=LIGHT,
                      margin_rad=1.0 / HALF.focal_px, where="shot.dng: sphere r30", sphere="r30")
    (w,) = s.warnings
    assert w.code == "occluded" and w.sphere == "r30" and w.value > w.limit == 0.01
    assert str(w).startswith("shot.dng: sphere r30: ") and "occluded" in w
    assert np.isnan(s.values[:, 0]).any() and not np.isnan(s.radiance).any()


def test_pixel_angles_take_keywords_only():
    with pytest.raises(TypeError):
        pixel_angles(HALF, _fit(), _box(), RADIUS, LIGHT, 0.0)


def test_clipped_pixels_warned_then_refused():
    assert check_clipped(np.zeros(1000, bool), limit=0.005, where="a.dng", sphere="r30") == []
    some = np.zeros(1000, bool)
    some[:20] = True
    (w,) = check_clipped(some, limit=0.005, where="a.dng", sphere="r30")
    assert (w.code, w.sphere, w.value, w.limit) == ("clipped", "r30", 0.02, 0.005)
    assert str(w) == "a.dng: 2.0% of sphere pixels clipped in every exposure (limit 0.5%); they are left out"
    with pytest.raises(UserError, match="60% of the sphere is clipped"):
        check_clipped(np.arange(1000) < 600, limit=0.005, where="a.dng", sphere="r30")


def test_the_leak_is_the_spheres_weighted_mean_against_its_limit_and_its_error():
    class Check:                                   # what check_leak reads of a PolarizationCheck
        def __init__(self, leak, se):
            self.leak, self.leak_stderr = leak, se

    assert check_leak([], leak_limit=0.01, lens_only=False, where="s.toml") == []
    assert check_leak([Check(0.005, 0.001), Check(0.008, 0.001)], leak_limit=0.01, lens_only=False, where="s") == []
    assert check_leak([Check(0.03, 0.02)], leak_limit=0.01, lens_only=False, where="s") == []   # not 3 sigma
    (w,) = check_leak([Check(0.02, 0.001), Check(0.04, 0.002)], leak_limit=0.01, lens_only=True, where="s.toml")
    assert w.code == "polarization_leak" and w.value == pytest.approx(0.024) and w.limit == 0.01
    assert str(w).startswith("s.toml: cross-polarization leak 2.40% +- 0.09%") and "lens only" in w


# --------------------------------------------------------------------------- choosing the view model
def _binned(falloff, n=300_000, seed=1, profile=lambda t: 1.5 + np.cos(t)):
    rng = np.random.default_rng(seed)
    theta, phi = rng.uniform(0.0, np.pi, n), rng.uniform(0.0, np.radians(80.0), n)
    tilt = rng.uniform(-1.0, 1.0, n)
    y = (profile(theta) * falloff(phi))[:, None]
    return (bin_samples(theta, phi, y, theta_bin_deg=1.0, phi_bin_deg=2.0),
            bin_samples(theta, phi, y, theta_bin_deg=1.0, phi_bin_deg=2.0, tilt=tilt, n_tilt=3))


def test_the_view_model_is_recovered_from_its_falloff():
    b, bt = _binned(lambda p: fresnel_falloff(p, eta=1.45))
    choice = choose_view_model(binned=[b], binned_tilt=[bt], swept=False, options=CalibrationOptions())
    assert choice.chosen == "fresnel" and abs(choice.falloff.params["eta"] - 1.45) < 0.01
    assert set(choice.fits) == {"gaussian", "fresnel"} and choice.warnings == ()
    assert choice.fits["gaussian"].warnings and choice.alternatives == ()   # a Gaussian cannot take it: not usable
    b, bt = _binned(lambda p: gaussian_falloff(p, c_deg=70.0, a=0.1))
    auto = choose_view_model(binned=[b], binned_tilt=[bt], swept=False, options=CalibrationOptions())
    assert auto.chosen == "gaussian" and auto.falloff.params["c_deg"] == pytest.approx(70.0, abs=0.1)
    assert auto.falloff.params["a"] == pytest.approx(0.1, abs=0.005)
    assert [a["model"] for a in auto.alternatives] == ["fresnel"]           # the other usable model, for the terms
    assert "fresnel-tilt" in choose_view_model(binned=[b], binned_tilt=[bt], swept=True,
                                               options=CalibrationOptions()).fits     # offered with a light sweep
    b, bt = _binned(lambda p: gaussian_falloff(p, c_deg=70.0))
    forced = choose_view_model(binned=[b], binned_tilt=[bt], swept=False,
                               options=CalibrationOptions(view_model="gaussian"))
    assert forced.chosen == "gaussian" and abs(forced.falloff.params["c_deg"] - 70.0) < 0.5
    assert forced.alternatives == () and check_view_model(forced) == []
    with pytest.raises(FrozenInstanceError):
        forced.chosen = "fresnel"


def test_no_phi_to_fit_takes_the_papers_gaussian_and_says_so():
    rng = np.random.default_rng(2)
    theta, phi = rng.uniform(0.0, np.pi, 20_000), np.full(20_000, 0.3)        # one view angle only
    y = (1.5 + np.cos(theta))[:, None]
    b = bin_samples(theta, phi, y)
    bt = bin_samples(theta, phi, y, tilt=np.zeros_like(theta), n_tilt=3)
    choice = choose_view_model(binned=[b], binned_tilt=[bt], swept=False, options=CalibrationOptions())
    assert choice.chosen == "paper" and choice.falloff.params["c_deg"] == 93.32
    (w,) = choice.warnings
    assert w.code == "view_falloff_paper" and w.sphere is None and "paper's Gaussian" in w


# --------------------------------------------------------------------------- building the profile
def test_the_profile_is_the_truth_divided_by_the_view_model():
    true = lambda t: 1.5 + np.cos(t)                                  # noqa: E731
    b, bt = _binned(lambda p: fresnel_falloff(p, eta=1.45), profile=true)
    p = build_profile(binned=b, binned_tilt=bt, falloff={"model": "fresnel", "eta": 1.45}, sphere="r30",
                      options=CalibrationOptions(prefer_normal_deg=None))
    m = p.profile.measured
    assert m.sum() > 150 and p.spread_rel is None
    err = p.profile.corrected[m, 0] / true(np.radians(p.profile.theta_deg[m])) - 1
    assert np.abs(err).max() < 2e-3                                   # within-bin averaging of a curved P
    assert p.theta_measured_deg[0] < 2.0 and p.theta_measured_deg[1] > 178.0
    # the same samples as two turntable angles: no spread between them
    q = build_profile(binned=b, binned_tilt=bt, falloff={"model": "fresnel", "eta": 1.45}, sphere="r30",
                      options=CalibrationOptions(prefer_normal_deg=None), group_binned=[b, b])
    assert q.spread_rel == pytest.approx(0.0, abs=1e-12)


def test_a_profile_with_too_few_bins_is_refused():
    b, bt = _binned(lambda p: gaussian_falloff(p, c_deg=70.0), n=200)
    with pytest.raises(UserError, match="theta bins have enough pixels"):
        build_profile(binned=b, binned_tilt=bt, falloff={"model": "gaussian", "c_deg": 70.0, "a": 0.0},
                      sphere="r30", options=CalibrationOptions(min_count=50))


# --------------------------------------------------------------------------- warnings as records
def test_warnings_merge_by_what_they_are_about_not_their_text():
    a = QaWarning(code="clipped", sphere="r30", value=0.02, limit=0.005, message="r30: 2.0% clipped")
    again = replace(a, value=0.021, message="r30: 2.1% clipped")                # the same finding, reworded
    other_sphere = replace(a, sphere="r40", message="r40: 2.0% clipped")
    other_check = replace(a, code="under_exposed", message="r30: under-exposed")
    base = [a, a]                                                       # the base is kept as it is
    assert merge_warnings(base, [again, other_sphere, other_check, other_sphere]) == [a, a, other_sphere, other_check]
    assert unique([a, again, other_sphere]) == [a, other_sphere]
    # two shots of one sphere are two findings
    shot2 = replace(a, where="b.dng", message="b.dng: 2.0% clipped")
    assert unique([a, shot2]) == [a, shot2]
    assert str(a) == a.message and messages([a, other_check]) == ["r30: 2.0% clipped", "r30: under-exposed"]
    assert "clipped" in a and "exposed" not in a
    with pytest.raises(TypeError):
        QaWarning("clipped", "r30", 0.1, 0.2, "message")                        # keywords only
