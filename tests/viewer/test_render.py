"""Rendered pixels (real OpenGL through EGL) against the same shading evaluated in numpy.

The CPU side casts a ray through each sampled pixel centre, interpolates the vertex normal and
curvature with the hit's barycentrics (what perspective-correct rasterisation does), and shades with
``viewer.shading.shade_cpu`` (``lut.shaders.shade_reference`` + ``lut.io.sample_lut``).
Tolerance: |GPU - CPU| <= 1e-4 in linear radiance (values are 0..1), on pixels away from
silhouettes and occluding contours; on llvmpipe the worst case is about 3e-6 (``pytest -s`` prints it).
A GPU with 8-bit filter weights would need about step / 256 (1e-4 for this LUT).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tests.viewer.helpers import (
    continuous_pixels,
    cpu_inputs,
    interior_pixels,
    measured_like_lut,
    sphere_scene,
    torus_scene,
    two_spheres_scene,
)
from viewer.preview import View, camera_and_light, render_mode
from viewer.render import Renderer
from viewer.scene import baselines_available, mode_luts
from viewer.shading import shade_cpu

TOLERANCE = 1e-4
SIZE = 96


SMALL_VIEW = View(width=SIZE, height=SIZE, ssaa=1)


def render(gl, scene, mode, lut=None, *, view=SMALL_VIEW, scale=1.0, luts=None):
    luts = luts if luts is not None else ({mode: replace(lut, scene_scale_mm_per_unit=scale)} if lut else {})
    r = Renderer(gl, scene, luts, kappa_display_max_per_mm=0.07, scene_scale_mm_per_unit=scale)
    try:
        cam, light = camera_and_light(scene, view)
        return r.render(mode, cam, light, gain=view.gain, background=view.background), cam, light, luts
    finally:
        r.release()


def compare(gl, scene, mode, lut=None, *, view=SMALL_VIEW, scale=1.0, luts=None,
            count=300):
    rgba, cam, light, luts = render(gl, scene, mode, lut, view=view, scale=scale, luts=luts)
    rows, cols = interior_pixels(rgba[..., 3], np.random.default_rng(3), count)
    keep = continuous_pixels(scene, cam, rows, cols)
    assert keep.mean() > 0.8
    rows, cols = rows[keep], cols[keep]
    hit, n, kappa, v = cpu_inputs(scene, cam, rows, cols)
    assert hit.all()
    cpu = shade_cpu(mode, n, light, v, kappa, lut=luts.get(mode), gain=view.gain, scene_scale_mm_per_unit=scale,
                    kappa_display_max_per_mm=0.07)
    err = np.abs(rgba[rows, cols, :3] - cpu)
    print(f"{mode} on {scene.name}: {len(rows)} pixels, max |GPU - CPU| = {err.max():.2e}")
    assert err.max() <= TOLERANCE
    return rgba, cpu


@pytest.mark.parametrize("mode", ["measured", "measured-nofalloff", "lambert", "curvature"])
def test_sphere_pixels_match_numpy(gl, mode):
    lut = measured_like_lut()
    view = View(width=SIZE, height=SIZE, ssaa=1, light_azimuth_rad=math.radians(100), orbit_elevation_rad=0.3)
    compare(gl, sphere_scene(), mode, lut, view=view, scale=0.5)  # kappa 0.05 /unit = 0.1 /mm: clamped row


def test_torus_pixels_match_numpy_varying_curvature(gl):
    """Curvature varies over the torus (0.025..0.0625 /mm), so the v lookup and its interpolation count."""
    lut = measured_like_lut(falloff={"model": "gaussian", "c_deg": 60.0, "a": 0.1})
    view = View(width=SIZE, height=SIZE, ssaa=1, light_azimuth_rad=math.radians(80),
                orbit_elevation_rad=math.radians(40))
    rgba, cpu = compare(gl, torus_scene(), "measured", lut, view=view)
    assert cpu.std() > 0.05  # the comparison covered lit and unlit parts


def test_per_channel_falloff_shades_each_channel_with_its_own(gl):
    """A LUT whose view falloff differs per channel: the viewer's V is a vec3, matched by numpy."""
    per = {"model": "fresnel", "eta": 1.41, "per_channel": {"R": {"eta": 1.46}, "G": {"eta": 1.38},
                                                          "B": {"eta": 1.25}}}
    lut = measured_like_lut(falloff=per)                      # gray values: any colour comes from V
    view = View(width=SIZE, height=SIZE, ssaa=1, light_azimuth_rad=math.radians(60), orbit_elevation_rad=0.3)
    rgba, cpu = compare(gl, sphere_scene(), "measured", lut, view=view)
    rows, cols = np.nonzero(rgba[..., 3] >= 1.0)
    lit = rgba[rows, cols, :3]
    lit = lit[lit.min(axis=1) > 0.02]
    assert np.mean(lit[:, 2] > lit[:, 0] + 1e-4) > 0.5      # blue (lowest eta) falls off slowest to the limb
    shared = measured_like_lut(falloff={"model": "fresnel", "eta": 1.41})
    rgba_shared, _ = compare(gl, sphere_scene(), "measured", shared, view=view)
    assert np.abs(rgba_shared[..., 0] - rgba_shared[..., 2]).max() == 0.0


