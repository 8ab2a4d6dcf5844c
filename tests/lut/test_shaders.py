"""The GLSL snippet, compiled by Mesa (EGL, llvmpipe), against the Python sampler ``sample_lut``.

Each sample point is one GL_POINT on its own pixel of a float32 framebuffer; its fragment calls
``cdrf_shade`` with a normal, light and view vector built from (theta, phi) and a curvature in scene
units. Tolerance: |GPU - CPU| <= 1e-5 |value| + 1e-4 * (largest step between the 4 blended texels,
times the falloff) + 1e-6, i.e. float32 angles (about 3e-6 rad) and filter weights; on llvmpipe the
worst case is about 5e-6 absolute on a random [0, 1) LUT, 7 % of the limit (``pytest -s`` prints it;
2e-5 and 28 % with the atan-based acos the polynomial replaced).
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from lut.io import Lut, sample_lut
from lut.shaders import glsl_snippet, hlsl_snippet, shade_reference, shader_constants, view_falloff_reference

SIDE = 48  # framebuffer side: SIDE * SIDE sample points

VERTEX = """
#version 330
in vec2 in_pixel;
in vec3 in_n;
in vec3 in_l;
in vec3 in_v;
in float in_kappa;
uniform vec2 size;
flat out vec3 n;
flat out vec3 l;
flat out vec3 v;
flat out float kappa;
void main() {
    n = in_n; l = in_l; v = in_v; kappa = in_kappa;
    gl_Position = vec4((in_pixel + 0.5) / size * 2.0 - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
}
"""

FRAGMENT_MAIN = """
uniform sampler2D lut;
flat in vec3 n;
flat in vec3 l;
flat in vec3 v;
flat in float kappa;
out vec4 colour;
void main() {
    colour = vec4(cdrf_shade(lut, n, l, v, kappa), 1.0);
}
"""


@pytest.fixture(scope="module")
def ctx():
    import moderngl

    context = moderngl.create_standalone_context(backend="egl")
    yield context
    context.release()


def random_lut(rng, *, u_axis, falloff, width=37, height=11, scale=2.5):
    values = rng.uniform(0.0, 1.0, size=(height, width, 3)).astype(np.float32)
    return Lut(values=values, u_axis=u_axis, theta_min_deg=5.0, theta_max_deg=172.0,
               kappa_min_per_mm=0.004, kappa_max_per_mm=0.07, view_falloff=falloff,
               scene_scale_mm_per_unit=scale)


def random_points(rng, count, lut):
    """Unit n, l, v and kappa_per_unit; kappa and angles run a little past the LUT's ends."""
    theta = rng.uniform(0.0, math.pi, count)
    phi = rng.uniform(0.0, math.radians(100.0), count)
    kappa_per_mm = rng.uniform(-0.01, 0.08, count)  # negative: the sign is ignored; past both ends: clamped
    n = np.tile([0.0, 0.0, 1.0], (count, 1))
    l = np.stack([np.sin(theta), np.zeros(count), np.cos(theta)], axis=-1)
    v = np.stack([np.zeros(count), np.sin(phi), np.cos(phi)], axis=-1)
    return n, l, v, kappa_per_mm * lut.scene_scale_mm_per_unit


def gpu_shade(ctx, lut, n, l, v, kappa_per_unit, *, repeat=False, main=FRAGMENT_MAIN):
    count = len(kappa_per_unit)
    assert count <= SIDE * SIDE
    prog = ctx.program(vertex_shader=VERTEX,
                       fragment_shader="#version 330\n" + glsl_snippet(lut.metadata()) + main)
    tex = ctx.texture((lut.width, lut.height), 3, np.ascontiguousarray(lut.values).tobytes(), dtype="f4")
    tex.filter = (ctx.LINEAR, ctx.LINEAR)
    tex.repeat_x = tex.repeat_y = repeat
    idx = np.arange(count)
    pixel = np.stack([idx % SIDE, idx // SIDE], axis=-1).astype(np.float32)
    data = np.concatenate([pixel, n, l, v, kappa_per_unit[:, None]], axis=1).astype(np.float32)
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "2f 3f 3f 3f 1f", "in_pixel", "in_n", "in_l", "in_v", "in_kappa")],
                          skip_errors=True)  # unused inputs (v without a falloff) are optimised out
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((SIDE, SIDE), 4, dtype="f4")])
    try:
        fbo.use()
        fbo.clear(-1.0, -1.0, -1.0, -1.0)
        tex.use(0)
        if "lut" in prog:                   # not there when main samples nothing
            prog["lut"].value = 0
        prog["size"].value = (SIDE, SIDE)
        vao.render(mode=ctx.POINTS, vertices=count)
        out = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype=np.float32).reshape(SIDE, SIDE, 4)
    finally:
        for obj in (vao, vbo, fbo, tex, prog):
            obj.release()
    return out.reshape(-1, 4)[:count, :3].astype(np.float64)


