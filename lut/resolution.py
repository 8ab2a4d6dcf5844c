"""Choose a LUT's resolution by error (core: pure numbers).

A LUT of W x H texels is read by a GPU with bilinear filtering at texel centres and clamp to edge
(docs/FORMATS.md section 7, :func:`lut.io.sample_uv`). Its *reconstruction error* is how far that
reading departs from the full-resolution table, measured at the full table's texel centres:

    err(W, H) = max over cells and channels of |bilinear(T_WxH)(u_i, v_j) - T_full(u_i, v_j)|,

on the LUT's own scale (kappa = 0, theta = 0 is 1; one 8-bit step is 1/255). Bilinear sampling is
separable, so the reconstruction is ``M_v @ T @ M_u^T`` per channel with two sparse interpolation
matrices: a size costs two small matrix products to check.

:func:`choose_size` finds the smallest W x H (fewest texels) whose error is within a limit.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Full-resolution grid of a table built from profiles: 0.25 deg per column, 0.07/280 /mm per row.
FULL_SIZE = (720, 280)
QUANTIZE = (None, "float16", "float32")


def bilinear_matrix(n_coarse: int, n_fine: int) -> np.ndarray:
    """Weights (n_fine, n_coarse): a texel-centre grid of n_coarse read at n_fine texel centres.

    Row i holds the linear-filter weights of coordinate (i + 0.5) / n_fine on a texture of
    n_coarse texels, clamped to the edge texels exactly as :func:`lut.io.sample_uv`.

    Examples
    --------
    >>> bilinear_matrix(2, 4).round(3).tolist()
    [[1.0, 0.0], [0.75, 0.25], [0.25, 0.75], [0.0, 1.0]]
    """
    if n_coarse < 1 or n_fine < 1:
        raise ValueError(f"n_coarse, n_fine: expected >= 1, got {n_coarse}, {n_fine}")
    u = (np.arange(n_fine) + 0.5) / n_fine
    x = np.clip(u * n_coarse - 0.5, 0.0, n_coarse - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(n_coarse - 2, 0))
    fx = x - x0
    x1 = np.minimum(x0 + 1, n_coarse - 1)
    m = np.zeros((n_fine, n_coarse))
    rows = np.arange(n_fine)
    np.add.at(m, (rows, x0), 1.0 - fx)
    np.add.at(m, (rows, x1), fx)
    return m


def quantized(values: np.ndarray, quantize: str | None) -> np.ndarray:
    """``values`` as stored: rounded to float16 or float32, or unchanged (None)."""
    if quantize not in QUANTIZE:
        raise ValueError(f"quantize: expected one of {QUANTIZE}, got {quantize!r}")
    if quantize is None:
        return np.asarray(values, dtype=np.float64)
    return np.asarray(values).astype(quantize).astype(np.float64)


def _lerp_axis(a: np.ndarray, n_fine: int, axis: int) -> np.ndarray:
    """Linear-filter ``a`` along ``axis`` from its texel centres to those of ``n_fine`` texels (clamped)."""
    n = a.shape[axis]
    x = np.clip((np.arange(n_fine) + 0.5) / n_fine * n - 0.5, 0.0, n - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(n - 2, 0))
    x1 = np.minimum(x0 + 1, n - 1)
    shape = [1] * a.ndim
    shape[axis] = n_fine
    fx = (x - x0).reshape(shape)
    return np.take(a, x0, axis=axis) * (1.0 - fx) + np.take(a, x1, axis=axis) * fx


def reconstruct(values: np.ndarray, width: int, height: int) -> np.ndarray:
    """Bilinear reading of ``values`` (h, w, C) at the texel centres of a (height, width) grid.

    The same numbers as :func:`lut.io.sample_uv` at those centres (``M_v @ T @ M_u^T`` with the
    matrices of :func:`bilinear_matrix`), computed axis by axis.
    """
    v = np.asarray(values, dtype=np.float64)
    return _lerp_axis(_lerp_axis(v, int(width), 1), int(height), 0)


def reconstruction_error(values: np.ndarray, reference: np.ndarray, *, quantize: str | None = None) -> float:
    """Max |bilinear(values) - reference| at the reference's texel centres (same axes and ranges)."""
    ref = np.asarray(reference, dtype=np.float64)
    vals = np.asarray(values)
    if vals.ndim == 3 and ref.ndim == 3 and vals.shape[2] == 3 and np.array_equal(vals[..., :1], vals[..., 1:2]) \
            and np.array_equal(vals[..., :1], vals[..., 2:]) and np.array_equal(ref[..., :1], ref[..., 1:2]) \
            and np.array_equal(ref[..., :1], ref[..., 2:]):
        vals, ref = vals[..., :1], ref[..., :1]          # a gray LUT: one channel says it all
    rec = reconstruct(quantized(vals, quantize), ref.shape[1], ref.shape[0])
    return float(np.abs(rec - ref).max())


