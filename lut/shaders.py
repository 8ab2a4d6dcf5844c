"""Shader snippets that sample a ``cdrf-lut/1`` texture exactly as docs/FORMATS.md section 7 says.

One GLSL source (:func:`glsl_snippet`) serves both the exported ``lut_sampler.glsl`` and the
preview viewer; :func:`hlsl_snippet` is its line-by-line HLSL mirror, built from the same
constants (:func:`shader_constants`). :func:`shade_reference` is the same formula in numpy, the
reference the GPU is tested against. The view falloff's constants, its ``cdrf_view_falloff`` body
and its numpy mirror are the model's own (:mod:`core.falloff`, one type per model), and so is the
check of a ``view_falloff`` mapping (:func:`core.falloff.from_mapping`).

The lookup (docs/FORMATS.md section 7, docs/METHOD.md "Filling and the LUT"):

- ``kappa_per_mm = |kappa_per_unit| / scene_scale_mm_per_unit``, ``v = (kappa_per_mm - kappa_min)
  / (kappa_max - kappa_min)``;
- ``u = (theta - theta_min) / (theta_max - theta_min)`` with ``theta = acos(N.L)``, or
  ``u = 0.5 * N.L + 0.5`` for an ``ndotl`` axis;
- clamp to edge: u and v are clamped to the first and last texel centres, ``[0.5/W, 1 - 0.5/W]``,
  which with bilinear filtering is exactly GL_CLAMP_TO_EDGE whatever the sampler's wrap mode;
- times the view falloff ``V(phi) = exp(-phi^2 / c^2) + a`` (paper section 3.3, ``phi = acos(N.V)``
  clamped to 0..90 deg, the visible side it was fitted on), ``V = T(cos phi) / T(1)`` for
  ``{"model": "fresnel", "eta": ...}`` (T the unpolarised Fresnel transmittance of a dielectric of
  index eta: the exit law of a smooth translucent surface), that times
  ``exp(tilt (b2 phi^2 + b4 phi^4))`` for ``{"model": "fresnel-tilt", "eta", "b2", "b4"}`` (tilt: the
  cosine of the azimuth between L and V in the tangent plane, +1 when the view tilts towards the
  light), or 1 for ``{"model": "none"}``;
- per channel: with ``view_falloff["per_channel"] = {"R": {...}, "G": {...}, "B": {...}}`` (each
  the model's parameters, the model the shared one's) every parameter is a vec3 / float3 of R, G, B
  constants (``CDRF_FRESNEL_ETA_R`` ...), ``cdrf_view_falloff`` returns a vec3 / float3 and the
  LUT's RGB is multiplied channel by channel. The shared parameters beside it are not used.

Angles: ``acos(x)`` is ``sqrt(1 - |x|) P(|x|)`` (``pi`` minus that for ``x < 0``), ``P`` the degree-7
polynomial of Abramowitz & Stegun 4.4.46 (error <= 2e-8 rad in exact arithmetic); ``phi^2`` for the
falloff is ``(1 - x) P(x)^2``, with no square root. In float32 on llvmpipe the angle is within 3.8e-7
rad of the exact one (2e-5 of a 1-degree texel) and its square within 2.7e-7 of the value
(``tests/lut/test_shaders.py`` measures both). Mesa's ``acos`` is off by 1.6e-4 rad; the
``atan(sqrt((1 - x)(1 + x)), x)`` this replaced by 3.2e-6 rad, at twice the cost on llvmpipe.
:func:`shade_reference` and :func:`view_falloff_reference` use the exact ``arccos``.
"""
from __future__ import annotations

import math

import numpy as np

from core.falloff import PAPER_C_DEG  # noqa: F401 - the doctests' paper Gaussian
from core.falloff import SHADER_PREFIXES, Falloff, float_literal, from_mapping
from lut.io import sample_lut

#: The header's line on the image's row order (``lut.writers.unity_hlsl`` replaces it for Unity).
ROW_ORDER_NOTE = "//     // no sRGB decode, loaded without a vertical flip (EXR row 0 = kappa_min must be at v = 0)."