@pytest.mark.skipif(not baselines_available(), reason="lut.baselines not in this tree yet")
@pytest.mark.parametrize("mode", ["wrap", "cdrf", "preintegrated"])
def test_baseline_modes_match_numpy(gl, mode):
    luts = mode_luts([mode], scene_scale_mm_per_unit=1.0, baseline_size=(61, 12))
    compare(gl, torus_scene(), mode, luts=luts, view=View(width=SIZE, height=SIZE, ssaa=1))


def test_curvature_view_is_brighter_where_curvature_is_higher(gl):
    scene = two_spheres_scene()  # small sphere kappa 0.125 /mm (clamped to white), big one 0.04 /mm
    rgba, cam, _, _ = render(gl, scene, "curvature")
    rows, cols = np.nonzero(rgba[..., 3] >= 1.0)
    hit, n, kappa, v = cpu_inputs(scene, cam, rows, cols)
    small = np.abs(kappa) > 0.1
    big = np.abs(kappa) < 0.06
    assert small.sum() > 50 and big.sum() > 500
    gray = rgba[rows, cols, 0]
    assert gray[small].min() > gray[big].max()
    from viewer.color import linear_to_srgb

    assert linear_to_srgb(gray[big]).mean() == pytest.approx(0.04 / 0.07, abs=0.01)  # displayed gray ~ kappa


def lit_sphere_theta(gl, scene, mode, lut=None):
    view = View(width=SIZE, height=SIZE, ssaa=1, light_azimuth_rad=math.radians(90), light_elevation_rad=0.0,
                orbit_elevation_rad=0.0)
    rgba, cam, light, _ = render(gl, scene, mode, lut, view=view)
    rows, cols = np.nonzero(rgba[..., 3] >= 1.0)
    hit, n, kappa, v = cpu_inputs(scene, cam, rows, cols)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    theta = np.degrees(np.arccos(np.clip(n @ light, -1, 1)))
    return rgba[rows, cols, :3].mean(axis=1), theta


def test_measured_lut_glows_past_90_deg_where_lambert_is_black(gl):
    scene = sphere_scene()  # kappa 0.05 /mm: sigma = 0.4 rad in the measured-like LUT
    measured, theta = lit_sphere_theta(gl, scene, "measured", measured_like_lut())
    lambert, theta_l = lit_sphere_theta(gl, scene, "lambert")
    np.testing.assert_array_equal(theta, theta_l)
    past = (theta > 92) & (theta < 115)
    assert past.sum() > 100
    assert np.all(lambert[past] == 0.0)
    assert np.all(measured[past] > 0.01)
    assert measured[past].mean() > 0.04
    # and it fades: the glow at 100-110 deg beats the glow at 120-130 deg
    assert measured[(theta > 100) & (theta < 110)].mean() > measured[(theta > 120) & (theta < 130)].mean()


def test_changing_lut_texels_changes_the_picture_only_where_they_are_sampled(gl):
    scene = sphere_scene()
    lut = measured_like_lut()
    cols_deg = np.degrees(lut.theta_centres_rad())
    changed = (cols_deg > 100) & (cols_deg < 130)
    values = lut.values.copy()
    values[:, changed] += 0.3
    edited = replace(lut, values=values)
    before, theta = lit_sphere_theta(gl, scene, "measured", lut)
    after, _ = lit_sphere_theta(gl, scene, "measured", edited)
    step = 180.0 / lut.width
    lo, hi = cols_deg[changed].min() - step, cols_deg[changed].max() + step  # bilinear support
    outside = (theta < lo - 0.5) | (theta > hi + 0.5)
    inside = (theta > lo + step + 0.5) & (theta < hi - step - 0.5)
    assert outside.sum() > 500 and inside.sum() > 100
    np.testing.assert_array_equal(after[outside], before[outside])
    gain = View().gain
    assert np.all(after[inside] - before[inside] > 0.3 * gain * 0.3)  # times the view falloff (>= 0.39)