def local_step(lut, kappa_per_mm, theta_rad):
    """Largest difference between the 4 texels a bilinear lookup blends (the weight-precision scale)."""
    from lut.io import u_from_theta, v_from_kappa

    w, h = lut.width, lut.height
    x = np.clip(u_from_theta(lut, theta_rad) * w - 0.5, 0, w - 1)
    y = np.clip(v_from_kappa(lut, kappa_per_mm) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    quad = np.stack([lut.values[y0, x0], lut.values[y0, x1], lut.values[y1, x0], lut.values[y1, x1]])
    return quad.max(axis=0) - quad.min(axis=0)


CASES = [("theta", {"model": "gaussian", "c_deg": 93.32, "a": 0.0}),
         ("theta", {"model": "none"}),
         ("ndotl", {"model": "gaussian", "c_deg": 60.0, "a": 0.05}),
         ("theta", {"model": "fresnel", "eta": 1.44}),
         ("ndotl", {"model": "fresnel-tilt", "eta": 1.44, "b2": -0.12, "b4": 0.05})]
# per channel (calibrate --channels rgb where R, G, B differ): V is a vec3, the shared keys unused
PER_CHANNEL = [("theta", {"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.44}, "G": {"eta": 1.38},
                                                                         "B": {"eta": 1.29}}}),
               ("ndotl", {"model": "gaussian", "c_deg": 80.0, "a": 0.0,
                          "per_channel": {"R": {"c_deg": 93.32, "a": 0.0}, "G": {"c_deg": 75.0, "a": 0.02},
                                          "B": {"c_deg": 60.0, "a": 0.05}}}),
               ("theta", {"model": "fresnel-tilt", "eta": 1.44, "b2": -0.12, "b4": 0.05,
                          "per_channel": {"R": {"eta": 1.46, "b2": -0.05, "b4": 0.02},
                                          "G": {"eta": 1.44, "b2": -0.12, "b4": 0.05},
                                          "B": {"eta": 1.35, "b2": -0.3, "b4": 0.1}}})]


@pytest.mark.parametrize("u_axis,falloff", CASES + PER_CHANNEL)
def test_glsl_matches_sample_lut(ctx, u_axis, falloff):
    rng = np.random.default_rng(7)
    lut = random_lut(rng, u_axis=u_axis, falloff=falloff)
    n, l, v, kappa_per_unit = random_points(rng, 2000, lut)
    gpu = gpu_shade(ctx, lut, n, l, v, kappa_per_unit)

    kappa_per_mm = np.abs(kappa_per_unit) / lut.scene_scale_mm_per_unit
    theta = np.arccos(np.clip(np.sum(n * l, axis=-1), -1, 1))
    cos_t, cos_p = np.sum(n * l, axis=-1), np.sum(n * v, axis=-1)
    lt, vt = l - cos_t[:, None] * n, v - cos_p[:, None] * n
    d = np.linalg.norm(lt, axis=-1) * np.linalg.norm(vt, axis=-1)
    tilt = np.where(d > 1e-9, np.sum(lt * vt, axis=-1) / np.maximum(d, 1e-300), 0.0)
    falloff_cpu = view_falloff_reference(falloff, cos_p, tilt)
    falloff_cpu = falloff_cpu if "per_channel" in falloff else falloff_cpu[:, None]
    cpu = sample_lut(lut, kappa_per_mm, theta) * falloff_cpu
    np.testing.assert_allclose(shade_reference(lut, n, l, v, kappa_per_unit), cpu, rtol=0, atol=1e-12)

    err = np.abs(gpu - cpu)
    limit = 1e-5 * np.abs(cpu) + 1e-4 * local_step(lut, kappa_per_mm, theta) * falloff_cpu + 1e-6
    worst = float((err / limit).max())
    print(f"{u_axis}/{falloff['model']}: max |GPU - CPU| = {err.max():.2e}, worst err/limit = {worst:.2f}")
    assert np.all(err <= limit), f"max error {err.max():.3e}, worst err/limit {worst:.2f}"
    if "per_channel" in falloff:            # each channel its own V, not the shared one
        shared = {k: v for k, v in falloff.items() if k != "per_channel"}
        shared_cpu = sample_lut(lut, kappa_per_mm, theta) * view_falloff_reference(shared, cos_p, tilt)[:, None]
        assert np.mean(np.any(np.abs(gpu - shared_cpu) > 100 * limit, axis=1)) > 0.1


