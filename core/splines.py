"""Catmull-Rom splines on irregular knots, with the variants the method needs (core: pure numbers).

All variants are cubic Hermite segments between consecutive knots; they differ in the tangents
(and ``centripetal`` in the curve's parameter):

- ``"knot-aware"``: the Catmull-Rom (cardinal, tension 0) tangent on the real knot positions,
  m_k = (y_{k+1} - y_{k-1}) / (x_{k+1} - x_{k-1}); on even knots it is the paper's spline. This
  is the paper's Catmull-Rom done on the real kappa spacing. (The Barry-Goldman t = x tangent,
  the slope of the parabola through three knots, was measured and not taken: on smooth simulated
  profiles it is more accurate, 0.97 against 1.45 8-bit steps over 0..1/15 /mm, but it carries
  the noise of the closely spaced spheres into the long gap between the flat anchor and the
  first sphere: 38 against 19 steps from the truth there on the calibrated sample session.)
- ``"uniform"`` (alias ``"paper-literal"``): the textbook Catmull-Rom that treats the
  knots as evenly spaced, m_k = (y_{k+1} - y_{k-1}) / 2 per index step, evaluated at the
  fractional index of x. Kept only to show the error it makes on uneven knots.
- ``"centripetal"``: the Barry-Goldman pyramid (Barry & Goldman 1988) with knot parameter
  t_{k+1} = t_k + |P_{k+1} - P_k|^0.5 over the points P = (x, y) made
  dimensionless (x by the knot span, y by its range) (Yuksel, Schaefer & Keyser 2011), evaluated
  at the given x by solving x(t) = x (tangents shortened where x(t) would turn back, so it stays
  a function of x). It overshoots far less than ``knot-aware`` next to a steep step, but it does
  overshoot; it is not linear in y.
- ``"pchip"``: monotone piecewise cubic (Fritsch & Carlson 1980, scipy's PchipInterpolator):
  between two knots the curve stays within their values (no new extrema, no ringing).

End tangents: one-sided differences (secant slope of the end gap) unless the caller adds ghost
knots (e.g. mirrored about an axis of symmetry, which gives zero slope there).
"""
from __future__ import annotations

import numpy as np

METHODS = ("knot-aware", "uniform", "centripetal", "pchip")
#: Other names accepted for a method.
ALIASES = {"paper-literal": "uniform"}
#: The methods that are linear in y (interpolate(x, a y1 + b y2) = a f(y1) + b f(y2)).
LINEAR_METHODS = ("knot-aware", "uniform")


def canonical_method(method: str) -> str:
    """The name in :data:`METHODS` for ``method`` or one of its :data:`ALIASES`.

    Raises
    ------
    ValueError
        Unknown name; the message lists the choices.

    Examples
    --------
    >>> canonical_method("paper-literal")
    'uniform'
    """
    name = ALIASES.get(method, method)
    if name not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS + tuple(ALIASES))}, got {method!r}")
    return name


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
    """Catmull-Rom tangents on the real knot spacing: m_k = (y_{k+1} - y_{k-1}) / (x_{k+1} - x_{k-1}).

    x (K,) increasing, y (K, ...); returns (K, ...). Ends: the secant slope of the end gap.
    """
    m = np.empty_like(y)
    m[1:-1] = (y[2:] - y[:-2]) / (x[2:] - x[:-2]).reshape((-1,) + (1,) * (y.ndim - 1))
    m[0] = (y[1] - y[0]) / (x[1] - x[0])
    m[-1] = (y[-1] - y[-2]) / (x[-1] - x[-2])
    return m