def _meta_dict(lut_meta) -> dict:
    """``lut.json`` content from a dict or a :class:`lut.io.Lut`."""
    if hasattr(lut_meta, "metadata"):
        return lut_meta.metadata()
    if not isinstance(lut_meta, dict):
        raise ValueError(f"lut_meta: expected a lut.json dict or a Lut, got {type(lut_meta).__name__}")
    return lut_meta


def shader_constants(lut_meta) -> list[tuple[str, str, str]]:
    """The constants a snippet bakes in, as ``(name, literal, comment)``, in a fixed order.

    Parameters
    ----------
    lut_meta : dict or Lut
        ``lut.json`` content (docs/FORMATS.md section 7): ``width``, ``height``, ``u_axis``,
        ``theta_min_deg``/``theta_max_deg`` (theta axis), ``kappa_min_per_mm``, ``kappa_max_per_mm``,
        ``view_falloff``, ``scene_scale_mm_per_unit`` (default 1).

    Raises
    ------
    ValueError
        A key is missing or out of range, or the falloff model is unknown (for the falloff:
        :class:`core.falloff.FalloffError`, a ValueError; a missing model parameter is also a KeyError).

    Examples
    --------
    >>> meta = {"width": 181, "height": 64, "u_axis": "ndotl", "kappa_min_per_mm": 0.0,
    ...         "kappa_max_per_mm": 0.07, "view_falloff": {"model": "none"}}
    >>> dict((n, v) for n, v, _ in shader_constants(meta))["CDRF_KAPPA_MAX_PER_MM"]
    '0.07'
    """
    meta = _meta_dict(lut_meta)
    try:
        width, height = int(meta["width"]), int(meta["height"])
        u_axis = meta["u_axis"]
        kmin, kmax = float(meta["kappa_min_per_mm"]), float(meta["kappa_max_per_mm"])
        falloff_mapping = meta["view_falloff"]
    except KeyError as exc:
        raise ValueError(f"lut_meta: missing key {exc.args[0]!r}") from None
    scale = float(meta.get("scene_scale_mm_per_unit", 1.0))
    if width < 1 or height < 1:
        raise ValueError(f"lut_meta: width and height must be >= 1, got {width}x{height}")
    if not kmax > kmin:
        raise ValueError("lut_meta: expected kappa_min_per_mm < kappa_max_per_mm")
    if not scale > 0:
        raise ValueError(f"lut_meta: scene_scale_mm_per_unit must be > 0, got {scale}")
    if u_axis not in ("theta", "ndotl"):
        raise ValueError(f"lut_meta: u_axis must be 'theta' or 'ndotl', got {u_axis!r}")
    falloff = from_mapping(falloff_mapping, "lut_meta")
    out = [
        ("CDRF_LUT_WIDTH", float_literal(width), "texels along u"),
        ("CDRF_LUT_HEIGHT", float_literal(height), "texels along v"),
        ("CDRF_KAPPA_MIN_PER_MM", float_literal(kmin), "v = 0 (row 0, top of the EXR)"),
        ("CDRF_KAPPA_MAX_PER_MM", float_literal(kmax), "v = 1"),
        ("CDRF_SCALE_MM_PER_UNIT", float_literal(scale), "millimetres per scene unit"),
    ]
    if u_axis == "theta":
        tmin, tmax = math.radians(float(meta["theta_min_deg"])), math.radians(float(meta["theta_max_deg"]))
        if not tmax > tmin:
            raise ValueError("lut_meta: expected theta_min_deg < theta_max_deg")
        out += [("CDRF_THETA_MIN_RAD", float_literal(tmin), f"u = 0 ({float(meta['theta_min_deg']):g} deg)"),
                ("CDRF_THETA_MAX_RAD", float_literal(tmax), f"u = 1 ({float(meta['theta_max_deg']):g} deg)")]
    return out + falloff.shader_constants()