def test_png_is_the_srgb_encoding_of_the_linear_render(gl, tmp_path):
    from PIL import Image

    from viewer.color import encode_srgb8, srgb_to_linear
    from viewer.preview import write_png

    scene = sphere_scene()
    view = View(width=64, height=48, ssaa=2)
    r = Renderer(gl, scene, {}, scene_scale_mm_per_unit=1.0)
    try:
        linear = render_mode(r, scene, "lambert", view)
    finally:
        r.release()
    assert linear.shape == (48, 64, 3)
    path = write_png(tmp_path / "p.png", encode_srgb8(linear))
    with Image.open(path) as im:
        png = np.asarray(im.convert("RGB"))
        assert "srgb" in im.info
    back = srgb_to_linear(png / 255.0)
    # 8-bit sRGB steps are at most 1/255 * (d linear / d encoded) <= 0.0052 per code at the top
    assert np.abs(back - linear.clip(0, 1)).max() < 0.006
    assert png.max() > 200 and png.min() < 10  # lit and dark parts both present


def test_glsl_display_encoding_matches_numpy(gl):
    from viewer.color import SRGB_ENCODE_GLSL, linear_to_srgb

    x = np.linspace(-0.1, 1.2, 64 * 4, dtype=np.float32)
    prog = gl.program(vertex_shader="""#version 330
in float x; flat out float xo;
void main() { xo = x; gl_Position = vec4((float(gl_VertexID % 64) + 0.5) / 32.0 - 1.0,
                                         (float(gl_VertexID / 64) + 0.5) / 2.0 - 1.0, 0.0, 1.0); }""",
                      fragment_shader="#version 330\n" + SRGB_ENCODE_GLSL + """
flat in float xo; out vec4 c; void main() { c = vec4(srgb_encode(vec3(xo)), 1.0); }""")
    vbo = gl.buffer(x.tobytes())
    vao = gl.vertex_array(prog, [(vbo, "1f", "x")])
    fbo = gl.framebuffer([gl.texture((64, 4), 4, dtype="f4")])
    try:
        fbo.use()
        fbo.clear()
        vao.render(gl.POINTS)
        out = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(-1, 4)[:, 0]
    finally:
        for o in (vao, vbo, fbo, prog):
            o.release()
    np.testing.assert_allclose(out, linear_to_srgb(x), atol=2e-6)


def test_viewer_compiles_the_exported_snippet_verbatim():
    from lut.shaders import glsl_snippet
    from viewer.shading import fragment_shader

    lut = measured_like_lut(width=9, height=3)
    for mode, meta in (("measured", lut.metadata()),
                       ("measured-nofalloff", replace(lut, view_falloff={"model": "none"}).metadata())):
        assert glsl_snippet(meta) in fragment_shader(mode, meta)
        assert "cdrf_shade(cdrf_lut, n, light_dir, v, kappa_per_unit)" in fragment_shader(mode, meta)


def test_range_view_paints_curvature_against_the_measured_spheres(gl):
    """Two spheres, 1/8 and 1/25 per unit, against a measured range 0.02..0.0667 /mm. At 1 mm per unit
    the small one is above it (red) and the big one inside (gray); at 3.125 mm per unit they read 0.04
    (inside) and 0.0128 /mm (below: blue). Pixels match numpy within the render tolerance."""
    from viewer.shading import RANGE_COLOURS

    scene = two_spheres_scene()
    view = View(width=SIZE, height=SIZE, ssaa=1)
    for scale, small_colour, big_colour in ((1.0, "above", "inside"), (3.125, "inside", "below")):
        r = Renderer(gl, scene, {}, scene_scale_mm_per_unit=scale, measured_range_per_mm=(0.02, 1 / 15))
        try:
            cam, light = camera_and_light(scene, view)
            rgba = r.render("range", cam, light, background=view.background)
        finally:
            r.release()
        rows, cols = interior_pixels(rgba[..., 3], np.random.default_rng(4), 400)
        keep = continuous_pixels(scene, cam, rows, cols)
        rows, cols = rows[keep], cols[keep]
        hit, n, kappa, v = cpu_inputs(scene, cam, rows, cols)
        cpu = shade_cpu("range", n, light, v, kappa, scene_scale_mm_per_unit=scale,
                        measured_range_per_mm=(0.02, 1 / 15))
        assert np.abs(rgba[rows, cols, :3] - cpu).max() <= TOLERANCE
        hue = rgba[rows, cols, :3] / rgba[rows, cols, :3].max(axis=1, keepdims=True)
        small = np.abs(kappa) > 0.08                                   # per unit: 1/8 against 1/25
        for mask, name in ((small, small_colour), (~small, big_colour)):
            want = np.asarray(RANGE_COLOURS[name]) / max(RANGE_COLOURS[name])
            assert mask.sum() > 30 and np.abs(hue[mask] - want).max() < 1e-4, (scale, name)
