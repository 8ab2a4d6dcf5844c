"""The one display encoding: linear light to sRGB (IEC 61966-2-1), in numpy and in GLSL.

Shading is done in linear light everywhere; the framebuffer holds linear float values. A PNG is
encoded by :func:`encode_srgb8` (after any supersampling, which averages linear values); a window
by the display pass :data:`SRGB_ENCODE_GLSL`, the same formula (tested equal). Nothing else applies
a transfer function.
"""
from __future__ import annotations

import numpy as np

#: GLSL of :func:`linear_to_srgb` (clamped to 0..1 first), for the interactive display pass.
SRGB_ENCODE_GLSL = """
vec3 srgb_encode(vec3 linear) {
    vec3 c = clamp(linear, 0.0, 1.0);
    vec3 lo = 12.92 * c;
    vec3 hi = 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055;
    return mix(hi, lo, vec3(lessThanEqual(c, vec3(0.0031308))));
}
"""


#: GLSL of :func:`srgb_to_linear`: colour maps are defined in display values (the curvature view's gray
#: is proportional to curvature on screen) and decoded to linear, so that the one encode shows them as meant.
SRGB_DECODE_GLSL = """
vec3 srgb_decode(vec3 encoded) {
    vec3 e = clamp(encoded, 0.0, 1.0);
    vec3 lo = e / 12.92;
    vec3 hi = pow((e + 0.055) / 1.055, vec3(2.4));
    return mix(hi, lo, vec3(lessThanEqual(e, vec3(0.04045))));
}
"""


def linear_to_srgb(linear) -> np.ndarray:
    """sRGB encoding of linear values, clamped to 0..1 (IEC 61966-2-1, the piecewise curve).

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``. NaN stays NaN.

    Examples
    --------
    >>> linear_to_srgb([0.0, 0.0031308, 0.18, 1.0, 2.0]).round(4).tolist()
    [0.0, 0.0404, 0.4614, 1.0, 1.0]
    """
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_to_linear(encoded) -> np.ndarray:
    """Inverse of :func:`linear_to_srgb` on 0..1 (colour maps given in display values; reading PNGs back).

    Examples
    --------
    >>> float(srgb_to_linear(linear_to_srgb(0.18)).round(6))
    0.18
    """
    e = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(e <= 0.04045, e / 12.92, np.power((e + 0.055) / 1.055, 2.4))


def encode_srgb8(linear) -> np.ndarray:
    """Linear image ``(rows, cols, 3)`` to 8-bit sRGB, rounded to nearest; NaN becomes 0.

    Examples
    --------
    >>> encode_srgb8(np.array([[[0.0, 0.18, 1.0]]])).tolist()
    [[[0, 118, 255]]]
    """
    x = np.nan_to_num(np.asarray(linear, dtype=np.float64), nan=0.0)
    return np.floor(linear_to_srgb(x) * 255.0 + 0.5).astype(np.uint8)