def _snippet(lut_meta, lang: str, unit: str | None = None) -> str:
    """The whole snippet in GLSL or HLSL: one sequence of functions, the language's types swapped in."""
    meta = _meta_dict(lut_meta)
    if unit is not None:
        meta = {**meta, "_unit": unit}
    consts = shader_constants(meta)
    falloff = from_mapping(meta["view_falloff"], "lut_meta")
    glsl = lang == "glsl"
    const = "const float" if glsl else "static const float"
    vec3 = "vec3" if glsl else "float3"
    # per channel, each falloff parameter is the vec3 of its R, G, B constants, and so is V
    per_channel = falloff.per_channel
    vectors = [n[:-2] for n, _, _ in consts if per_channel and n.startswith(SHADER_PREFIXES) and n.endswith("_R")]
    names = {n for n, _, _ in consts} | set(vectors)
    ftype = vec3 if per_channel else "float"
    tex, tex_args, fetch = (("sampler2D lut", "lut", "textureLod(lut, ") if glsl else
                            ("Texture2D lut, SamplerState lut_sampler", "lut, lut_sampler",
                             "lut.SampleLevel(lut_sampler, "))
    lines = [_header(meta, falloff, lang), ""]
    lines += [f"{const} {n} = {v};  // {c}" for n, v, c in consts]
    lines += [f"{const.replace('float', vec3)} {n} = {vec3}({n}_R, {n}_G, {n}_B);  // R, G, B" for n in vectors]
    lines.append("")
    lines += _angle_and_uv_lines(names, lang)
    lines += [f"{vec3} cdrf_lut_value({tex}, float kappa_per_mm, float cos_theta) {{",
              f"    return {fetch}cdrf_lut_uv(kappa_per_mm, cos_theta), 0.0).rgb;",
              "}",
              ""]
    if falloff.uses_fresnel:
        lines += _fresnel_lines(ftype)
    lines += _falloff_lines(falloff, names, vec3, ftype)
    lines += ["// the one place the scene's unit enters: 1/scene unit -> 1/mm (sign ignored)",
              "float cdrf_kappa_per_mm(float kappa_per_unit) {",
              "    return abs(kappa_per_unit) / CDRF_SCALE_MM_PER_UNIT;",
              "}",
              "",
              f"{vec3} cdrf_shade({tex}, {vec3} n, {vec3} l, {vec3} v, float kappa_per_unit) {{",
              f"    return cdrf_lut_value({tex_args}, cdrf_kappa_per_mm(kappa_per_unit), dot(n, l))"
              " * cdrf_view_falloff(n, l, v);",
              "}",
              ""]
    return "\n".join(lines)