def test_edges_clamp_even_with_a_repeating_sampler(ctx):
    """The snippet clamps u, v itself: a sampler left at GL_REPEAT must not bleed the far edge in."""
    lut = Lut(values=np.zeros((4, 8, 3), np.float32) + np.arange(8, dtype=np.float32)[None, :, None],
              view_falloff={"model": "none"})
    theta = np.array([0.0, math.pi, 0.0, math.pi])
    kappa = np.array([0.0, 0.0, 1.0, 1.0])  # far past kappa_max
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    l = np.stack([np.sin(theta), 0 * theta, np.cos(theta)], -1)
    gpu = gpu_shade(ctx, lut, n, l, n, kappa, repeat=True)
    np.testing.assert_allclose(gpu[:, 0], [0, 7, 0, 7], atol=1e-5)


ANGLE_MAIN = FRAGMENT_MAIN.replace("cdrf_shade(lut, n, l, v, kappa)",
                                   "cdrf_angle(kappa), cdrf_angle_squared(clamp(kappa, 0.0, 1.0)), 0.0")


def test_angle_polynomial_is_within_5e7_of_acos(ctx):
    """``cdrf_angle`` (acos) and ``cdrf_angle_squared`` (acos^2 on 0..1) against float64 arccos.

    Abramowitz & Stegun 4.4.46 is within 2e-8 rad in exact arithmetic; float32 adds rounding. On
    llvmpipe the measured worst case is 3.8e-7 rad for the angle (2e-5 of a 1-degree texel) and
    2.7e-7 of the value for its square (5.9e-7 rad^2 at phi = 90 deg); the limits are 5e-7. The
    ``atan(sqrt((1 - c)(1 + c)), c)`` form this replaced measured 3.2e-6 rad. ``pytest -s`` prints them.
    """
    lut = random_lut(np.random.default_rng(0), u_axis="theta", falloff={"model": "gaussian", "c_deg": 90.0})
    count = SIDE * SIDE
    ends = 2.0 ** -np.arange(1, 33)
    c = np.concatenate([np.linspace(-1.0, 1.0, count - 64), 1.0 - ends, -1.0 + ends])
    c = c.astype(np.float32).astype(np.float64)   # the float32 cosine the shader sees
    zeros = np.zeros((count, 3))
    gpu = gpu_shade(ctx, lut, zeros, zeros, zeros, c, main=ANGLE_MAIN)
    exact = np.arccos(c)
    err_angle = np.abs(gpu[:, 0] - exact)
    inside = c >= 0.0
    err_square = np.abs(gpu[inside, 1] - exact[inside] ** 2) / np.maximum(exact[inside] ** 2, 1e-12)
    print(f"cdrf_angle: max |GPU - arccos| = {err_angle.max():.2e} rad; "
          f"cdrf_angle_squared: max relative error {err_square.max():.2e}")
    assert err_angle.max() <= 5e-7 and err_square.max() <= 5e-7
    assert gpu[c == 1.0, 0].max() == 0.0 and gpu[c == -1.0, 0].min() == pytest.approx(math.pi, abs=3e-7)


CONST = re.compile(r"const float (CDRF_[A-Z_]+) = ([-+0-9.e]+);")


@pytest.mark.parametrize("u_axis,falloff", CASES + PER_CHANNEL)
def test_hlsl_mirrors_glsl(u_axis, falloff):
    lut = random_lut(np.random.default_rng(1), u_axis=u_axis, falloff=falloff)
    glsl, hlsl = glsl_snippet(lut), hlsl_snippet(lut)
    g = dict(CONST.findall(glsl))
    h = dict(CONST.findall(hlsl))
    assert g == h == {n: v for n, v, _ in shader_constants(lut)}
    assert all(f"static const float {n} = {v};" in hlsl for n, v in g.items())
    assert not re.search(r"\bvec[234]\b|\bsampler2D\b|textureLod", hlsl)     # no GLSL left in the HLSL
    assert float(g["CDRF_KAPPA_MAX_PER_MM"]) == pytest.approx(0.07)
    assert float(g["CDRF_SCALE_MM_PER_UNIT"]) == pytest.approx(2.5)
    if u_axis == "theta":
        assert float(g["CDRF_THETA_MIN_RAD"]) == pytest.approx(math.radians(5.0))
        assert "cdrf_angle(cos_theta)" in glsl and "cdrf_angle(cos_theta)" in hlsl
    else:
        assert "CDRF_THETA_MIN_RAD" not in g and "0.5 * cos_theta + 0.5" in hlsl
    if "per_channel" in falloff:
        _check_per_channel(falloff, g, glsl, hlsl)
    elif falloff["model"] == "gaussian":
        assert float(g["CDRF_FALLOFF_C_RAD"]) == pytest.approx(math.radians(falloff["c_deg"]))
    elif falloff["model"] in ("fresnel", "fresnel-tilt"):
        assert float(g["CDRF_FRESNEL_ETA"]) == pytest.approx(falloff["eta"])
        assert "cdrf_fresnel_t(cos_phi) / CDRF_FRESNEL_T_NORMAL" in hlsl
        assert ("CDRF_TILT_QUADRATIC" in g) == (falloff["model"] == "fresnel-tilt")
    else:
        assert "CDRF_FALLOFF_C_RAD" not in g and "return 1.0;" in hlsl
    # the same function bodies, token for token, once the language's type names are mapped
    to_glsl = hlsl.replace("atan2(", "atan(").replace("float2", "vec2").replace("float3", "vec3")
    to_glsl = to_glsl.replace("static const", "const")
    to_glsl = to_glsl.replace("Texture2D lut, SamplerState lut_sampler", "sampler2D lut")
    to_glsl = to_glsl.replace("lut.SampleLevel(lut_sampler, ", "textureLod(lut, ").replace("lut, lut_sampler,", "lut,")
    body = lambda s: [ln.split("//")[0].strip() for ln in s.splitlines() if not ln.startswith("//")]  # noqa: E731
    assert body(to_glsl) == body(glsl)
    for name in ("cdrf_lut_uv", "cdrf_lut_value", "cdrf_view_falloff", "cdrf_shade"):
        assert name + "(" in hlsl
    assert "Usage" in glsl and "Usage" in hlsl


