"""Compare two LUTs: where, by how much and in which channel they differ.

``compare_luts(a, b)`` works on ``a``'s texel grid; ``b`` is resampled onto it with the same
bilinear, clamp-to-edge lookup a shader makes (:func:`lut.io.sample_lut`) when the two grids or
axes differ. The difference is ``a - b``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.fileio import write_bytes_atomic
from lut.io import Lut, sample_lut, u_from_theta, v_from_kappa

CHANNELS = ("R", "G", "B")
KAPPA_REGIONS = ("measured", "extrapolated")
THETA_REGIONS = ("theta<90", "theta>=90")


@dataclass(frozen=True)
class DiffStats:
    """Statistics of a - b over a set of cells (and channels).

    Attributes
    ----------
    n_values : int
        Number of values (cells x channels) in the set; 0 for an empty region, where the other
        fields are NaN and ``channel_at_max`` is "".
    max_abs, rms, mean : float
        max |a - b|, sqrt(mean (a - b)^2), mean (a - b) (the bias).
    value_at_max : float
        The signed a - b where |a - b| is largest.
    kappa_at_max_per_mm, theta_at_max_deg : float
        Where that is (a's texel centre).
    channel_at_max : str
    """
    n_values: int
    max_abs: float
    rms: float
    mean: float
    value_at_max: float
    kappa_at_max_per_mm: float
    theta_at_max_deg: float
    channel_at_max: str


@dataclass(frozen=True)
class ComparisonResult:
    """What :func:`compare_luts` found.

    Attributes
    ----------
    difference : ndarray (H, W, 3), float64
        a - b on a's texel grid (rows = kappa, row 0 = kappa_min; columns = a's u axis).
    kappa_per_mm : ndarray (H,)
        a's row centres.
    theta_deg : ndarray (W,)
        a's column centres as theta (degrees), also for an N.L axis.
    overall : DiffStats
    per_channel : dict str -> DiffStats
        Keys "R", "G", "B".
    per_region : dict str -> DiffStats
        Keys "measured/theta<90", "measured/theta>=90", "extrapolated/theta<90",
        "extrapolated/theta>=90". "extrapolated" rows lie beyond the largest of a's
        ``measured_kappa_per_mm``; if a lists none, every row counts as measured.
    resampled : bool
        Whether b was resampled (grids or axes differ).
    b_clamped_fraction : float
        Share of a's cells outside b's domain, where b's edge texels were repeated.
    notes : tuple of str
    """
    difference: np.ndarray
    kappa_per_mm: np.ndarray
    theta_deg: np.ndarray
    overall: DiffStats
    per_channel: dict = field(default_factory=dict)
    per_region: dict = field(default_factory=dict)
    resampled: bool = False
    b_clamped_fraction: float = 0.0
    notes: tuple = ()


def _same_grid(a: Lut, b: Lut) -> bool:
    if a.values.shape != b.values.shape or a.u_axis != b.u_axis:
        return False
    if (a.kappa_min_per_mm, a.kappa_max_per_mm) != (b.kappa_min_per_mm, b.kappa_max_per_mm):
        return False
    return a.u_axis == "ndotl" or (a.theta_min_deg, a.theta_max_deg) == (b.theta_min_deg, b.theta_max_deg)


def _stats(diff: np.ndarray, mask: np.ndarray, kappa: np.ndarray, theta_deg: np.ndarray) -> DiffStats:
    """diff (H, W, 3); mask (H, W, 3) bool selecting the values."""
    n = int(mask.sum())
    if n == 0:
        nan = float("nan")
        return DiffStats(0, nan, nan, nan, nan, nan, nan, "")
    sel = np.where(mask, np.abs(diff), -1.0)
    j, i, c = np.unravel_index(int(np.argmax(sel)), diff.shape)
    vals = diff[mask]
    return DiffStats(n_values=n, max_abs=float(np.abs(diff[j, i, c])), rms=float(np.sqrt(np.mean(vals * vals))),
                     mean=float(np.mean(vals)), value_at_max=float(diff[j, i, c]),
                     kappa_at_max_per_mm=float(kappa[j]), theta_at_max_deg=float(theta_deg[i]),
                     channel_at_max=CHANNELS[c])


def compare_luts(a: Lut, b: Lut) -> ComparisonResult:
    """Compare ``a`` with ``b`` on ``a``'s texel grid.

    Parameters
    ----------
    a, b : Lut
        Any sizes and axes (theta or N.L); ``b`` is sampled at ``a``'s texel centres with
        :func:`lut.io.sample_lut` when the grids differ, exactly as a shader would read it
        (bilinear, clamp to edge), else compared texel for texel.

    Returns
    -------
    ComparisonResult
        ``difference = a - b``; statistics overall, per channel and per region.

    Examples
    --------
    >>> import numpy as np
    >>> a = Lut(values=np.ones((2, 3, 3)))
    >>> b = Lut(values=np.full((2, 3, 3), 0.75))
    >>> compare_luts(a, b).overall.max_abs
    0.25
    """
    kappa = a.kappa_centres_per_mm()
    theta_rad = a.theta_centres_rad()
    theta_deg = np.degrees(theta_rad)
    notes = []
    same = _same_grid(a, b)
    if same:
        b_on_a = b.values.astype(np.float64)
        clamped = 0.0
    else:
        kk, tt = np.meshgrid(kappa, theta_rad, indexing="ij")
        b_on_a = sample_lut(b, kk, tt)
        u, v = u_from_theta(b, tt), v_from_kappa(b, kk)
        eps = 1e-9
        outside = (u < -eps) | (u > 1 + eps) | (v < -eps) | (v > 1 + eps)
        clamped = float(outside.mean())
        notes.append(f"b resampled onto a's {a.width}x{a.height} grid ({b.width}x{b.height}, "
                     f"u axis {b.u_axis} -> {a.u_axis})")
        if clamped > 0:
            notes.append(f"{100 * clamped:.1f}% of a's cells lie outside b's domain (b's edge texels repeated)")
    if a.view_falloff != b.view_falloff:
        notes.append(f"view falloffs differ (a {a.view_falloff}, b {b.view_falloff}): "
                     "only the tables are compared")
    diff = a.values.astype(np.float64) - b_on_a
    shape = diff.shape
    everywhere = np.ones(shape, dtype=bool)
    overall = _stats(diff, everywhere, kappa, theta_deg)
    per_channel = {}
    for c, name in enumerate(CHANNELS):
        m = np.zeros(shape, dtype=bool)
        m[:, :, c] = True
        per_channel[name] = _stats(diff, m, kappa, theta_deg)
    if a.measured_kappa_per_mm:
        beyond = kappa > max(a.measured_kappa_per_mm) * (1 + 1e-9)
    else:
        beyond = np.zeros(kappa.shape, dtype=bool)
    lit = theta_deg < 90.0
    per_region = {}
    for kname, krows in (("measured", ~beyond), ("extrapolated", beyond)):
        for tname, tcols in (("theta<90", lit), ("theta>=90", ~lit)):
            m = np.broadcast_to((krows[:, None] & tcols[None, :])[:, :, None], shape)
            per_region[f"{kname}/{tname}"] = _stats(diff, m, kappa, theta_deg)
    return ComparisonResult(difference=diff, kappa_per_mm=kappa, theta_deg=theta_deg, overall=overall,
                            per_channel=per_channel, per_region=per_region, resampled=not same,
                            b_clamped_fraction=clamped, notes=tuple(notes))


def format_comparison(result: ComparisonResult, *, labels: tuple[str, str] = ("a", "b")) -> str:
    """A short plain-text table of ``result`` (one row per scope).

    Examples
    --------
    >>> import numpy as np
    >>> r = compare_luts(Lut(values=np.ones((2, 3, 3))), Lut(values=np.ones((2, 3, 3))))
    >>> print(format_comparison(r).splitlines()[0])
    a - b: max |diff| 0 (at kappa 0.0175 /mm, theta 30.0 deg, R), RMS 0
    """
    o = result.overall
    lines = [f"{labels[0]} - {labels[1]}: max |diff| {o.max_abs:.4g} (at kappa {o.kappa_at_max_per_mm:.4g} /mm, "
             f"theta {o.theta_at_max_deg:.1f} deg, {o.channel_at_max}), RMS {o.rms:.4g}"]
    header = f"{'scope':<24} {'values':>7} {'max|diff|':>10} {'RMS':>10} {'mean':>10}  at (kappa /mm, theta deg, ch)"
    lines += [header, "-" * len(header)]
    rows = [("all", o)] + [(f"channel {k}", s) for k, s in result.per_channel.items()] + list(result.per_region.items())
    for name, s in rows:
        if s.n_values == 0:
            lines.append(f"{name:<24} {0:>7} {'-':>10} {'-':>10} {'-':>10}  -")
            continue
        lines.append(f"{name:<24} {s.n_values:>7} {s.max_abs:>10.4g} {s.rms:>10.4g} {s.mean:>+10.3g}  "
                     f"({s.kappa_at_max_per_mm:.4g}, {s.theta_at_max_deg:.1f}, {s.channel_at_max})")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


# --------------------------------------------------------------------------- picture
#: A blue - white - red diverging map (ColorBrewer RdBu, 5 classes, reversed), sRGB 8-bit.
_DIVERGING_RGB = np.array([[5, 113, 176], [146, 197, 222], [247, 247, 247], [244, 165, 130], [202, 0, 32]],
                          dtype=np.float64)


def diverging_colours(x: np.ndarray) -> np.ndarray:
    """Map x in [-1, 1] (clipped) to sRGB uint8, shape x.shape + (3,): -1 blue, 0 white, +1 red."""
    x = np.clip(np.nan_to_num(np.asarray(x, dtype=np.float64)), -1.0, 1.0)
    stops = np.linspace(-1.0, 1.0, len(_DIVERGING_RGB))
    rgb = np.stack([np.interp(x, stops, _DIVERGING_RGB[:, k]) for k in range(3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def difference_image(result: ComparisonResult, *, limit: float | None = None, scale: int | None = None
                     ) -> tuple[np.ndarray, float]:
    """The signed difference as an sRGB image: R, G and B panels side by side.

    Parameters
    ----------
    limit : float, optional
        |a - b| shown at full colour (default: the largest |a - b|, or 1 if the LUTs agree).
    scale : int, optional
        Pixels per texel (default: enough for panels about 256 px wide).

    Returns
    -------
    (image, limit): image (rows, cols, 3) uint8 RGB, rows = kappa (kappa_min at the top, as in
    the LUT), columns = a's u axis; panels separated by 2 gray pixels.
    """
    diff = result.difference
    h, w = diff.shape[:2]
    if limit is None:
        limit = result.overall.max_abs if result.overall.max_abs > 0 else 1.0
    if not (math.isfinite(limit) and limit > 0):
        raise ValueError(f"limit: expected a positive finite value, got {limit}")
    if scale is None:
        scale = max(1, math.ceil(256 / w))
    if int(scale) != scale or scale < 1:
        raise ValueError(f"scale: expected an integer >= 1, got {scale}")
    scale = int(scale)
    gap = np.full((h * scale, 2, 3), 128, dtype=np.uint8)
    panels = []
    for c in range(3):
        img = diverging_colours(diff[:, :, c] / limit)
        img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
        panels += [img, gap]
    return np.concatenate(panels[:-1], axis=1), float(limit)


def write_difference_png(result: ComparisonResult, path, *, limit: float | None = None,
                         scale: int | None = None) -> float:
    """Write :func:`difference_image` as an 8-bit sRGB PNG, whole or not at all.

    Returns the limit used (|a - b| at full red or blue).
    """
    import cv2

    img, limit = difference_image(result, limit=limit, scale=scale)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[:, :, ::-1]))  # OpenCV wants BGR
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode the difference PNG")
    write_bytes_atomic(path, buf.tobytes())
    return limit