def _angle_and_uv_lines(names: set, lang: str) -> list[str]:
    """``cdrf_angle``, ``cdrf_angle_squared`` and ``cdrf_lut_uv`` in GLSL or HLSL: one text, the
    language's names swapped in."""
    vec2, note = ("vec2", " (Mesa's acos: 1.6e-4 rad)") if lang == "glsl" else ("float2", "")
    clamp_note = "GL_CLAMP_TO_EDGE" if lang == "glsl" else "CLAMP addressing"
    out = ["// acos(x) / sqrt(1 - x) on 0..1: Abramowitz & Stegun 4.4.46 (acos error <= 2e-8 rad)",
           "float cdrf_acos_p(float x) {",
           "    return ((((((-0.0012624911 * x + 0.0066700901) * x - 0.0170881256) * x + 0.0308918810) * x",
           "             - 0.0501743046) * x + 0.0889789874) * x - 0.2145988016) * x + 1.5707963050;",
           "}",
           "",
           f"// the angle of a cosine c in -1..1, 0..pi, within 4e-7 rad in float32{note}",
           "float cdrf_angle(float c) {",
           "    float a = abs(c);",
           "    float r = sqrt(max(1.0 - a, 0.0)) * cdrf_acos_p(a);",
           "    return c < 0.0 ? 3.14159265 - r : r;",
           "}",
           "",
           "// the squared angle of a cosine c in 0..1 (rad^2), with no square root; within 3e-7 of it in float32",
           "float cdrf_angle_squared(float c) {",
           "    float p = cdrf_acos_p(c);",
           "    return (1.0 - c) * p * p;",
           "}",
           "",
           f"{vec2} cdrf_lut_uv(float kappa_per_mm, float cos_theta) {{",
           "    cos_theta = clamp(cos_theta, -1.0, 1.0);"]
    if "CDRF_THETA_MIN_RAD" in names:
        out.append("    float u = (cdrf_angle(cos_theta) - CDRF_THETA_MIN_RAD) / (CDRF_THETA_MAX_RAD - CDRF_THETA_MIN_RAD);")
    else:
        out.append("    float u = 0.5 * cos_theta + 0.5;")
    return out + [
        "    float v = (kappa_per_mm - CDRF_KAPPA_MIN_PER_MM) / (CDRF_KAPPA_MAX_PER_MM - CDRF_KAPPA_MIN_PER_MM);",
        f"    // clamp to the edge texel centres: {clamp_note} whatever the sampler says",
        "    u = clamp(u, 0.5 / CDRF_LUT_WIDTH, 1.0 - 0.5 / CDRF_LUT_WIDTH);",
        "    v = clamp(v, 0.5 / CDRF_LUT_HEIGHT, 1.0 - 0.5 / CDRF_LUT_HEIGHT);",
        f"    return {vec2}(u, v);",
        "}",
        "",
    ]


def _falloff_lines(falloff: Falloff, names: set, vec: str, ftype: str = "float") -> list[str]:
    """``cdrf_view_falloff(n, l, v)`` in GLSL (vec = "vec3") or HLSL ("float3"): the same text but the type.

    ``ftype``: what it returns, "float", or ``vec`` with per-channel constants (V of R, G, B).
    The body is the model's own (:meth:`core.falloff.Falloff.shader_body`).
    """
    out = [f"{ftype} cdrf_view_falloff({vec} n, {vec} l, {vec} v) {{",
           "    float cos_phi = dot(n, v);"]
    out += falloff.shader_body(names, vec)
    return out + ["}", ""]


def _fresnel_lines(ftype: str = "float") -> list[str]:
    """The exit Fresnel transmittance in GLSL or HLSL (the same text in both); ``ftype`` the type of
    ``CDRF_FRESNEL_ETA`` and of the result ("float", or "vec3" / "float3" per channel)."""
    return [
        "// 1 - unpolarised Fresnel reflectance at exit cosine c (reciprocal: the same law as entry from air)",
        f"{ftype} cdrf_fresnel_t(float c) {{",
        "    c = clamp(c, 0.0, 1.0);",
        f"    {ftype} ct = sqrt(max(1.0 - (1.0 - c * c) / (CDRF_FRESNEL_ETA * CDRF_FRESNEL_ETA), 0.0));",
        f"    {ftype} rs = (c - CDRF_FRESNEL_ETA * ct) / max(c + CDRF_FRESNEL_ETA * ct, 1e-30);",
        f"    {ftype} rp = (CDRF_FRESNEL_ETA * c - ct) / max(CDRF_FRESNEL_ETA * c + ct, 1e-30);",
        "    return 1.0 - 0.5 * (rs * rs + rp * rp);",
        "}",
        "",
    ]


