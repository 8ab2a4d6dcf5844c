"""Shading modes of the viewer: their GLSL and the same shading in numpy (the tests' reference).

Every LUT mode compiles :func:`lut.shaders.glsl_snippet` of its LUT, the very text that
``lut export`` ships, and calls ``cdrf_shade``; the numpy mirror calls
:func:`lut.shaders.shade_reference`. Radiance is linear: ``gain * shade`` with
``gain = albedo * 2^exposure_ev`` (light of unit intensity). The curvature view is a colour map, not
radiance: its *displayed* gray is ``|kappa_per_mm| / kappa_max_per_mm`` (clamped to 0..1), so it writes
the sRGB decoding of that value and the one display encode shows it as is. The ``range`` view paints
where the mesh's curvature lies against the measured spheres: blue below the least curved one (the
LUT interpolates towards the flat limit there), gray inside, red above the most curved (the LUT holds
its last measured row), times ``0.35 + 0.65 max(N.L, 0)`` for shape.
"""
from __future__ import annotations

import numpy as np

from lut.shaders import glsl_snippet, shade_reference
from viewer.color import SRGB_DECODE_GLSL, srgb_to_linear
from viewer.modes import GRID_DEFAULT, MODES, RANGE_COLOURS  # noqa: F401 - re-exported

VERTEX_SHADER = """
#version 330
uniform mat4 view_proj;
uniform vec3 eye;          // world camera position
in vec3 in_position;
in vec3 in_normal;
in float in_kappa;
out vec3 to_eye;           // eye - position: linear, so interpolating it is interpolating the position
out vec3 w_normal;
out float kappa_per_unit;
void main() {
    to_eye = eye - in_position;
    w_normal = in_normal;
    kappa_per_unit = in_kappa;
    gl_Position = view_proj * vec4(in_position, 1.0);
}
"""

_FRAGMENT_HEAD = """
uniform vec3 light_dir;    // world, unit, towards the light
uniform vec3 gain;         // albedo * light * 2^EV, linear
uniform float kappa_display_max_per_unit;
uniform vec2 measured_range_per_unit;  // least and most curved measured sphere, 1/scene unit
in vec3 to_eye;
in vec3 w_normal;
in float kappa_per_unit;
out vec4 colour;
"""

_FRAGMENT_BODY = {
    "lut": """
uniform sampler2D cdrf_lut;
void main() {
    vec3 n = normalize(w_normal);
    vec3 v = normalize(to_eye);
    colour = vec4(gain * cdrf_shade(cdrf_lut, n, light_dir, v, kappa_per_unit), 1.0);
}
""",
    "lambert": """
void main() {
    vec3 n = normalize(w_normal);
    colour = vec4(gain * max(dot(n, light_dir), 0.0), 1.0);
}
""",
    "curvature": SRGB_DECODE_GLSL + """
void main() {
    colour = vec4(srgb_decode(vec3(clamp(abs(kappa_per_unit) / kappa_display_max_per_unit, 0.0, 1.0))), 1.0);
}
""",
    "range": """
void main() {
    float k = abs(kappa_per_unit);
    vec3 c = k < measured_range_per_unit.x ? vec3%(below)s
           : (k > measured_range_per_unit.y ? vec3%(above)s : vec3%(inside)s);
    colour = vec4(c * (0.35 + 0.65 * max(dot(normalize(w_normal), light_dir), 0.0)), 1.0);
}
""" % {k: str(tuple(float(x) for x in v)) for k, v in RANGE_COLOURS.items()},
}


def fragment_shader(mode: str, lut_meta: dict | None = None) -> str:
    """GLSL 3.30 fragment shader of ``mode``; LUT modes embed ``glsl_snippet(lut_meta)`` verbatim."""

    if mode not in MODES:
        raise ValueError(f"mode: unknown {mode!r}; choose one of {', '.join(MODES)}")
    if MODES[mode].uses_lut:
        if lut_meta is None:
            raise ValueError(f"lut_meta: mode {mode!r} samples a LUT")
        return "#version 330\n" + glsl_snippet(lut_meta) + _FRAGMENT_HEAD + _FRAGMENT_BODY["lut"]
    return "#version 330\n" + _FRAGMENT_HEAD + _FRAGMENT_BODY[mode]


def shade_cpu(mode: str, n, l, v, kappa_per_unit, *, lut=None, gain=1.0, scene_scale_mm_per_unit=1.0,
              kappa_display_max_per_mm=0.07, measured_range_per_mm=(0.0, np.inf)) -> np.ndarray:
    """The fragment shader of ``mode`` in numpy: linear RGB, shape S + (3,), float64.

    Parameters
    ----------
    n : array_like (..., 3)
        Interpolated normals (normalised here, as the shader does).
    l : array_like (3,) or (..., 3)
        Unit direction towards the light.
    v : array_like (..., 3)
        Unit direction towards the camera.
    kappa_per_unit : array_like (...)
        Interpolated signed mean curvature, 1/scene unit.
    lut : Lut
        The mode's LUT, its ``scene_scale_mm_per_unit`` set (LUT modes only).
    gain : float or (3,)
    measured_range_per_mm : (float, float)
        ``range`` mode: the least and most curved measured sphere (1/mm).

    Examples
    --------
    >>> shade_cpu("lambert", [[0, 0, 2.0]], [0.6, 0, 0.8], [[0, 0, 1.0]], [0.0]).tolist()
    [[0.8, 0.8, 0.8]]
    """

    n = np.asarray(n, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    l = np.broadcast_to(np.asarray(l, dtype=np.float64), n.shape)
    kappa = np.asarray(kappa_per_unit, dtype=np.float64)
    gain = np.asarray(gain, dtype=np.float64)
    if mode == "curvature":
        g = np.clip(np.abs(kappa) / (kappa_display_max_per_mm * scene_scale_mm_per_unit), 0.0, 1.0)
        return np.repeat(srgb_to_linear(g)[..., None], 3, axis=-1)
    if mode == "lambert":
        return gain * np.maximum(np.sum(n * l, axis=-1), 0.0)[..., None] * np.ones(3)
    if mode == "range":
        k = np.abs(kappa) / scene_scale_mm_per_unit
        lo, hi = measured_range_per_mm
        c = np.where((k < lo)[..., None], RANGE_COLOURS["below"],
                     np.where((k > hi)[..., None], RANGE_COLOURS["above"], RANGE_COLOURS["inside"]))
        return c * (0.35 + 0.65 * np.maximum(np.sum(n * l, axis=-1), 0.0))[..., None]
    if mode not in MODES:
        raise ValueError(f"mode: unknown {mode!r}; choose one of {', '.join(MODES)}")
    if lut is None:
        raise ValueError(f"lut: mode {mode!r} samples a LUT")
    return gain * shade_reference(lut, n, l, v, kappa)
