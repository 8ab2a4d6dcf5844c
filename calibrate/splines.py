"""Catmull-Rom splines on irregular knots, with the variants the method needs (core: pure numbers).

All variants are cubic Hermite segments between consecutive knots; they differ in the tangents:

- ``"knot-aware"``: m_k = (y_{k+1} - y_{k-1}) / (x_{k+1} - x_{k-1}), the Catmull-Rom (cardinal,
  tension 0) tangent on the real knot spacing. Equals the paper's spline where knots are even.
- ``"uniform"`` (``paper-literal``): the textbook Catmull-Rom that treats the knots as evenly
  spaced by index, m_k = (y_{k+1} - y_{k-1}) / 2 per index step, evaluated in the index
  parameter. Kept only to show the error it makes on uneven knots.
- ``"centripetal"``: the Barry-Goldman pyramid with knot parameter t_{k+1} = t_k + |P_{k+1} - P_k|^0.5
  over the points P = (x, y) (Yuksel et al. 2011), evaluated at the given x by solving x(t) = x.
  It does not overshoot where the knots are uneven.
- ``"pchip"``: monotone piecewise cubic (Fritsch-Carlson, scipy's PchipInterpolator): no new extrema.

End tangents: one-sided differences unless the caller adds ghost knots (e.g. mirrored about an
axis of symmetry, which gives zero slope there).
"""
from __future__ import annotations

import numpy as np

METHODS = ("knot-aware", "uniform", "centripetal", "pchip")


def _check(x, y):
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"x_knots: expected a 1-D array of at least 2 knots, got shape {x.shape}")
    if y.shape[0] != x.size:
        raise ValueError(f"y_knots: expected {x.size} values along axis 0, got shape {y.shape}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("x_knots: expected strictly increasing knots (merge duplicate knots first)")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("x_knots, y_knots: NaN or Inf")
    return x, y


def _hermite(x, y, m, xe):
    k = np.clip(np.searchsorted(x, xe, side="right") - 1, 0, x.size - 2)
    h = x[k + 1] - x[k]
    t = ((xe - x[k]) / h)
    t = t.reshape(t.shape + (1,) * (y.ndim - 1))
    hh = h.reshape(h.shape + (1,) * (y.ndim - 1))
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * y[k] + (t3 - 2 * t2 + t) * hh * m[k]
            + (-2 * t3 + 3 * t2) * y[k + 1] + (t3 - t2) * hh * m[k + 1])


def knot_aware_tangents(x, y):
    m = np.empty_like(y)
    m[1:-1] = (y[2:] - y[:-2]) / (x[2:] - x[:-2]).reshape((-1,) + (1,) * (y.ndim - 1))
    m[0] = (y[1] - y[0]) / (x[1] - x[0])
    m[-1] = (y[-1] - y[-2]) / (x[-1] - x[-2])
    return m