def _header(meta: dict, fall: Falloff, lang: str) -> str:
    if fall.per_channel:
        fall_text = f"{fall.model} per channel (R, G, B): {fall.header_text()}"
    elif fall.model == "none":
        fall_text = "none (V = 1)"
    else:
        fall_text = f"{fall.model}, {fall.header_text()}"
    u_text = ("theta = acos(N.L), " f"{float(meta['theta_min_deg']):g}..{float(meta['theta_max_deg']):g} deg"
              if meta["u_axis"] == "theta" else "N.L, u = 0.5 * N.L + 0.5")
    source = meta.get("source", {}) or {}
    scale = float(meta.get("scene_scale_mm_per_unit", 1.0))
    unit_text = f"1 unit = {scale:g} mm" + (f", {meta['_unit']}" if meta.get("_unit") else "")
    tex = ("uniform sampler2D cdrf_lut;" if lang == "glsl"
           else "Texture2D cdrf_lut; SamplerState cdrf_lut_sampler;")
    call = ("vec3 radiance = albedo * light_rgb * cdrf_shade(cdrf_lut, N, L, V, kappa_per_unit);" if lang == "glsl"
            else "float3 radiance = albedo * light_rgb * "
                 "cdrf_shade(cdrf_lut, cdrf_lut_sampler, N, L, V, kappa_per_unit);")
    return "\n".join([
        f"// cdrf-lut/1 sampler ({lang.upper()}), generated from lut.json "
        f"({source.get('software', 'cdrf-lab')}; session {source.get('session', '-')}).",
        f"// LUT {int(meta['width'])}x{int(meta['height'])}, u: {u_text}; v: kappa "
        f"{float(meta['kappa_min_per_mm']):g}..{float(meta['kappa_max_per_mm']):g} /mm; view falloff: {fall_text}.",
        "// Usage:",
        f"//   {tex}   // lut.exr: RGB float or half, linear filtering, no mipmaps,",
        ROW_ORDER_NOTE,
        f"//   {call}",
        "//   N, L, V: unit normal, unit vector to the light, unit vector to the camera (same space);",
        f"//   kappa_per_unit: per-vertex mean curvature in 1/scene unit ({unit_text}), interpolated (sign ignored);",
        "//     cdrf_kappa_per_mm divides it by CDRF_SCALE_MM_PER_UNIT, once: do not convert it before.",
        "//   Shade in linear light; encode to sRGB once, at display.",
    ])


def glsl_snippet(lut_meta, *, unit: str | None = None) -> str:
    """GLSL (3.30 core / ES 3.00 and later) functions that shade with a ``cdrf-lut/1`` texture.

    Defines ``cdrf_lut_uv``, ``cdrf_lut_value``, ``cdrf_view_falloff`` and
    ``cdrf_shade(sampler2D lut, vec3 n, vec3 l, vec3 v, float kappa_per_unit) -> vec3``
    (LUT(kappa, theta) * V(phi)); no ``#version`` line, so it can be pasted into a shader.
    The viewer compiles exactly this text.

    Parameters
    ----------
    lut_meta : dict or Lut
        ``lut.json`` content; see :func:`shader_constants`.
    unit : str, optional
        The scene unit in words for the header (``"m (Unity unit)"``); the number is
        ``scene_scale_mm_per_unit``.

    Examples
    --------
    >>> meta = {"width": 181, "height": 64, "u_axis": "theta", "theta_min_deg": 0.0,
    ...         "theta_max_deg": 180.0, "kappa_min_per_mm": 0.0, "kappa_max_per_mm": 0.07,
    ...         "view_falloff": {"model": "gaussian", "c_deg": PAPER_C_DEG, "a": 0.0}}
    >>> "vec3 cdrf_shade(sampler2D lut" in glsl_snippet(meta)
    True
    """
    return _snippet(lut_meta, "glsl", unit)


def hlsl_snippet(lut_meta, *, unit: str | None = None) -> str:
    """HLSL (Shader Model 4+) mirror of :func:`glsl_snippet`: same constants, same functions.

    ``cdrf_shade(Texture2D lut, SamplerState s, float3 n, float3 l, float3 v, float kappa_per_unit)``.
    The sampler should be linear and clamp; the snippet clamps to the edge texel centres itself.

    Examples
    --------
    >>> meta = {"width": 181, "height": 64, "u_axis": "ndotl", "kappa_min_per_mm": 0.0,
    ...         "kappa_max_per_mm": 0.07, "view_falloff": {"model": "none"}}
    >>> "static const float CDRF_LUT_WIDTH = 181.0;" in hlsl_snippet(meta)
    True
    """
    return _snippet(lut_meta, "hlsl", unit)