def _centripetal(x, y, xe):
    """Centripetal Catmull-Rom through (x_k, y_k) per column of y, evaluated where the curve's x = xe.

    The points are first made dimensionless, x by the knot span and each column's y by its range,
    so that the curve (and the result) does not depend on the units of x or y: the centripetal
    parameter ``|P_{k+1} - P_k|^0.5`` mixes both coordinates. Each segment is the Barry-Goldman
    curve in Hermite form (its end tangents); where a tangent is so steep that x(t) would turn
    back (the curve would stop being a function of x), that tangent vector is shortened, keeping
    its direction, to the Fritsch-Carlson bound (x-slope at most 3 times the segment's). Then
    x(t) rises monotonically over each segment and x(t) = xe has one root, found by bisection.
    Every column is solved at once.
    """
    ycols = y.reshape(x.size, -1)
    m = ycols.shape[1]
    span = x[-1] - x[0]
    lo_y = ycols.min(axis=0)
    rng = ycols.max(axis=0) - lo_y
    rng = np.where(rng > 0, rng, 1.0)
    xn = (x - x[0]) / span
    yn = (ycols - lo_y) / rng                                        # (K, M)
    xen = (xe - x[0]) / span
    # ghost end points by reflection so every segment has four control points
    px = np.broadcast_to(np.concatenate([[2 * xn[0] - xn[1]], xn, [2 * xn[-1] - xn[-2]]])[:, None],
                         (x.size + 2, m))
    py = np.concatenate([2 * yn[:1] - yn[1:2], yn, 2 * yn[-1:] - yn[-2:-1]])
    d = np.maximum(np.hypot(np.diff(px, axis=0), np.diff(py, axis=0)), 1e-12) ** 0.5     # (K+1, M)
    out = np.empty((xe.size, m))
    seg = np.clip(np.searchsorted(x, xe, side="right") - 1, 0, x.size - 2)
    for s in np.unique(seg):
        idx = np.nonzero(seg == s)[0]
        (x0, x1, x2, x3), (y0, y1, y2, y3) = px[s:s + 4], py[s:s + 4]
        d0, d1, d2 = d[s], d[s + 1], d[s + 2]

        def tangent(a0, a1, a2, da, db):
            """Barry-Goldman tangent at the middle point, times the segment's parameter length d1."""
            return ((a1 - a0) / da - (a2 - a0) / (da + db) + (a2 - a1) / db) * d1
        mx1, my1 = tangent(x0, x1, x2, d0, d1), tangent(y0, y1, y2, d0, d1)
        mx2, my2 = tangent(x1, x2, x3, d1, d2), tangent(y1, y2, y3, d1, d2)
        dx = x2 - x1
        for mx, my in ((mx1, my1), (mx2, my2)):
            shrink = np.where(mx > 3.0 * dx, 3.0 * dx / np.where(mx > 0, mx, 1.0), 1.0)
            shrink = np.where(mx < 0, 0.0, shrink)       # cannot happen for increasing knots; be safe
            mx *= shrink
            my *= shrink
        target = np.broadcast_to(xen[idx][:, None], (idx.size, m))
        lo = np.zeros((idx.size, m))
        hi = np.ones((idx.size, m))
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            right = _hermite_unit(x1, mx1, x2, mx2, mid) < target
            lo = np.where(right, mid, lo)
            hi = np.where(right, hi, mid)
        out[idx] = _hermite_unit(y1, my1, y2, my2, 0.5 * (lo + hi)) * rng + lo_y
    return out.reshape((xe.size,) + y.shape[1:])


def _hermite_unit(p1, m1, p2, m2, s):
    """Cubic Hermite on s in [0, 1] from p1 (tangent m1) to p2 (tangent m2); (M,) ends, (N, M) s."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * p1 + (s3 - 2 * s2 + s) * m1 + (-2 * s3 + 3 * s2) * p2 + (s3 - s2) * m2


def interpolate(x_knots, y_knots, x_eval, *, method: str = "knot-aware") -> np.ndarray:
    """Interpolate ``y_knots`` (K, ...) given at ``x_knots`` (K,) to ``x_eval`` (N,) -> (N, ...).

    Outside [x_0, x_K-1] the end segments continue, except ``centripetal``, which holds the end
    values (callers clamp or add ghost knots first).

    Examples
    --------
    >>> import numpy as np
    >>> float(interpolate([0.0, 1.0, 3.0], [0.0, 1.0, 3.0], [2.0])[0])
    2.0
    """
    method = canonical_method(method)
    x, y = _check(x_knots, y_knots)
    xe = np.asarray(x_eval, dtype=np.float64).ravel()
    if not np.all(np.isfinite(xe)):
        raise ValueError("x_eval: NaN or Inf")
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
        with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):  # subnormal y
            return PchipInterpolator(x, y, axis=0, extrapolate=True)(xe)
    raise AssertionError(method)  # pragma: no cover - canonical_method has checked it


def interpolation_weights(x_knots, x_eval, *, method: str = "knot-aware") -> np.ndarray:
    """The matrix W (N, K) with interpolate(x, y, xe) = W @ y for the linear methods.

    Used to propagate per-knot variances: var(out) = W**2 @ var(y) (independent knots).
    ``pchip`` and ``centripetal`` are not linear in y; their weights are those of ``knot-aware``
    (a first-order propagation).
    """
    x = np.asarray(x_knots, dtype=np.float64)
    method = canonical_method(method)
    lin = method if method in LINEAR_METHODS else "knot-aware"
    return interpolate(x, np.eye(x.size), x_eval, method=lin)