@dataclass(frozen=True)
class SizeChoice:
    """The outcome of :func:`choose_size`.

    Attributes
    ----------
    width, height : int
        The chosen size.
    max_error : float
        Its reconstruction error (LUT scale).
    limit : float
        The error asked for.
    full_width, full_height : int
        The reference grid.
    evaluations : int
        Sizes tabulated during the search.
    """
    width: int
    height: int
    max_error: float
    limit: float
    full_width: int
    full_height: int
    evaluations: int

    def describe(self) -> str:
        return (f"{self.width}x{self.height} (max error {self.max_error:.2g} = {self.max_error * 255:.2f} 8-bit steps, "
                f"limit {self.limit:.2g}; against the {self.full_width}x{self.full_height} table)")


def choose_size(table: Callable[[int, int], np.ndarray], *, max_error: float, full_size=FULL_SIZE,
                quantize: str | None = None, min_size=(2, 1), widths=(), heights=()) -> SizeChoice:
    """The smallest W x H (fewest texels) whose bilinear reconstruction stays within ``max_error``.

    Parameters
    ----------
    table : callable (width, height) -> ndarray (height, width, C)
        The table's values at the texel centres of a width x height grid over fixed ranges.
    max_error : float
        Limit on the reconstruction error (> 0), on the LUT's scale.
    full_size : (int, int)
        (width, height) of the reference table.
    quantize : {None, "float16", "float32"}
        Round candidate tables as they will be stored before checking them.
    min_size : (int, int)
        Smallest width and height considered.
    widths, heights : sequence of int
        Sizes to try besides the search's own, e.g. an input table's, whose texel centres line up
        with it (an error that bisection would step over: it is not monotone in the size).

    Returns
    -------
    SizeChoice

    Raises
    ------
    ValueError
        ``max_error`` not > 0, or not reachable even at ``full_size`` (with ``quantize``).

    Notes
    -----
    The error is not strictly monotone in W and H (texel centres move with the size), so the
    search bisects each axis and then trades W against H over a range of candidates; the result
    is checked, and its error is exact. Cost: a few dozen tabulations.

    Examples
    --------
    >>> import numpy as np
    >>> def table(w, h):
    ...     u = (np.arange(w) + 0.5) / w
    ...     return np.broadcast_to(u[None, :, None], (h, w, 3))
    >>> choose_size(table, max_error=1e-3, full_size=(64, 8)).height
    1
    """
    if not max_error > 0:
        raise ValueError(f"max_error: expected > 0, got {max_error!r}")
    wf, hf = int(full_size[0]), int(full_size[1])
    w_min, h_min = max(2, int(min_size[0])), max(1, int(min_size[1]))
    if wf < w_min or hf < h_min:
        raise ValueError(f"full_size: expected at least {w_min}x{h_min}, got {wf}x{hf}")
    ref = np.asarray(table(wf, hf), dtype=np.float64)
    cache: dict[tuple[int, int], float] = {}

    def err(w: int, h: int) -> float:
        if (w, h) not in cache:
            cache[(w, h)] = reconstruction_error(table(w, h), ref, quantize=quantize)
        return cache[(w, h)]

    if err(wf, hf) > max_error:
        raise ValueError(f"max_error: {max_error:.3g} is below what {quantize or 'the table'} storage allows "
                         f"(error {err(wf, hf):.3g} at the full {wf}x{hf})")

    def smallest(lo: int, hi: int, ok) -> int:
        """Smallest n in [lo, hi] with ok(n), bisecting (ok(hi) holds)."""
        while lo < hi:
            mid = (lo + hi) // 2
            if ok(mid):
                hi = mid
            else:
                lo = mid + 1
        return hi

    w0 = smallest(w_min, wf, lambda w: err(w, hf) <= max_error)
    h0 = smallest(h_min, hf, lambda h: err(wf, h) <= max_error)
    best = (wf * hf, err(wf, hf), wf, hf)

    def candidates(start: int, stop: int) -> list[int]:
        out, n = [], float(start)
        while int(round(n)) <= stop and len(out) < 10:
            if not out or int(round(n)) != out[-1]:
                out.append(int(round(n)))
            n *= 1.1
        return out

    for w in candidates(w0, min(wf, 2.5 * w0)) + [int(v) for v in widths if w_min <= v <= wf]:
        if err(w, hf) > max_error:
            continue
        h = smallest(h_min if w in widths else h0, hf, lambda h, w=w: err(w, h) <= max_error)
        best = min(best, (w * h, err(w, h), w, h))
    for h in candidates(h0, min(hf, 2.5 * h0)) + [int(v) for v in heights if h_min <= v <= hf]:
        if err(wf, h) > max_error:
            continue
        w = smallest(w_min if h in heights else w0, wf, lambda w, h=h: err(w, h) <= max_error)
        best = min(best, (w * h, err(w, h), w, h))
    for w in widths:
        for h in heights:
            if w_min <= w <= wf and h_min <= h <= hf and err(int(w), int(h)) <= max_error:
                best = min(best, (int(w) * int(h), err(int(w), int(h)), int(w), int(h)))
    _, e, w, h = best
    return SizeChoice(width=w, height=h, max_error=e, limit=float(max_error), full_width=wf, full_height=hf,
                      evaluations=len(cache) + 1)