def fit_shade_lines(lang: str) -> str:
    """``cdrf_fit_shade(n, l, v, kappa_per_unit)``: the analytic fit (``cdrf_fit_rgb``, appended after the
    snippet by ``lut export``) called like ``cdrf_shade``, the scene unit applied by ``cdrf_kappa_per_mm``."""
    vec3 = "vec3" if lang == "glsl" else "float3"
    return "\n".join([
        "// the analytic fit, called like cdrf_shade (curvature in 1/scene unit), no texture",
        f"{vec3} cdrf_fit_shade({vec3} n, {vec3} l, {vec3} v, float kappa_per_unit) {{",
        "    return cdrf_fit_rgb(dot(n, l), cdrf_kappa_per_mm(kappa_per_unit)) * cdrf_view_falloff(n, l, v);",
        "}",
        "",
    ])


# --------------------------------------------------------------------------- numpy mirror
def view_falloff_reference(view_falloff: dict, cos_phi, tilt=None) -> np.ndarray:
    """The view falloff V(phi) of ``cdrf_view_falloff``, in numpy (float64).

    ``exp(-phi^2 / c^2) + a`` with ``phi = arccos(clip(cos_phi, 0, 1))`` (paper section 3.3), the
    Fresnel laws, or 1; shape of ``cos_phi``, or that + (3,) (R, G, B) with ``per_channel``.

    Examples
    --------
    >>> float(view_falloff_reference({"model": "gaussian", "c_deg": 90.0, "a": 0.0}, 0.0))
    0.36787944117144233
    >>> view_falloff_reference({"model": "fresnel", "eta": 1.4, "per_channel": {"R": {"eta": 1.4},
    ...                         "G": {"eta": 1.5}, "B": {"eta": 1.6}}}, [1.0, 0.5]).shape
    (2, 3)
    """
    return from_mapping(view_falloff, "view_falloff").evaluate_cos(cos_phi, tilt)


def shade_reference(lut, n, l, v, kappa_per_unit, *, scene_scale_mm_per_unit: float | None = None) -> np.ndarray:
    """``cdrf_shade`` in numpy: LUT(|kappa| / scale, acos(N.L)) * V(acos(N.V)), shape S + (3,).

    V is one value per point, or R, G, B values where the LUT's view falloff is per channel.

    Parameters
    ----------
    lut : Lut
    n, l, v : array_like (..., 3)
        Unit normal, unit vector to the light, unit vector to the camera.
    kappa_per_unit : array_like (...)
        Mean curvature in 1/scene unit (sign ignored).
    scene_scale_mm_per_unit : float, optional
        Defaults to ``lut.scene_scale_mm_per_unit``.
    """
    scale = lut.scene_scale_mm_per_unit if scene_scale_mm_per_unit is None else scene_scale_mm_per_unit
    n, l, v = (np.asarray(a, dtype=np.float64) for a in (n, l, v))
    cos_theta = np.clip(np.sum(n * l, axis=-1), -1.0, 1.0)
    kappa_per_mm = np.abs(np.asarray(kappa_per_unit, dtype=np.float64)) / scale
    value = sample_lut(lut, kappa_per_mm, np.arccos(cos_theta))
    cos_phi = np.sum(n * v, axis=-1)
    lt = l - cos_theta[..., None] * n
    vt = v - cos_phi[..., None] * n
    d = np.linalg.norm(lt, axis=-1) * np.linalg.norm(vt, axis=-1)
    tilt = np.where(d > 1e-9, np.sum(lt * vt, axis=-1) / np.maximum(d, 1e-300), 0.0)
    model = from_mapping(lut.view_falloff, "view_falloff")
    falloff = model.evaluate_cos(cos_phi, tilt)
    return value * (falloff if model.per_channel else falloff[..., None])
