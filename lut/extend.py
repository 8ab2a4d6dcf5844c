"""The LUT above the most curved sphere from a fitted material (core: pure numbers).

:func:`lut.build.build_lut` holds the most curved sphere's row above it (``MASK_EXTRAPOLATED``).
:func:`extend_with_material` replaces those rows by the fitted medium's prediction, anchored on the
measured top row so that the table is continuous there:

    LUT(kappa, theta) = LUT(kappa_top, theta) + [P(kappa, theta) - P(kappa_top, theta)] / A,

with P the material model's phi = 0 row on the rows' scale (``calibrate.material`` fitted in mode
"curvature", where P carries the per-theta-bin scale; composed by ``app/calibrate_job.py``: lut never
imports calibrate, so the model comes in as a function) and A the LUT's flat amplitude. Only the
model's *change* with curvature is used: on Monte Carlo media the fitted dipole's own rows are 10-50 %
off at small radii, the anchored change from the top sphere 3-34 % at 12-5 mm, about half the error of
holding the row (docs/METHOD.md, "The material behind the LUT").

The cells are marked :data:`MASK_MATERIAL` (lut_mask.png gray 192). Their uncertainty keeps the top
row's terms but ``interpolation`` (there the held row's error, which these rows do not hold) and
adds two: ``material_fit`` (the fit's parameter covariance propagated through the difference) and ``material_model`` (the anchored dipole's error against Monte Carlo truth, a
relative error growing with kappa - kappa_top: :data:`MODEL_ERROR_TABLE`).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from lut.build import MASK_EXTRAPOLATED, MASK_MATERIAL, BuiltLut, uncertainty_budget
from lut.io import Lut

#: The anchored extension's relative RMS error against Monte Carlo truth (the material fitted in mode
#: "curvature"), as (kappa - kappa_top per mm, relative error): 1.2 x the worst channel of the worst
#: medium (wax, wax_forward, skin1) measured at that step by bench/bench_material.py -- 6.3 % (20 -> 15
#: mm), 10.1 % (20 -> 12 mm), 13.5 % (15 -> 8 mm), 33.6 % (15 -> 5 mm). Linear between the points;
#: beyond the last, linear with the last segment's slope, capped at 1. Measured on three media with one
#: g each: a statement about them, not a bound for every material.
MODEL_ERROR_TABLE = ((0.0, 0.0), (0.0167, 0.076), (0.0333, 0.121), (0.0583, 0.162), (0.1333, 0.403))


def model_error_rel(dkappa_per_mm) -> np.ndarray:
    """:data:`MODEL_ERROR_TABLE` at ``dkappa_per_mm`` (kappa above the top sphere)."""
    x = np.array([p[0] for p in MODEL_ERROR_TABLE])
    y = np.array([p[1] for p in MODEL_ERROR_TABLE])
    d = np.maximum(np.asarray(dkappa_per_mm, dtype=np.float64), 0.0)
    slope = (y[-1] - y[-2]) / (x[-1] - x[-2])
    out = np.where(d <= x[-1], np.interp(d, x, y), y[-1] + slope * (d - x[-1]))
    return np.minimum(out, 1.0)


def extend_with_material(built: BuiltLut, model_delta, *, description: str = "the fitted material") -> BuiltLut:
    """``built`` with its rows above the most curved sphere from the material model.

    Parameters
    ----------
    built : BuiltLut
        From :func:`lut.build.build_lut` (u axis theta).
    model_delta : callable
        ``model_delta(kappa_per_mm (K,), kappa_top_per_mm, theta_deg (W,)) -> (delta, sigma[, model])``,
        each (K, W, C): the new row at kappa minus the held top row, on the profile rows' scale, the
        standard uncertainty of that difference from the fit, and optionally the model's own error
        (``material_model``; without it, :data:`MODEL_ERROR_TABLE`, the anchored dipole's). C = 3
        (R, G, B) or 1; a gray LUT takes the channels' mean.

    Returns
    -------
    BuiltLut
        The same object when no row lies above the top sphere; else a new one with values, sigma,
        ``sigma_terms`` (plus ``material_fit`` and ``material_model``), mask and report updated
        (``material_rows``, ``uncertainty`` recomputed, with ``by_mask.material``, and a note).
    """
    lut = built.lut
    rows = np.nonzero(np.any(built.mask == MASK_EXTRAPOLATED, axis=1))[0]
    if rows.size == 0 or not lut.measured_kappa_per_mm:
        return built
    if lut.u_axis != "theta":
        raise ValueError("built: expected a LUT on the theta axis (as build_lut makes it)")
    k_top = float(max(lut.measured_kappa_per_mm))
    kappa = lut.kappa_centres_per_mm()[rows]
    theta = np.degrees(lut.theta_centres_rad())
    out = [np.asarray(a, dtype=np.float64) for a in model_delta(kappa, k_top, theta)]
    delta, dsig = out[0], out[1]
    msig = out[2] if len(out) > 2 else None
    if delta.shape[:2] != (rows.size, theta.size) or dsig.shape != delta.shape or (
            msig is not None and msig.shape != delta.shape):
        raise ValueError(f"model_delta: expected arrays of shape ({rows.size}, {theta.size}, C), got {delta.shape}")
    gray = lut.extra.get("channels_meaning") == "gray"
    amp = np.atleast_1d(np.asarray(built.anchor_amplitude, dtype=np.float64))
    if gray:
        delta = delta.mean(axis=2, keepdims=True)
        dsig = dsig.mean(axis=2, keepdims=True)          # the channels share the parameters: linear mean
        msig = None if msig is None else msig.mean(axis=2, keepdims=True)
    if delta.shape[2] != amp.size:
        raise ValueError(f"model_delta: {delta.shape[2]} channel(s), the LUT has {amp.size}")
    if not (np.all(np.isfinite(delta)) and np.all(np.isfinite(dsig)) and (msig is None or np.all(np.isfinite(msig)))):
        raise ValueError("model_delta: NaN or Inf in the material model's rows")
    top = lut.values[rows].astype(np.float64)            # the held top row (already on the LUT scale)
    ext = top + delta / amp                               # gray: (K, W, 1) broadcast over R, G, B
    clamped = int(np.any(ext < 0, axis=2).sum())
    # the model's relative error applies to what the model moved from: a cell the model drove below 0
    # (clamped) is where it is most wrong, so its error is scaled by the larger of the held and model values
    if msig is None:
        model_term = model_error_rel(kappa - k_top)[:, None, None] * np.maximum(np.abs(top), np.abs(ext))
    else:
        model_term = np.broadcast_to(msig / amp, ext.shape)
    ext = np.maximum(ext, 0.0)
    fit_term = np.broadcast_to(dsig / amp, ext.shape)
    values = lut.values.astype(np.float64).copy()
    values[rows] = ext
    terms = {n: np.asarray(t, dtype=np.float64).copy() for n, t in built.sigma_terms.items()}
    shape = values.shape
    if "interpolation" in terms:
        # above the top sphere the builder's interpolation term is the straight continuation's disagreement
        # with the held row: an error of holding the row, which these rows no longer do (material_model
        # is theirs instead)
        terms["interpolation"][rows] = 0.0
    terms["material_fit"] = np.zeros(shape)
    terms["material_model"] = np.zeros(shape)
    terms["material_fit"][rows] = fit_term
    terms["material_model"][rows] = model_term
    sigma = np.sqrt(sum(t ** 2 for t in terms.values()))
    mask = built.mask.copy()
    mask[rows] = MASK_MATERIAL
    new_lut = replace(lut, values=values.astype(np.float32),
                      extra={**lut.extra, "above_spheres": "material"})
    report = dict(built.report)
    budget = uncertainty_budget(values, terms, mask)
    v = values.mean(axis=2)
    strong = v >= 0.05 * np.maximum(v.max(axis=1, keepdims=True), 1e-300)
    sel = strong & (mask == MASK_MATERIAL)
    if sel.any():
        r = (sigma.mean(axis=2) / np.maximum(v, 1e-300))[sel]
        budget["by_mask"]["material"] = {"median_rel": float(np.median(r)), "p90_rel": float(np.percentile(r, 90)),
                                         "cells": int(sel.sum())}
    report["uncertainty"] = budget
    report["material_rows"] = int(rows.size)
    report["notes"] = list(report.get("notes", [])) + [
        f"kappa {kappa[0]:.4g}..{kappa[-1]:.4g} /mm ({rows.size} rows above the most curved sphere, kappa "
        f"{k_top:.4g} /mm): from {description}, " + (
            f"anchored on that sphere's row (mask 192); their uncertainty includes the model's error against "
            f"Monte Carlo truth, {100 * model_error_rel(kappa[-1] - k_top):.0f} % at the top row" if msig is None else
            "continuous with that sphere's row (mask 192); their uncertainty includes the model's own (its "
            "stated model term)") + (f"; {clamped} cells clamped at 0" if clamped else "")]
    return replace(built, lut=new_lut, sigma=sigma.astype(np.float32), mask=mask, report=report,
                   sigma_terms={n: t.astype(np.float32) for n, t in terms.items()})
