"""Property-based checks (hypothesis) of the pieces the 24 MP speed-ups added: windows of a mosaic,
R and B resampled at the quad centre, the vectorised RANSAC circle, and the per-quad angles."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from core.optics import PinholeCamera, angle_between
from calibrate.rawio import RawFrame, RawMosaic, superpixels
from calibrate.silhouette import SphereFit, _ransac_circle

PATTERNS = [[[0, 1], [1, 2]], [[1, 0], [2, 1]], [[2, 1], [1, 0]], [[1, 2], [0, 1]]]


def _mosaic(rows, cols, pattern, seed, white=16383.0):
    rng = np.random.default_rng(seed)
    m = rng.integers(400, 16384, (rows, cols)).astype(np.uint16)
    pat = np.array(pattern, np.int8)
    return RawMosaic(mosaic=m, black_dn=rng.uniform(0, 600, (2, 2)).astype(np.float32), white_level=white,
                     pattern=pat, wb=np.array([2.0, 1.0, 1.5]), color_matrix=np.zeros((3, 3)), path=Path("x"))


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(4, 40), cols=st.integers(4, 40), pattern=st.sampled_from(PATTERNS),
       seed=st.integers(0, 10_000), data=st.data())
def test_a_window_linearises_to_the_whole_frame_cut(rows, cols, pattern, seed, data):
    mos = _mosaic(rows, cols, pattern, seed)
    y0 = 2 * data.draw(st.integers(0, (rows - 2) // 2))
    x0 = 2 * data.draw(st.integers(0, (cols - 2) // 2))
    y1 = data.draw(st.integers(y0 + 1, rows))
    x1 = data.draw(st.integers(x0 + 1, cols))
    whole = mos.frame()
    for win in (mos.frame((y0, y1, x0, x1)), mos.window(y0, y1, x0, x1).frame()):
        assert win.origin == (y0, x0) and win.frame_shape == (rows, cols)
        assert np.array_equal(win.signal_dn, whole.signal_dn[y0:y1, x0:x1])
        assert np.array_equal(win.saturated, whole.saturated[y0:y1, x0:x1])
        assert np.array_equal(win.channel, whole.channel[y0:y1, x0:x1])
    assert mos.window(y0, y1, x0, x1).saturated_count() == int(whole.saturated[y0:y1, x0:x1].sum())


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(3, 20), cols=st.integers(3, 20), pattern=st.sampled_from(PATTERNS),
       a=st.floats(-50, 50), b=st.floats(-50, 50), c=st.floats(100, 1000))
def test_centred_quads_read_a_linear_scene_at_their_centre(rows, cols, pattern, a, b, c):
    """Any plane a x + b y + c is read exactly (to float32) at each quad's centre in every channel,
    whatever the CFA; only the last row and column (R, B resampled with their own photosite) differ."""
    h, w = 2 * rows, 2 * cols
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pat = np.array(pattern, np.int8)
    ch = np.tile(pat, (rows, cols))
    f = RawFrame(signal_dn=(c + a * xx + b * yy).astype(np.float32), channel=ch, saturated=np.zeros((h, w), bool),
                 wb=np.ones(3), pattern=pat, white_dn=1e9, color_matrix=np.zeros((3, 3)), path=Path("x"))
    rgb, sat = superpixels(f, centre_rb=True)
    centre = c + a * (2 * np.arange(cols) + 0.5)[None, :] + b * (2 * np.arange(rows) + 0.5)[:, None]
    inner = (slice(1, -1), slice(1, -1))
    tol = 1e-5 * (abs(c) + 50 * (abs(a) + abs(b)) * max(h, w))
    for k in range(3):
        assert np.allclose(rgb[..., k][inner], centre[inner], atol=tol, rtol=0)
    assert not sat.any()


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(-500, 500), cy=st.floats(-500, 500), r=st.floats(5, 2000), arc=st.floats(0.3, 1.0),
       outliers=st.floats(0, 0.4), seed=st.integers(0, 10_000))
def test_ransac_finds_the_circle_among_outliers(cx, cy, r, arc, outliers, seed):
    """Points on an arc of a circle (a pixel's jitter) and up to 40 % scattered outliers: the circle
    comes back within 3 px, what the radial edge search that follows needs (it reaches 6 px). A third
    of a circle jittered by half a pixel does not fix its centre to one pixel (measured: 1.0 px on a
    486 px radius, 1.0 px on a 5 px one); a whole one does."""
    rng = np.random.default_rng(seed)
    n = 400
    t = rng.uniform(0, 2 * np.pi * arc, n)
    pts = np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)]) + rng.uniform(-0.5, 0.5, (n, 2))
    k = int(outliers * n)
    pts[:k] = np.column_stack([cx, cy]) + rng.uniform(-r, r, (k, 2))
    (ex, ey), er = _ransac_circle(pts, np.random.default_rng(0))
    assert abs(er - r) < 3.0 and np.hypot(ex - cx, ey - cy) < 3.0


@pytest.mark.parametrize("r", [5.0, 50.0, 500.0, 2000.0])
def test_ransac_on_a_whole_jittered_circle(r):
    """A whole circle, 400 points jittered by half a pixel: centre and radius within 0.1 px (measured
    0.057-0.059 px worst over 20 draws)."""
    for seed in range(20):
        rng = np.random.default_rng(seed)
        t = rng.uniform(0, 2 * np.pi, 400)
        pts = np.column_stack([10 + r * np.cos(t), -7 + r * np.sin(t)]) + rng.uniform(-0.5, 0.5, (400, 2))
        (ex, ey), er = _ransac_circle(pts, np.random.default_rng(0))
        assert abs(er - r) < 0.1 and np.hypot(ex - 10, ey + 7) < 0.1


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-150, 150), y=st.floats(-150, 150), z=st.floats(150, 2000), r=st.floats(10, 60),
       la=st.floats(0, np.pi), lb=st.floats(-np.pi, np.pi), stride=st.integers(1, 3))
def test_pixel_angles_match_the_robust_angle_formula(x, y, z, r, la, lb, stride):
    """The per-quad theta and phi (arccos of clipped dot products) agree with atan2(|a x b|, a . b)
    within 1e-7 rad, and the tilt stays a cosine, for any sphere in view and any light."""
    from calibrate.steps import pixel_angles
    assume(np.hypot(x, y) / z <= 0.6 and r < 0.5 * np.linalg.norm([x, y, z]))
    half = PinholeCamera(320, 240, 400.0, 159.5, 119.5)
    c = np.array([x, y, z])
    beta = float(np.arcsin(r / np.linalg.norm(c)))
    p = half.project(c)
    a = half.focal_px * np.tan(beta) + 3
    box = (int(max(p[1] - a, 0)), int(min(p[1] + a, 239)), int(max(p[0] - a, 0)), int(min(p[0] + a, 319)))
    assume(box[1] > box[0] and box[3] > box[2])
    fit = SphereFit(centre_mm=c, distance_mm=float(np.linalg.norm(c)), beta_rad=beta, ellipse_centre_px=(0, 0),
                    ellipse_axes_px=(a, a), ellipse_angle_deg=0.0, rms_px=0.0, edge_points_px=np.zeros((0, 2)),
                    arc_fraction=1.0, background=0.0, noise=1.0)
    ld = np.array([np.sin(la) * np.cos(lb), np.sin(la) * np.sin(lb), -np.cos(la)])
    a = pixel_angles(camera=half, fit=fit, box=box, radius_mm=r, light_direction=ld, margin_rad=1.0 / half.focal_px,
                     stride=stride)
    assume(a.inside.sum() >= 10)
    n = a.normals
    assert np.allclose(a.theta, angle_between(n, np.broadcast_to(ld, n.shape)), atol=1e-7, rtol=0)
    assert np.allclose(a.phi, angle_between(n, a.views), atol=1e-7, rtol=0)
    assert np.all(np.abs(a.tilt) <= 1.0) and np.all(np.isfinite(a.tilt))
    assert np.all(a.phi <= np.pi / 2 + 1e-9)                   # every sampled quad faces the camera
    # a stride samples exactly the every-quad grid's every k-th quad, masks and positions alike
    a1 = pixel_angles(camera=half, fit=fit, box=box, radius_mm=r, light_direction=ld, margin_rad=1.0 / half.focal_px,
                      stride=1)
    assert np.array_equal(a.inside, a1.inside[::stride, ::stride])
    keep = np.zeros(a1.inside.shape, bool)
    keep[::stride, ::stride] = True
    sel = keep[a1.inside]
    assert np.array_equal(a.xy, a1.xy[sel]) and np.array_equal(a.theta, a1.theta[sel])