def _check_per_channel(falloff, g, glsl, hlsl):
    """Per channel: R, G, B float constants, vec3 / float3 of them, V returned as vec3 / float3."""
    per = falloff["per_channel"]
    key = {"gaussian": ("CDRF_FALLOFF_C_RAD", lambda f: math.radians(f["c_deg"])),
           "fresnel": ("CDRF_FRESNEL_ETA", lambda f: f["eta"]),
           "fresnel-tilt": ("CDRF_TILT_QUADRATIC", lambda f: f["b2"])}[falloff["model"]]
    for ch in "RGB":
        assert float(g[f"{key[0]}_{ch}"]) == pytest.approx(key[1](per[ch]))
    assert key[0] not in g                                    # the shared value is not baked in
    vec = f"{key[0]} = %s({key[0]}_R, {key[0]}_G, {key[0]}_B);"
    assert f"const vec3 {vec % 'vec3'}" in glsl and f"static const float3 {vec % 'float3'}" in hlsl
    assert "vec3 cdrf_view_falloff(vec3 n" in glsl and "float3 cdrf_view_falloff(float3 n" in hlsl
    assert "* cdrf_view_falloff(n, l, v);" in glsl and "* cdrf_view_falloff(n, l, v);" in hlsl
    assert "per channel" in glsl.splitlines()[1] and "per channel" in hlsl.splitlines()[1]


@pytest.mark.parametrize("edit, match", [
    (lambda f: f["per_channel"].pop("B"), "per_channel must map R, G and B"),
    (lambda f: f["per_channel"].update(A={"eta": 1.4}), "per_channel must map R, G and B"),
    (lambda f: f["per_channel"].update(G=1.4), "per_channel must map R, G and B"),
    (lambda f: f["per_channel"]["G"].update(eta=5.0), "view_falloff.per_channel.G.eta must be in"),
    (lambda f: f.update(model="none"), "none model"),
])
def test_bad_per_channel_falloff_is_a_value_error(edit, match):
    falloff = {"model": "fresnel", "eta": 1.4, "per_channel": {c: {"eta": 1.4} for c in "RGB"}}
    edit(falloff)
    with pytest.raises(ValueError, match=match):
        glsl_snippet(random_lut(np.random.default_rng(1), u_axis="theta", falloff=falloff).metadata())
    falloff = {"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4}, "G": {}, "B": {"eta": 1.4}}}
    with pytest.raises(KeyError, match="per_channel.G.eta"):
        shader_constants(random_lut(np.random.default_rng(1), u_axis="theta", falloff=falloff).metadata())


def test_bad_metadata_is_a_value_error():
    meta = Lut(values=np.ones((2, 2, 3), np.float32)).metadata()
    meta["view_falloff"] = {"model": "lorentz"}
    with pytest.raises(ValueError, match="view_falloff.model"):
        glsl_snippet(meta)
    del meta["width"]
    with pytest.raises(ValueError, match="width"):
        hlsl_snippet(meta)


def test_fresnel_falloff_is_the_calibration_law():
    """The shader's exit law is the one calibrate fitted (one formula, two places)."""
    from calibrate.profiles import fresnel_falloff
    phi = np.linspace(0.0, math.pi / 2, 91)
    np.testing.assert_allclose(view_falloff_reference({"model": "fresnel", "eta": 1.44}, np.cos(phi)),
                               fresnel_falloff(phi, eta=1.44), rtol=1e-12, atol=1e-12)
