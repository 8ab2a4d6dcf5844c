"""Build the curvature x angle LUT from calibrated theta profiles (core: pure numbers).

Paper sections 3.5-3.6 with METHOD.md's decisions:
- along theta, each profile is resampled to the LUT columns by the same mirrored-ghost spline
  that filled its unmeasured ends;
- across curvature, the measured rows (kappa = 1/r) are interpolated per column with a spline on
  the real kappa spacing (``knot-aware`` Catmull-Rom by default; ``uniform`` is the paper-literal
  index-uniform spline kept to show its error; ``centripetal`` and ``pchip`` also offered);
- the flat limit kappa = 0 is the anchor row: A max(cos theta, 0), with A chosen so that the
  integral of P(theta) sin(theta) equals that of the flattest measured sphere;
- above the most curved sphere the LUT holds that sphere's row (clamped) and is flagged;
- negatives never leave: clamped at 0, and the cells clamped are counted;
- scale: each channel is divided by its A, so kappa = 0, theta = 0 is 1.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibrate.splines import METHODS, interpolate, interpolation_weights
from lut.io import Lut

MASK_MEASURED, MASK_FILLED, MASK_EXTRAPOLATED = 0, 1, 2


@dataclass(frozen=True)
class ProfileRow:
    """One sphere's phi = 0 profile, the input of the builder.

    theta_deg (T,) ascending in [0, 180]; values and stderr (T, C); measured (T,) bool;
    ``theta_measured_deg`` the measured span.
    """
    kappa_per_mm: float
    theta_deg: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    measured: np.ndarray
    theta_measured_deg: tuple[float, float]


@dataclass(frozen=True)
class BuiltLut:
    lut: Lut
    sigma: np.ndarray          # (H, W, 3) standard error, same scale as lut.values
    mask: np.ndarray           # (H, W) uint8: 0 measured, 1 filled, 2 extrapolated
    anchor_amplitude: np.ndarray
    report: dict = field(default_factory=dict)


def _mirror_resample(theta_deg, values, theta_out_deg):
    xk = np.concatenate([-theta_deg[::-1], theta_deg, 360.0 - theta_deg[::-1]])
    yk = np.concatenate([values[::-1], values, values[::-1]])
    keep = np.concatenate([[True], np.diff(xk) > 1e-9])
    return interpolate(xk[keep], yk[keep], theta_out_deg, method="knot-aware"), (xk[keep], keep)


def _merge_duplicates(rows: list[ProfileRow]) -> tuple[list[ProfileRow], list[str]]:
    """Spheres of the same radius become one knot: the inverse-variance mean of their profiles."""
    out, notes = [], []
    by_k: dict[float, list[ProfileRow]] = {}
    for r in rows:
        by_k.setdefault(round(r.kappa_per_mm, 12), []).append(r)
    for k in sorted(by_k):
        group = by_k[k]
        if len(group) == 1:
            out.append(group[0])
            continue
        w = np.stack([1.0 / np.maximum(g.stderr, 1e-12) ** 2 for g in group])
        v = np.stack([g.values for g in group])
        mean = (w * v).sum(axis=0) / w.sum(axis=0)
        se = np.sqrt(1.0 / w.sum(axis=0))
        meas = np.any([g.measured for g in group], axis=0)
        span = (min(g.theta_measured_deg[0] for g in group), max(g.theta_measured_deg[1] for g in group))
        out.append(ProfileRow(group[0].kappa_per_mm, group[0].theta_deg, mean, se, meas, span))
        notes.append(f"{len(group)} spheres share kappa {k:.4f}/mm: averaged into one row")
    return out, notes


def build_lut(rows: list[ProfileRow], *, width: int = 181, height: int = 64, kappa_min_per_mm: float = 0.0,
              kappa_max_per_mm: float = 0.07, method: str = "knot-aware", gray: bool = True,
              view_falloff: dict | None = None, source: dict | None = None) -> BuiltLut:
    """Interpolate measured rows into a (height, width) LUT over [kappa_min, kappa_max] x [0, 180] deg.

    Parameters
    ----------
    rows : list of ProfileRow
        At least one; values with C = 1 (gray) or 3 (R, G, B) channels.
    method : one of ``calibrate.splines.METHODS``
    gray : bool
        True when the rows hold one gray channel (stored in R, G and B alike).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if not rows:
        raise ValueError("rows: expected at least one measured profile")
    if width < 2 or height < 1:
        raise ValueError(f"width, height: expected width >= 2 and height >= 1, got {width}x{height}")
    rows, notes = _merge_duplicates(rows)
    theta_out = (np.arange(width) + 0.5) / width * 180.0
    kappas = np.array([r.kappa_per_mm for r in rows])
    c = rows[0].values.shape[1]
    # resample each row along theta (values and variances through the same linear weights)
    vals, var, meas_cols = [], [], []
    for r in rows:
        v, (xk, keep) = _mirror_resample(r.theta_deg, r.values, theta_out)
        wts = interpolation_weights(xk, theta_out)
        sk = np.concatenate([r.stderr[::-1], r.stderr, r.stderr[::-1]])[keep]
        vals.append(v)
        var.append((wts ** 2) @ (sk ** 2))
        meas_cols.append((theta_out >= r.theta_measured_deg[0]) & (theta_out <= r.theta_measured_deg[1]))
    vals = np.maximum(np.stack(vals), 0.0)           # (K, W, C)
    var = np.stack(var)
    # the flat anchor: A max(cos, 0) with the flattest sphere's integral of P sin(theta)
    t = np.radians(theta_out)
    flat = vals[0]
    integral = np.trapezoid(flat * np.sin(t)[:, None], t, axis=0)
    amp = integral / 0.5                  # the integral of max(cos, 0) sin over [0, pi] is 1/2
    if np.any(amp <= 0):
        raise ValueError("rows: the flattest profile integrates to zero; cannot scale the flat anchor")
    anchor = np.maximum(np.cos(t), 0.0)[:, None] * amp[None, :]
    knots = np.concatenate([[0.0], kappas]) if kappas[0] > 0 else kappas
    kvals = np.concatenate([anchor[None], vals]) if kappas[0] > 0 else vals
    kvar = np.concatenate([np.zeros_like(anchor)[None], var]) if kappas[0] > 0 else var
    kmeas = [np.zeros(width, bool)] + meas_cols if kappas[0] > 0 else meas_cols
    k_rows = kappa_min_per_mm + (np.arange(height) + 0.5) / height * (kappa_max_per_mm - kappa_min_per_mm)
    k_top = knots[-1]
    k_eval = np.minimum(k_rows, k_top)
    if knots.size == 1:
        out = np.repeat(kvals, height, axis=0)
        out_var = np.repeat(kvar, height, axis=0)
    else:
        out = interpolate(knots, kvals, k_eval, method=method)             # (H, W, C)
        wts = interpolation_weights(knots, k_eval, method=method)
        out_var = np.einsum("hk,kwc->hwc", wts ** 2, kvar)
    negative = out < 0
    clamped_cells = int(np.any(negative, axis=2).sum())
    max_negative = float(-out[negative].min()) if negative.any() else 0.0
    out = np.maximum(out, 0.0)
    # mask: extrapolated above the most curved sphere; filled where the bracketing rows were filled
    mask = np.full((height, width), MASK_MEASURED, np.uint8)
    seg = np.clip(np.searchsorted(knots, k_eval, side="right") - 1, 0, max(knots.size - 2, 0))
    for j in range(height):
        lo = kmeas[seg[j]]
        hi = kmeas[min(seg[j] + 1, len(kmeas) - 1)]
        mask[j, ~(lo & hi)] = MASK_FILLED
        if knots.size > 1 and k_eval[j] == knots[seg[j] + 1]:
            mask[j] = np.where(kmeas[seg[j] + 1], MASK_MEASURED, MASK_FILLED)
    mask[k_rows > k_top + 1e-12] = MASK_EXTRAPOLATED
    scale = 1.0 / amp
    out = out * scale
    sigma = np.sqrt(out_var) * scale
    if gray or c == 1:
        out = np.repeat(out[..., :1], 3, axis=2)
        sigma = np.repeat(sigma[..., :1], 3, axis=2)
    lut = Lut(values=out.astype(np.float32), u_axis="theta", theta_min_deg=0.0, theta_max_deg=180.0,
              kappa_min_per_mm=kappa_min_per_mm, kappa_max_per_mm=kappa_max_per_mm,
              view_falloff=view_falloff or {"model": "none"},
              measured_kappa_per_mm=tuple(float(k) for k in kappas), source=source or {},
              extra={"interpolation": method, "channels_meaning": "gray" if (gray or c == 1) else "rgb"})
    report = {"method": method, "clamped_negative_cells": clamped_cells, "max_negative_clamped": max_negative * float(scale.max()),
              "extrapolated_rows": int((k_rows > k_top + 1e-12).sum()), "anchor_amplitude": amp.tolist(),
              "notes": notes}
    return BuiltLut(lut=lut, sigma=sigma.astype(np.float32), mask=mask, anchor_amplitude=amp, report=report)


def compare_methods(rows: list[ProfileRow], **kw) -> dict:
    """Build with every method and report how far each departs from ``knot-aware`` (max and RMS)."""
    ref = build_lut(rows, method="knot-aware", **kw).lut.values
    out = {}
    for m in METHODS:
        v = build_lut(rows, method=m, **kw).lut.values
        d = v - ref
        out[m] = {"max_abs": float(np.abs(d).max()), "rms": float(np.sqrt(np.mean(d ** 2))),
                  "cells_changed_over_1e-3": int((np.abs(d).max(axis=2) > 1e-3).sum())}
    return out