def _centripetal(x, y, xe):
    """Centripetal Catmull-Rom through (x_k, y_k) per column of y, evaluated where the curve's x = xe.

    The points are first made dimensionless, x by the knot span and each column's y by its range,
    so that the curve (and the result) does not depend on the units of x or y: the centripetal
    parameter ``|P_{k+1} - P_k|^0.5`` mixes both coordinates. Every column is solved at once.
    """
    ycols = y.reshape(x.size, -1)
    span = x[-1] - x[0]
    lo_y = ycols.min(axis=0)
    rng = ycols.max(axis=0) - lo_y
    rng = np.where(rng > 0, rng, 1.0)
    xn = (x - x[0]) / span
    yn = (ycols - lo_y) / rng                                        # (K, M)
    xen = (xe - x[0]) / span
    # ghost end points by reflection so every segment has four control points
    px = np.concatenate([[2 * xn[0] - xn[1]], xn, [2 * xn[-1] - xn[-2]]])
    py = np.concatenate([2 * yn[:1] - yn[1:2], yn, 2 * yn[-1:] - yn[-2:-1]])
    out = np.empty((xe.size, ycols.shape[1]))
    seg = np.clip(np.searchsorted(x, xe, side="right") - 1, 0, x.size - 2)
    for s in np.unique(seg):
        idx = np.nonzero(seg == s)[0]
        qx = np.broadcast_to(px[s:s + 4, None], (4, ycols.shape[1]))   # (4, M)
        qy = py[s:s + 4]                                               # (4, M)
        d = np.hypot(np.diff(qx, axis=0), np.diff(qy, axis=0))
        d = np.maximum(d, 1e-12) ** 0.5
        t = np.concatenate([np.zeros((1, d.shape[1])), np.cumsum(d, axis=0)])   # (4, M)
        # solve x(tt) = xe on [t1, t2] by bisection, all columns at once (x(t) is monotone
        # there for increasing knots: the centripetal curve has no cusp or loop in a segment)
        target = xen[idx][:, None]                                     # (N, 1)
        lo = np.broadcast_to(t[1], (idx.size, t.shape[1])).copy()
        hi = np.broadcast_to(t[2], (idx.size, t.shape[1])).copy()
        for _ in range(48):
            mid = 0.5 * (lo + hi)
            right = _barry_goldman(qx, t, mid) < target
            lo = np.where(right, mid, lo)
            hi = np.where(right, hi, mid)
        out[idx] = _barry_goldman(qy, t, 0.5 * (lo + hi)) * rng + lo_y
    return out.reshape((xe.size,) + y.shape[1:])


def _barry_goldman(p, t, tt):
    """The Barry-Goldman pyramid for one coordinate: p (4, M) control values, t (4, M) knots, tt (N, M)."""
    def lerp(a, b, ta, tb):
        return ((tb - tt) * a + (tt - ta) * b) / (tb - ta)
    a1 = lerp(p[0], p[1], t[0], t[1])
    a2 = lerp(p[1], p[2], t[1], t[2])
    a3 = lerp(p[2], p[3], t[2], t[3])
    b1 = lerp(a1, a2, t[0], t[2])
    b2 = lerp(a2, a3, t[1], t[3])
    return lerp(b1, b2, t[1], t[2])


def interpolate(x_knots, y_knots, x_eval, *, method: str = "knot-aware") -> np.ndarray:
    """Interpolate ``y_knots`` (K, ...) given at ``x_knots`` (K,) to ``x_eval`` (N,) -> (N, ...).

    Outside [x_0, x_K-1] the end segments continue (callers clamp or add ghost knots first).

    Examples
    --------
    >>> import numpy as np
    >>> float(interpolate([0.0, 1.0, 3.0], [0.0, 1.0, 3.0], [2.0])[0])
    2.0
    """
    x, y = _check(x_knots, y_knots)
    xe = np.asarray(x_eval, dtype=np.float64).ravel()
    if method == "knot-aware":
        return _hermite(x, y, knot_aware_tangents(x, y), xe)
    if method == "uniform":
        idx = np.arange(x.size, dtype=np.float64)
        # where an evaluation point sits in index space: its position between the two knots, as a fraction
        k = np.clip(np.searchsorted(x, xe, side="right") - 1, 0, x.size - 2)
        s = k + (xe - x[k]) / (x[k + 1] - x[k])
        return _hermite(idx, y, knot_aware_tangents(idx, y), s)
    if method == "centripetal":
        return _centripetal(x, y, xe)
    if method == "pchip":
        from scipy.interpolate import PchipInterpolator
        return PchipInterpolator(x, y, axis=0, extrapolate=True)(xe)
    raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")


def interpolation_weights(x_knots, x_eval, *, method: str = "knot-aware") -> np.ndarray:
    """The matrix W (N, K) with interpolate(x, y, xe) = W @ y for the linear methods.

    Used to propagate per-knot variances: var(out) = W**2 @ var(y) (independent knots).
    ``pchip`` and ``centripetal`` are not linear in y; their weights are those of ``knot-aware``
    (a first-order propagation).
    """
    x = np.asarray(x_knots, dtype=np.float64)
    lin = method if method in ("knot-aware", "uniform") else "knot-aware"
    return interpolate(x, np.eye(x.size), x_eval, method=lin)
