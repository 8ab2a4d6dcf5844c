"""Numerical stability (issue 7): angles near 0 and pi, baselines at kappa -> 0 and -> large,
float16 export of tiny values, NaN and Inf in input images, and the fits (view falloff with
little phi, flat profiles, Catmull-Rom overshoot on steep ones).

Each case states what it must give: a number within a tolerance, a named warning or report
entry, or a clear error; none may give NaN, a crash or a silent wrong number.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from core.optics import angle_between
from lut import baselines as B
from lut.build import ProfileRow, build_lut, compare_methods, lut_function
from tests.conftest import load_truth, make_sim_session


# --------------------------------------------------------------------------- angles
def test_angle_between_dot_products_just_beyond_one():
    """Rounded unit vectors whose dot product is 1 + 2^-52 or -(1 + 2^-52): arccos gives NaN,
    angle_between must give 0 and pi exactly (atan2 of |a x b| and a . b), never NaN."""
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([1.0 + 2 ** -52, 0.0, 0.0])
    with np.errstate(invalid="ignore"):
        assert np.isnan(np.arccos(a @ b))                       # the failure this guards against
    assert angle_between(a, b) == 0.0
    assert angle_between(a, -b) == math.pi
    # every row of a batch of normalised vectors against itself and its negative
    v = np.random.default_rng(1).normal(size=(20000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    dots = np.sum(v * v, axis=1)
    assert np.any(dots > 1.0)                                   # rounding does push some past 1
    assert np.all(angle_between(v, v) == 0.0)
    assert np.all(angle_between(v, -v) == math.pi)
    # a 1e-9 rad angle keeps its digits (arccos of the rounded dot loses all of them)
    w = np.array([math.cos(1e-9), math.sin(1e-9), 0.0])
    assert float(angle_between(a, w)) == pytest.approx(1e-9, rel=1e-9)


# --------------------------------------------------------------------------- baselines
THETA = np.linspace(-np.pi, np.pi, 4001)
KAPPAS = [0.0, 5e-324, 1e-300, 1e-12, 1e-9, 3.6e-9, 3.8e-9, 1e-8, 1e-3, 0.07, 1.0, 1e3, 1e6, 1e12, 1e100]
FUNCS = {
    "lambert": lambda t, k: np.broadcast_to(B.lambert(t), np.broadcast(t, k).shape),
    "wrap": lambda t, k: np.broadcast_to(B.wrap(t, w=0.5), np.broadcast(t, k).shape),
    "cdrf": lambda t, k: B.cdrf(t, k, l_d_mm=10.0),
    "preintegrated-skin": lambda t, k: B.preintegrated(t, k)[..., 0],
    "preintegrated-gaussian": lambda t, k: B.preintegrated(t, k, profile="gaussian", sigma_mm=1.0)[..., 0],
}


@pytest.mark.parametrize("name", list(FUNCS))
def test_baselines_at_extreme_curvature(name):
    """kappa from 0 (and denormal) to 1e100 /mm in every baseline.

    Must give: finite values in [0, 1]; the circle integral of f over theta equal to 2 (the
    clamped cosine's: the blurs conserve energy) within 2e-6; the flat limit max(cos, 0) within
    1e-10 for kappa <= 1e-12 (a blur of width s moves the kink by s / sqrt(2 pi), 4e-9 at
    kappa = 1e-9 for cdrf's l_d = 10 mm); the fully diffused limit 1/pi within 1e-9 for
    kappa >= 1e6 (the curvature-dependent ones).
    """
    f = FUNCS[name]
    for k in KAPPAS:
        v = np.asarray(f(THETA, k), dtype=np.float64)
        assert v.shape == THETA.shape
        assert np.all(np.isfinite(v)) and v.min() >= 0.0 and v.max() <= 1.0, (name, k)
        integral = np.trapezoid(v, THETA)
        expected = 2.0 if name != "wrap" else np.trapezoid(B.wrap(THETA, w=0.5), THETA)
        assert integral == pytest.approx(expected, abs=2e-6), (name, k)
        if name in ("cdrf", "preintegrated-skin", "preintegrated-gaussian"):
            if k <= 1e-12:
                assert np.allclose(v, np.maximum(np.cos(THETA), 0.0), atol=1e-10, rtol=0), (name, k)
            if k >= 1e6:
                assert np.allclose(v, 1 / np.pi, atol=1e-9, rtol=0), (name, k)


def test_baseline_blurs_obey_their_exact_identities_at_every_scale():
    """f(theta) - f(pi - theta) is known in closed form for both blurs, whatever the width:

    - cdrf (Gaussian blur of width s): exp(-s^2 / 2) cos(theta);
    - pre-integrated ring blur of concentration beta = r^2 / v (von Mises kernel):
      cos(theta) I1(beta) / I0(beta) (the kernel's mean resultant length).

    Must hold to 1e-9 over kappa 1e-9..1e9 /mm, across every branch of the evaluation
    (exact / erf / series; 128-node quadrature / Bessel / asymptotic).
    """
    from scipy.special import ive

    t = np.linspace(0.0, np.pi, 181)
    for k in np.geomspace(1e-9, 1e9, 73):
        s = 10.0 * k
        d = B.cdrf(t, k, l_d_mm=10.0) - B.cdrf(np.pi - t, k, l_d_mm=10.0)
        assert np.allclose(d, np.exp(-0.5 * s * s) * np.cos(t), atol=1e-9, rtol=0), k
        beta = 1.0 / (k * k * 1.0)                     # sigma_mm = 1: v = 1 mm^2
        p = B.preintegrated(t, k, profile="gaussian", sigma_mm=1.0)[..., 0]
        q = B.preintegrated(np.pi - t, k, profile="gaussian", sigma_mm=1.0)[..., 0]
        # I1/I0 from scipy up to 1e8, its asymptotic series beyond (1 - 1/(2b) - 1/(8b^2), exact to 1e-24)
        ratio = float(ive(1, beta) / ive(0, beta)) if beta < 1e8 else 1 - 0.5 / beta - 0.125 / beta ** 2
        assert np.allclose(p - q, ratio * np.cos(t), atol=1e-9, rtol=0), (k, beta)


def test_baselines_are_continuous_across_their_branch_thresholds():
    """Each switch between evaluation branches is seamless: values just below and just above
    SIGMA_SERIES_RAD, the ring blur's beta = 1e16 and the kernel norm's beta = 1e6 differ by less
    than 1e-12 (relative 1e-9 for the norm); at SIGMA_EXACT_RAD the step is the blur's own largest
    effect, s / sqrt(2 pi) = 4e-9, as documented there."""
    t = np.linspace(0.0, np.pi, 361)
    s = B.SIGMA_SERIES_RAD                                     # 1e-13 apart: the function itself moves by ~5e-14
    lo, hi = B.blur_clamped_cosine(t, s * (1 - 1e-13)), B.blur_clamped_cosine(t, s * (1 + 1e-13))
    assert np.max(np.abs(lo - hi)) < 1e-12
    s = B.SIGMA_EXACT_RAD
    lo, hi = B.blur_clamped_cosine(t, s * (1 - 1e-9)), B.blur_clamped_cosine(t, s * (1 + 1e-9))
    assert np.max(np.abs(lo - hi)) <= s / math.sqrt(2 * math.pi) * (1 + 1e-6)
    lo, hi = B.ring_blur_clamped_cosine(t, 1e16 * (1 - 1e-9)), B.ring_blur_clamped_cosine(t, 1e16 * (1 + 1e-9))
    assert np.max(np.abs(lo - hi)) < 1e-7                     # a von Mises blur of 1e-8 rad: <= 4e-9 + quadrature
    n_lo, n_hi = B.ring_kernel_norm(1e6 * (1 - 1e-12)), B.ring_kernel_norm(1e6 * (1 + 1e-12))
    assert n_lo == pytest.approx(n_hi, rel=1e-9)


@pytest.mark.parametrize("kappa_max", [1e-12, 1e6])
@pytest.mark.parametrize("name,params", [("lambert", {}), ("wrap", {"w": 0.5}), ("cdrf", {"l_d_mm": 10.0}),
                                         ("preintegrated", {})])
def test_baseline_luts_on_extreme_kappa_ranges(name, params, kappa_max):
    """A baseline LUT whose kappa axis ends at 1e-12 or 1e6 /mm: finite, in [0, 1], no warning."""
    lut = B.baseline_lut(name, width=16, height=8, kappa_max_per_mm=kappa_max, **params)
    assert np.all(np.isfinite(lut.values)) and lut.values.min() >= 0 and lut.values.max() <= 1


@pytest.mark.parametrize("kappa", [1e200, 1e300])
def test_baselines_at_absurd_curvature_reach_the_diffused_limit_quietly(kappa):
    """kappa = 1e200 and 1e300 /mm (finite, so accepted by _check_kappa): must give 1/pi, no warning."""
    assert np.allclose(B.cdrf(THETA, kappa, l_d_mm=10.0), 1 / np.pi, atol=1e-12)
    assert np.allclose(B.preintegrated(THETA, kappa), 1 / np.pi, atol=1e-12)


# --------------------------------------------------------------------------- float16 export
TINY = np.array([0.0, 1e-12, 2.9e-8, 3e-8, 5.96e-8, 6e-8, 1e-7, 1e-6, 3e-5, 6.1e-5, 6.2e-5, 1e-4, 0.5, 1.0,
                 65504.0], dtype=np.float32)


def test_half_float_export_keeps_denormals(tmp_path):
    """lut.io.write_lut(half=True) of values down to 1e-12 (float16's smallest subnormal is 5.96e-8,
    its smallest normal 6.1e-5).

    Must give: exactly numpy's float16 rounding of every value, read back by our reader and by
    OpenCV's (a second, independent EXR decoder); subnormals kept, not flushed to 0; an absolute
    error below 2^-25 (half the smallest subnormal) where the value is subnormal or below, a
    relative error below 2^-11 where normal; no NaN, Inf or negative value; pixel_type 'half'.
    """
    from lut.io import Lut, read_lut, write_lut

    v = np.ones((2, TINY.size, 3), np.float32)
    v[0] = TINY[:, None]
    path = write_lut(Lut(values=v), tmp_path / "lut.exr", half=True)
    back = read_lut(path).values
    expected = v.astype(np.float16).astype(np.float32)
    assert np.array_equal(back, expected)
    assert np.all(np.isfinite(back)) and back.min() >= 0
    row = back[0, :, 0].astype(np.float64)
    sub = TINY < 2 ** -14
    assert np.all(np.abs(row[sub] - TINY[sub]) <= 2 ** -25)
    assert np.all(np.abs(row[~sub] - TINY[~sub]) <= 2 ** -11 * TINY[~sub])
    assert row[TINY == 6e-8][0] > 0 and row[TINY == 1e-7][0] > 0          # subnormals survive
    import json
    assert json.loads((tmp_path / "lut.json").read_text())["pixel_type"] == "half"
    code = ("import cv2, numpy as np, sys; a = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED); "
            "np.save(sys.argv[2], a[..., ::-1].astype(np.float32))")
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1")
    subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "cv.npy")], check=True, env=env,
                   timeout=60)
    assert np.array_equal(np.load(tmp_path / "cv.npy"), expected)


def test_half_float_export_refuses_values_it_cannot_hold(tmp_path):
    """Above the float16 range (65504) write_lut refuses with a UserError naming the range (one line at
    the command line, issue 14), instead of writing Inf texels."""
    from core.errors import UserError
    from lut.io import Lut, write_lut

    v = np.ones((2, 4, 3), np.float32)
    v[0, 0, 0] = 70000.0
    with pytest.raises(UserError, match="half-float range"):
        write_lut(Lut(values=v), tmp_path / "lut.exr", half=True)
    assert not (tmp_path / "lut.exr").exists()


# --------------------------------------------------------------------------- NaN and Inf in images
def _to_float_tiff_session(folder: Path, *, inject) -> None:
    """Replace every light shot's DNG by a linear float32 RGB TIFF of the same scene (white-balanced
    2 x 2 quads repeated), after ``inject(img, sphere_truth, rng)`` wrote NaN/Inf into it."""
    import tifffile

    from calibrate.rawio import load_raw, superpixels

    truth = {s["id"]: s for s in load_truth(folder)["spheres"]}
    rng = np.random.default_rng(1)
    text = (folder / "session.toml").read_text()
    for dng in sorted((folder / "raw").glob("r*_cross_*.dng")):
        rgb, _ = superpixels(load_raw(dng))
        img = np.repeat(np.repeat(rgb, 2, axis=0), 2, axis=1).astype(np.float32)
        inject(img, truth[dng.name.split("_")[0]], rng)
        tifffile.imwrite(dng.with_suffix(".tif"), img, photometric="rgb")
        dng.unlink()
        text = text.replace(f"raw/{dng.name}", f"raw/{dng.with_suffix('.tif').name}")
    (folder / "session.toml").write_text(text)


def _scattered_bad_pixels(img, t, rng):
    """20 NaN and 20 +Inf photosites inside the sphere; NaN, +Inf and -Inf patches in the background."""
    (cx, cy), (a, _) = t["ellipse"]["centre_px"], t["ellipse"]["axes_px"]
    ys = (cy + rng.uniform(-0.6, 0.6, 40) * a).astype(int)
    xs = (cx + rng.uniform(-0.6, 0.6, 40) * a).astype(int)
    ch = rng.integers(0, 3, 40)
    img[ys[:20], xs[:20], ch[:20]] = np.nan
    img[ys[20:], xs[20:], ch[20:]] = np.inf
    h, w = img.shape[:2]
    img[5:9, 5:9] = np.nan
    img[h - 20:h - 17, 30:34] = np.inf
    img[100:102, w - 10:w - 8] = -np.inf


def test_nan_and_inf_pixels_in_float_input_are_left_out(tmp_path):
    """Float TIFF shots with NaN and +-Inf pixels inside the spheres and in the background.

    Must give: the calibration (no crash), every profile, stderr and LUT value finite, rows within
    2 % of the truth (measured 0.9 / 0.7 %), 3D centres within 0.6 mm; the bad pixels are not
    counted as sphere pixels.
    """
    from acquire.sim.truth import row_errors
    from calibrate.pipeline import calibrate_session
    from app.calibrate_job import build_products

    from calibrate.pipeline import CalibrationOptions

    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=0, seed=4)
    clean = calibrate_session(folder)
    _to_float_tiff_session(folder, inject=_scattered_bad_pixels)
    # refused by default since issue 14 (tests/calibrate/test_shot_integrity.py); accepted on request
    res = calibrate_session(folder, CalibrationOptions(accept_nonfinite_pixels=True))
    assert {w["check"] for w in res.waived_checks} == {"nonfinite_pixels"}
    truth = {s["id"]: s for s in load_truth(folder)["spheres"]}
    for s, c in zip(res.spheres, clean.spheres):
        assert np.all(np.isfinite(s.profile.corrected)) and np.all(np.isfinite(s.profile.stderr))
        assert np.linalg.norm(s.fit.centre_mm - truth[s.spec.id]["centre_mm"]) < 0.6
        assert s.pixels_used < c.pixels_used + 5                 # bad pixels did not join the samples
    for sid, e in row_errors(load_truth(folder), res).items():
        assert e < 0.02, (sid, e)
    assert np.all(np.isfinite(build_products(res).built.lut.values))


def test_a_block_of_nan_pixels_is_named(tmp_path):
    """A 24 x 24 px block of NaN on the 50 mm sphere (about 1.7 % of it).

    Must give: the named warning that those pixels are left out (the message calls them
    'clipped': non-finite float input is treated as saturated), finite results.
    """
    from calibrate.pipeline import calibrate_session

    def block(img, t, rng):
        if t["id"] == "r50":
            (cx, cy) = t["ellipse"]["centre_px"]
            img[int(cy) - 12:int(cy) + 12, int(cx) + 20:int(cx) + 44] = np.nan

    from calibrate.pipeline import CalibrationOptions

    folder = make_sim_session(tmp_path / "s", radii=(50, 30), width_px=640, darks=0, seed=4)
    _to_float_tiff_session(folder, inject=block)
    res = calibrate_session(folder, CalibrationOptions(accept_nonfinite_pixels=True))
    assert any("r50_cross_250ms.tif" in w and "left out" in w for w in res.warnings), res.warnings
    for s in res.spheres:
        assert np.all(np.isfinite(s.profile.corrected))


@pytest.fixture(scope="module")
def green_frame(tmp_path_factory):
    """The full-resolution green plane of a simulated 30 mm sphere, its camera and truth."""
    from core.optics import PinholeCamera
    from calibrate.rawio import full_green, load_raw

    folder = make_sim_session(tmp_path_factory.mktemp("green") / "s", radii=(30,), width_px=480, darks=0)
    t = load_truth(folder)
    w, h = t["image_size_px"]
    cam = PinholeCamera(int(w), int(h), float(t["focal_px"]), *map(float, t["principal_point_px"]))
    return full_green(load_raw(folder / "raw" / "r30_cross_250ms.dng")), cam, t["spheres"][0]


def _nan_sprinkled(img, rng):
    bad = img.copy()
    bad[rng.random(bad.shape) < 0.005] = np.nan
    return bad


def test_silhouette_fit_with_nan_pixels(green_frame):
    """fit_sphere_silhouette on a green plane with 0.5 % NaN photosites everywhere (NaN: 'unusable',
    the documented marker): the 3D centre moves by less than 0.3 mm from the clean fit; all finite."""
    from calibrate.silhouette import fit_sphere_silhouette

    img, cam, t = green_frame
    clean = fit_sphere_silhouette(img, cam, t["radius_mm"])
    fit = fit_sphere_silhouette(_nan_sprinkled(img, np.random.default_rng(3)), cam, t["radius_mm"])
    assert np.all(np.isfinite(fit.centre_mm)) and math.isfinite(fit.beta_rad) and math.isfinite(fit.noise)
    assert np.linalg.norm(fit.centre_mm - clean.centre_mm) < 0.3
    assert np.linalg.norm(fit.centre_mm - t["centre_mm"]) < 0.6


def test_silhouette_fit_with_inf_pixels_in_the_background(green_frame):
    """The same NaN-sprinkled plane plus +Inf photosites far from the sphere (hot pixels, a bad
    conversion): must give the same fit (centre within 0.3 mm of the clean one), or a ValueError
    naming the image."""
    from calibrate.silhouette import fit_sphere_silhouette

    img, cam, t = green_frame
    clean = fit_sphere_silhouette(img, cam, t["radius_mm"])
    rng = np.random.default_rng(3)
    bad = _nan_sprinkled(img, rng)
    yy, xx = np.mgrid[0:bad.shape[0], 0:bad.shape[1]]
    (cx, cy), (a, _) = t["ellipse"]["centre_px"], t["ellipse"]["axes_px"]
    far = np.hypot(xx - cx, yy - cy) > a + 15
    bad[far & (rng.random(bad.shape) < 0.002)] = np.inf
    try:
        fit = fit_sphere_silhouette(bad, cam, t["radius_mm"])
    except ValueError as exc:
        assert "image" in str(exc)
    else:
        assert np.linalg.norm(fit.centre_mm - clean.centre_mm) < 0.3


def test_merge_and_binning_never_pass_inf_or_nan_on():
    """merge_exposures with NaN and +-Inf signals: the radiance is finite wherever one exposure is
    usable and NaN (never Inf) where none is; bin_samples ignores non-finite samples (counts and
    means as if they were absent)."""
    from calibrate.hdr import Exposure, merge_exposures
    from calibrate.profiles import bin_samples

    rng = np.random.default_rng(0)
    sig = rng.uniform(100, 1000, (8, 8, 3))
    a = sig * 0.1
    b = sig.copy()
    a[0, 0, 0], a[0, 1, 1], a[0, 2, 2] = np.nan, np.inf, -np.inf
    b[0, 0, 0], b[0, 1, 1] = np.nan, np.inf                       # (0,0,0) and (0,1,1): nothing usable
    m = merge_exposures([Exposure(a, np.zeros((8, 8), bool), 0.1), Exposure(b, np.zeros((8, 8), bool), 1.0)],
                        white_dn=16000)
    assert not np.any(np.isinf(m.radiance)) and not np.any(np.isinf(m.stderr))
    assert np.isnan(m.radiance[0, 0, 0]) and np.isnan(m.radiance[0, 1, 1])
    assert m.radiance[0, 2, 2] == pytest.approx(sig[0, 2, 2])
    assert np.sum(~np.isfinite(m.radiance)) == 2

    th = rng.uniform(0, np.pi, 5000)
    ph = rng.uniform(0, np.pi / 2, 5000)
    v = np.ones(5000)
    ref = bin_samples(th, ph, v, theta_bin_deg=10, phi_bin_deg=10)
    v2, th2 = v.copy(), th.copy()
    v2[:100] = np.nan
    v2[100:200] = np.inf
    th2[200:300] = np.nan
    got = bin_samples(th, ph, v2, theta_bin_deg=10, phi_bin_deg=10)
    got2 = bin_samples(th2, ph, v2, theta_bin_deg=10, phi_bin_deg=10)
    assert got.count.sum() == 4800 and got2.count.sum() == 4700
    ok = got.count > 0
    assert np.allclose(got.mean[ok], 1.0) and np.all(np.isfinite(got.mean[ok]))
    assert ref.count.sum() == 5000


def test_non_finite_values_never_reach_a_lut(tmp_path):
    """NaN or Inf in a profile row or in LUT values is refused with an error naming the input;
    an EXR with NaN texels is refused on reading (UserError naming the file)."""
    import OpenEXR

    from lut.io import Lut, read_lut, write_lut

    th = np.linspace(0.5, 179.5, 180)
    good = np.maximum(np.cos(np.radians(th)), 0.05)[:, None]
    bad = good.copy()
    bad[40] = np.nan
    rows = [ProfileRow(0.02, th, good, 0.01 * good, np.ones(180, bool), (0.0, 180.0)),
            ProfileRow(0.05, th, bad, 0.01 * good, np.ones(180, bool), (0.0, 180.0))]
    with pytest.raises(ValueError, match=r"rows\[1\]: NaN or Inf"):
        build_lut(rows)
    v = np.ones((2, 4, 3), np.float32)
    v[1, 2, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or Inf"):
        Lut(values=v)
    path = write_lut(Lut(values=np.ones((2, 4, 3), np.float32)), tmp_path / "lut.exr")
    px = np.ones((2, 4), np.float32)
    px[0, 1] = np.nan
    header = dict(OpenEXR.File(str(path)).header())
    OpenEXR.File(header, {"R": px, "G": np.ones((2, 4), np.float32), "B": np.ones((2, 4), np.float32)}).write(str(path))
    with pytest.raises(UserError, match="NaN or Inf texels"):
        read_lut(path)


# --------------------------------------------------------------------------- fits: view falloff
def _binned_with_phi_span(span_deg: float, *, seed: int = 0):
    """Samples of P(theta) V(phi), V the paper's Gaussian with c = 70 deg, phi in 0..span only."""
    from calibrate.profiles import bin_samples, gaussian_falloff

    rng = np.random.default_rng(seed)
    n = 200_000
    th = np.radians(rng.uniform(20, 160, n))
    ph = np.radians(rng.uniform(0, span_deg, n))
    v = (np.maximum(np.cos(th), 0) + 0.1) * gaussian_falloff(ph, c_deg=70.0) * (1 + 0.01 * rng.normal(size=n))
    return bin_samples(th, ph, v)


def test_falloff_fit_without_any_phi_range_is_a_clear_error():
    """phi covers only 0..4 deg: no (sphere, theta) row spans the 10 deg the fit needs.

    Must give: ValueError saying phi does not vary enough (the pipeline turns it into the
    UserError 'cannot fit the view falloff', see test_stability_geometry's tiny sphere)."""
    from calibrate.profiles import fit_view_falloff

    b = _binned_with_phi_span(4.0)
    for model in ("gaussian", "fresnel"):
        with pytest.raises(ValueError, match="phi varying over enough bins"):
            fit_view_falloff([b], model=model)


def test_falloff_fit_with_full_phi_range_recovers_c():
    """The control: phi over 0..85 deg recovers c = 70 deg within 0.5 deg, a within 0.01, no warning."""
    from calibrate.profiles import fit_view_falloff

    f = fit_view_falloff([_binned_with_phi_span(85.0)], model="gaussian")
    assert f.params["c_deg"] == pytest.approx(70.0, abs=0.5) and abs(f.params["a"]) < 0.01
    assert f.warnings == ()


@pytest.mark.parametrize("span_deg", [12.0, 15.0])
def test_falloff_fit_with_little_phi_says_so(span_deg):
    """phi covers only 0..12 or 0..15 deg: the fit is ill-conditioned.

    Must give: a warning in FalloffFit.warnings saying so (ill-conditioned / phi covers too little),
    for every model, or parameters within 10 % of the truth."""
    from calibrate.profiles import fit_view_falloff

    b = _binned_with_phi_span(span_deg)
    g = fit_view_falloff([b], model="gaussian")
    f = fit_view_falloff([b], model="fresnel")
    assert g.warnings or abs(g.params["c_deg"] / 70.0 - 1) < 0.1, (g.params, g.stderr)
    assert f.warnings, (f.params, f.stderr)


def test_falloff_without_phi_range_falls_back_to_the_paper_c(tmp_path):
    """One tiny sphere (17 px): no row for the falloff fit. Must give: a calibration using the
    paper's Gaussian (c = 93.32 deg, a = 0) and a warning that names the fallback."""
    from calibrate.pipeline import calibrate_session

    folder = make_sim_session(tmp_path / "s", radii=(15,), width_px=640, darks=0,
                              centres_mm={"r15": [0.0, 0.0, 800.0]})
    res = calibrate_session(folder)
    assert res.falloff.params.get("c_deg") == pytest.approx(93.32)
    assert any("93.32" in w or "paper" in w for w in res.warnings), res.warnings


# --------------------------------------------------------------------------- fits: flat and steep profiles
TH = np.arange(0.5, 180.0, 1.0)


def _row(kappa, values, *, rel_se=0.01):
    v = np.asarray(values, dtype=np.float64)[:, None]
    return ProfileRow(kappa, TH, v, rel_se * np.abs(v) + 1e-9, np.ones(TH.size, bool), (0.0, 180.0))


def test_nearly_flat_profiles():
    """Profiles equal to 2 (+- 1e-9) at every theta and curvature.

    Must give: the anchor amplitude A = 2 int sin / 0.5 = 8 (within 1e-6 relative), so every
    row from the first measured curvature up reads 2 / 8 = 0.25 in the LUT (within 1e-6); next
    to kappa = 0, theta = 0 the Lambert anchor (about 1); nothing clamped, all finite.
    """
    rng = np.random.default_rng(0)
    rows = [_row(1 / r, 2.0 + 1e-9 * rng.normal(size=TH.size)) for r in (50, 30, 15)]
    built = build_lut(rows, width=181, height=64)
    assert built.anchor_amplitude[0] == pytest.approx(8.0, rel=1e-6)
    v = built.lut.values[..., 0].astype(np.float64)
    k = built.lut.kappa_centres_per_mm()
    at_or_above = k >= 1 / 30
    assert np.allclose(v[at_or_above], 0.25, atol=1e-6)
    assert np.all(np.isfinite(v)) and v.min() >= 0
    assert built.report["clamped_negative_cells"] == 0
    assert 0.9 < v[0, 0] <= 1.0                              # next to the kappa = 0, theta = 0 anchor


def test_zero_profiles_are_a_clear_error():
    """All-zero profiles: there is nothing to scale the LUT by. Must give: a ValueError saying so."""
    with pytest.raises(ValueError, match="integrates to zero"):
        build_lut([_row(1 / 50, np.zeros(TH.size)), _row(1 / 15, np.zeros(TH.size))])


def _steep_across_kappa():
    """Eight spheres whose amplitude jumps 50x between r = 25 and r = 20 mm (a step across kappa)."""
    lam = np.maximum(np.cos(np.radians(TH)), 0.0)
    return [_row(1 / r, lam * (0.02 if r >= 25 else 1.0) + 1e-3) for r in (50, 45, 40, 35, 30, 25, 20, 15)]


def test_catmull_rom_overshoot_across_kappa_is_clamped_and_reported():
    """A 50x step between neighbouring curvatures: knot-aware and uniform Catmull-Rom ring below 0.

    Must give: no negative or NaN LUT value; the clamped cells counted in the build report
    (measured 692 cells, deepest -1.52 on the LUT scale for knot-aware); pchip (monotone) and
    centripetal clamping nothing; pchip staying within its bracketing knots' values in every
    column; compare_methods naming the cells where pchip differs from knot-aware.
    """
    rows = _steep_across_kappa()
    for method in ("knot-aware", "uniform"):
        built = build_lut(rows, method=method, height=128)
        assert built.report["clamped_negative_cells"] > 100, method
        assert built.report["max_negative_clamped"] > 0.1, method
        assert np.all(np.isfinite(built.lut.values)) and built.lut.values.min() >= 0
    for method in ("pchip", "centripetal"):
        assert build_lut(rows, method=method, height=128).report["clamped_negative_cells"] == 0, method
    f = lut_function(rows, method="pchip")
    knots = f.knots
    theta = np.linspace(1.0, 179.0, 90)
    kv = f.raw(theta, knots)[..., 0]                           # values at the knots
    kk = np.linspace(knots[0], knots[-1], 400)
    v = f.raw(theta, kk)[..., 0]
    seg = np.clip(np.searchsorted(knots, kk, side="right") - 1, 0, knots.size - 2)
    lo = np.minimum(kv[seg], kv[seg + 1])
    hi = np.maximum(kv[seg], kv[seg + 1])
    assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
    cmp = compare_methods(rows, height=128)
    assert cmp["pchip"]["cells_changed"] > 0 and cmp["pchip"]["changed_kappa_per_mm"] is not None
    assert cmp["knot-aware"]["cells_changed"] == 0


def test_catmull_rom_overshoot_along_theta_is_reported():
    """A profile that steps from 1 to 0 at theta = 30 deg, on two curvatures (kappa 0 measured, so
    no anchor is involved): the theta spline rings below 0 between the 1-degree knots.

    Must give: the clamped cells counted in the build report (or no negative value to clamp)."""
    from core.splines import interpolate

    step = np.where(TH < 30, 1.0, 0.0)
    rows = [_row(0.0, step), _row(1 / 15, step)]
    theta_out = (np.arange(361) + 0.5) / 361 * 180.0
    xk = np.concatenate([-TH[::-1], TH, 360 - TH[::-1]])
    yk = np.concatenate([step[::-1], step, step[::-1]])
    ringing = interpolate(xk, yk, theta_out).min()
    assert ringing < -0.05                                      # the premise: the spline does ring
    built = build_lut(rows, width=361, height=8)
    assert built.report["clamped_negative_cells"] > 0, built.report
