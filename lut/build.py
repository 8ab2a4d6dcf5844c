"""Build the curvature x angle LUT from calibrated theta profiles (core: pure numbers).

Paper sections 3.5-3.6 with docs/METHOD.md's decisions:

- along theta, each profile is resampled to the LUT columns by the same mirrored-ghost spline
  that filled its unmeasured ends (``knot-aware`` Catmull-Rom, zero slope at 0 and 180 deg);
- across curvature, the measured rows (kappa = 1/r) are interpolated per column with a spline on
  the real kappa spacing (``knot-aware`` Catmull-Rom by default; ``uniform`` alias
  ``paper-literal`` is the index-uniform spline kept to show its error; ``centripetal`` and
  ``pchip`` also offered; see :mod:`core.splines`);
- the flat limit kappa = 0 is the anchor row: A max(cos theta, 0) (times the entry Fresnel
  transmittance when the calibration fitted a refractive index), with A chosen so that the
  integral of P(theta) sin(theta) equals the value at kappa = 0 of the least-squares line through
  the measured rows' integrals (``flat_limit="trend"``, the default), or that of the flattest
  sphere (``"energy"``, docs/METHOD.md's handle, which real media break: a sphere lets out more light
  than a slab); integrals on a fixed 0.1-degree grid, so A does not depend on the LUT's width;
- above the most curved sphere the LUT holds that sphere's row (clamped) and is flagged;
- negatives never leave: clamped at 0, and the cells clamped are counted;
- scale: each channel is divided by its A, so kappa = 0, theta = 0 is 1.

:class:`LutFunction` is the continuous table (any theta, any kappa) that :func:`build_lut`
samples at texel centres; the resolution search (:mod:`lut.resolution`) samples it too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.falloff import FresnelFalloff, fresnel_eta
from core.splines import METHODS, canonical_method, interpolate, interpolation_weights
from lut.io import Lut

MASK_MEASURED, MASK_FILLED, MASK_EXTRAPOLATED, MASK_VIEW_MODEL = 0, 1, 2, 3
#: cells from the fitted medium (lut_mask.png gray 192): the rows above the spheres (lut.extend) and the lit
#: pole's fill (calibrate.steps.material_pole_fills)
MASK_MATERIAL = 4
#: Across curvature, the default spline: monotone PCHIP. Measured against the simulator's truth
#: (bench/bench_lut.py, 48 truth rows) it errs least (0.15 8-bit steps; knot-aware Catmull-Rom
#: 0.27, paper-literal 0.81) and never dips below zero in the uneven gap between the flat anchor
#: and the largest sphere, where knot-aware Catmull-Rom had 68 cells clamped on the sample session.
DEFAULT_METHOD = "pchip"
#: One 8-bit step on the LUT's scale (kappa = 0, theta = 0 is 1): how errors are quoted.
STEP_8BIT = 1.0 / 255.0
#: The grid on which the flat anchor's amplitude is integrated (degrees, ends included).
_ANCHOR_GRID_DEG = np.linspace(0.0, 180.0, 1801)


@dataclass(frozen=True)
class ProfileRow:
    """One sphere's phi = 0 profile, the input of the builder.

    theta_deg (T,) ascending in [0, 180]; values and stderr (T, C) with C = 1 (gray) or 3
    (R, G, B); measured (T,) bool; ``theta_measured_deg`` the measured span (degrees);
    ``modelled`` (T,) bool, optional: bins seen only obliquely, whose phi = 0 value rests on the
    view model (the LUT mask marks the cells they feed); ``material`` (T,) bool, optional: bins filled from
    the fitted medium (the lit pole's gap, calibrate.steps.material_pole_fills; the mask's MASK_MATERIAL).
    """
    kappa_per_mm: float
    theta_deg: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    measured: np.ndarray
    theta_measured_deg: tuple[float, float]
    modelled: np.ndarray | None = None      # (T,) measured only far from the normal: rests on the view model
    model_stderr: np.ndarray | None = None  # (T, C) model uncertainty (view model, theta fill), shared by all rows
    material: np.ndarray | None = None      # (T,) filled from the fitted medium


@dataclass(frozen=True)
class BuiltLut:
    lut: Lut
    sigma: np.ndarray          # (H, W, 3) total standard uncertainty, same scale as lut.values
    mask: np.ndarray           # (H, W) uint8: 0 measured, 1 filled, 2 extrapolated
    anchor_amplitude: np.ndarray
    report: dict = field(default_factory=dict)
    #: the budget: term name -> (H, W, 3) standard uncertainty; ``sigma`` is their root sum of squares
    sigma_terms: dict = field(default_factory=dict)


#: The default LUT size: 181 columns (1 deg) and 64 rows per 0.07 /mm of kappa range (the spheres' range
#: at the default kappa_max), so a wider range (``--kappa-max 0.5`` for an ear) keeps the row spacing the
#: measured rows were checked at (bench/bench_lut.py) instead of spreading 64 rows over it; at most 1024 rows.
DEFAULT_WIDTH, DEFAULT_ROWS_PER_007 = 181, 64
MAX_DEFAULT_ROWS = 1024


def default_size(kappa_max_per_mm: float) -> tuple[int, int]:
    """(width, height) of a LUT whose size was not asked for, for a kappa range up to ``kappa_max_per_mm``.

    >>> default_size(0.07), default_size(0.5)
    ((181, 64), (181, 458))
    """
    k = float(kappa_max_per_mm)
    if not (math.isfinite(k) and k > 0):          # the builder refuses such a range with its own message
        return DEFAULT_WIDTH, DEFAULT_ROWS_PER_007
    rows = math.ceil(DEFAULT_ROWS_PER_007 * k / 0.07 - 1e-9)
    return DEFAULT_WIDTH, int(min(max(rows, DEFAULT_ROWS_PER_007), MAX_DEFAULT_ROWS))


#: How the flat limit (kappa = 0) is scaled when no flat tile was measured (see :func:`flat_energy_estimates`).
FLAT_LIMITS = ("auto", "energy", "trend")
#: On Monte Carlo transport in the wax (tools/flat_limit_check.py; 8 spheres 15-50 mm, truth a 500 mm sphere)
#: the flattest sphere's energy sets kappa = 0 9.8 % high, the line through E(kappa) 0.6 % low.
#: ``auto``: the trend where there are 3 rows of distinct curvature, else the energy (with a note).
DEFAULT_FLAT_LIMIT = "auto"
#: For each flat-limit estimate, the estimates whose disagreement with it is its uncertainty.
_FLAT_CHECKS = {"energy": ("trend",), "trend": ("trend-quadratic", "energy")}
_TREND_MIN_ROWS = 3


def flat_energy_estimates(kappa_per_mm, energies) -> dict[str, np.ndarray]:
    """Estimates of the flat limit's total exitance E(0) from the rows' E(kappa) = integral P sin(theta).

    ``energy``: the flattest row's E (docs/METHOD.md's handle: exact for a diffusion kernel applied on the
    sphere's surface, too high on real media, whose spheres lose less light to absorption than a slab);
    ``trend``: the least-squares line through E(kappa), evaluated at kappa = 0 (needs 3 rows of
    distinct kappa); ``trend-quadratic``: a parabola instead (needs 4). Their spread is the flat
    limit's uncertainty when no flat tile was measured.

    Parameters
    ----------
    kappa_per_mm : (K,) ascending, > 0
    energies : (K, C)

    Returns
    -------
    dict
        name -> (C,) estimate of E(0).

    Examples
    --------
    >>> import numpy as np
    >>> k = np.array([0.02, 0.03, 0.05]); e = (1.0 + 2.0 * k)[:, None]
    >>> {n: round(float(v[0]), 6) for n, v in flat_energy_estimates(k, e).items()}
    {'energy': 1.04, 'trend': 1.0}
    """
    k = np.asarray(kappa_per_mm, dtype=np.float64)
    e = np.asarray(energies, dtype=np.float64)
    out = {"energy": e[0].copy()}
    if np.unique(k).size >= _TREND_MIN_ROWS:
        out["trend"] = np.polynomial.polynomial.polyfit(k, e, 1)[0]
    if np.unique(k).size >= _TREND_MIN_ROWS + 1:
        out["trend-quadratic"] = np.polynomial.polynomial.polyfit(k, e, 2)[0]
    return out


def _check_rows(rows: list[ProfileRow]) -> int:
    if not rows:
        raise ValueError("rows: expected at least one measured profile")
    c = None
    for i, r in enumerate(rows):
        t = np.asarray(r.theta_deg, dtype=np.float64)
        v = np.asarray(r.values, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0) or t[0] < 0 or t[-1] > 180:
            raise ValueError(f"rows[{i}].theta_deg: expected >= 2 increasing angles in [0, 180] deg")
        if v.ndim != 2 or v.shape[0] != t.size or v.shape[1] not in (1, 3):
            raise ValueError(f"rows[{i}].values: expected shape ({t.size}, 1 or 3), got {v.shape}")
        if np.shape(r.stderr) != v.shape or np.shape(r.measured) != t.shape:
            raise ValueError(f"rows[{i}]: stderr must have the shape of values and measured that of theta_deg")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(r.stderr))):
            raise ValueError(f"rows[{i}]: NaN or Inf in values or stderr")
        if r.model_stderr is not None and (np.shape(r.model_stderr) != v.shape
                                           or not np.all(np.isfinite(r.model_stderr))
                                           or np.any(np.asarray(r.model_stderr) < 0)):
            raise ValueError(f"rows[{i}].model_stderr: expected finite values >= 0 of shape {v.shape}")
        if not (math.isfinite(r.kappa_per_mm) and r.kappa_per_mm >= 0):
            raise ValueError(f"rows[{i}].kappa_per_mm: expected a finite number >= 0, got {r.kappa_per_mm!r}")
        if c is not None and v.shape[1] != c:
            raise ValueError(f"rows[{i}].values: {v.shape[1]} channels, the first row has {c}")
        c = v.shape[1]
    return int(c)


def _to_gray(r: ProfileRow) -> ProfileRow:
    """The paper's gray (section 3.2): the mean of R, G and B; its stderr from independent channels."""
    if r.values.shape[1] == 1:
        return r
    # the model terms are shared by the channels (one view model, one fill): they average, not add in quadrature
    model = None if r.model_stderr is None else np.asarray(r.model_stderr).mean(axis=1, keepdims=True)
    return ProfileRow(r.kappa_per_mm, r.theta_deg, r.values.mean(axis=1, keepdims=True),
                      np.sqrt((np.asarray(r.stderr) ** 2).sum(axis=1, keepdims=True)) / 3.0,
                      r.measured, r.theta_measured_deg, r.modelled, model, r.material)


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
        theta = group[0].theta_deg
        if any(g.theta_deg.shape != theta.shape or not np.allclose(g.theta_deg, theta) for g in group):
            raise ValueError(f"rows: spheres of kappa {k:.6g}/mm have different theta grids; resample them first")
        w = np.stack([1.0 / np.maximum(g.stderr, 1e-12) ** 2 for g in group])
        v = np.stack([g.values for g in group])
        mean = (w * v).sum(axis=0) / w.sum(axis=0)
        se = np.sqrt(1.0 / w.sum(axis=0))
        meas = np.any([g.measured for g in group], axis=0)
        span = (min(g.theta_measured_deg[0] for g in group), max(g.theta_measured_deg[1] for g in group))
        mods = [g.modelled for g in group if g.modelled is not None]
        modelled = np.all(mods, axis=0) if mods else None          # near-normal in any sphere is enough
        models = [g.model_stderr for g in group if g.model_stderr is not None]
        model = (w * np.stack(models)).sum(axis=0) / w.sum(axis=0) if len(models) == len(group) else None
        mats = [g.material for g in group if g.material is not None]
        material = (np.any(mats, axis=0) & ~meas) if mats else None
        out.append(ProfileRow(group[0].kappa_per_mm, theta, mean, se, meas, span, modelled, model, material))
        notes.append(f"{len(group)} spheres share kappa {k:.4f}/mm: averaged into one row")
    return out, notes


def _mirror_knots(theta_deg: np.ndarray, values: np.ndarray):
    """Knots mirrored about 0 and 180 deg (the profile is even there); coinciding ghosts dropped."""
    xk = np.concatenate([-theta_deg[::-1], theta_deg, 360.0 - theta_deg[::-1]])
    yk = np.concatenate([values[::-1], values, values[::-1]])
    keep = np.concatenate([[True], np.diff(xk) > 1e-9])
    return xk[keep], yk[keep], keep


def _theta_resample(r: ProfileRow, theta_out_deg: np.ndarray, *, with_variance: bool):
    xk, yk, keep = _mirror_knots(np.asarray(r.theta_deg, float), np.asarray(r.values, float))
    v = interpolate(xk, yk, theta_out_deg, method="knot-aware")
    if not with_variance:
        return v, None
    wts = interpolation_weights(xk, theta_out_deg)
    sk = np.concatenate([r.stderr[::-1], r.stderr, r.stderr[::-1]])[keep]
    return v, (wts ** 2) @ (sk ** 2)


class LutFunction:
    """The continuous LUT: value at any (kappa, theta), normalised so that kappa = 0, theta = 0 is 1.

    Made by :func:`lut_function`; :meth:`grid` tabulates it on texel centres exactly as
    :func:`build_lut` does (without the uncertainty and mask), for resolution searches.
    """

    def __init__(self, rows: list[ProfileRow], *, method: str, gray: bool, anchor_eta: float | None = None,
                 flat_limit: str = DEFAULT_FLAT_LIMIT, flat_shape=None):
        c = _check_rows(rows)
        if anchor_eta is not None and not 1.0 < anchor_eta < 4.0:
            raise ValueError(f"anchor_eta: expected a refractive index in (1, 4), got {anchor_eta}")
        #: the flat limit's theta shape from elsewhere, (theta_deg, shape) with shape 1 at theta 0 (calibrate's
        #: fitted medium, calibrate.steps.material_flat_shape), or None: :meth:`fresnel_cos_shape`
        self.flat_shape = None if flat_shape is None else check_flat_shape(*flat_shape)
        if flat_limit not in FLAT_LIMITS:
            raise ValueError(f"flat_limit: expected one of {', '.join(FLAT_LIMITS)}, got {flat_limit!r}")
        self.anchor_eta = anchor_eta
        self.method = canonical_method(method)
        rows = [_to_gray(r) for r in rows] if gray else list(rows)
        self.gray = bool(gray or c == 1)
        self.rows, self.notes = _merge_duplicates(sorted(rows, key=lambda r: r.kappa_per_mm))
        self.kappas = np.array([r.kappa_per_mm for r in self.rows])
        self.flat_measured = bool(self.kappas[0] == 0.0)
        t = np.radians(_ANCHOR_GRID_DEG)
        self.flat_limit = "measured" if self.flat_measured else flat_limit
        #: every estimate of the flat amplitude this data allows, name -> (C,); their spread is the flat term
        self.flat_alternatives: dict[str, np.ndarray] = {}
        if self.flat_measured:
            flat, _ = _theta_resample(self.rows[0], _ANCHOR_GRID_DEG, with_variance=False)
            amp = np.maximum(flat, 0.0)[0]
        else:
            shape_integral = np.trapezoid(self.anchor_shape(_ANCHOR_GRID_DEG) * np.sin(t), t)
            energies = np.stack([np.trapezoid(np.maximum(_theta_resample(r, _ANCHOR_GRID_DEG, with_variance=False)[0],
                                                         0.0) * np.sin(t)[:, None], t, axis=0) for r in self.rows])
            self.flat_alternatives = {name: e0 / shape_integral
                                      for name, e0 in flat_energy_estimates(self.kappas, energies).items()}
            if np.any(self.flat_alternatives["energy"] <= 0):
                raise ValueError("rows: the flattest profile integrates to zero; cannot scale the flat anchor")
            if flat_limit == "auto":
                trend = self.flat_alternatives.get("trend")
                flat_limit = "trend" if trend is not None and np.all(trend > 0) else "energy"
                self.flat_limit = flat_limit
                if flat_limit == "energy" and trend is None:
                    self.notes.append(f"flat limit: {self.kappas.size} row(s) of distinct curvature, too few for a "
                                      f"trend ({_TREND_MIN_ROWS}); kappa = 0 scaled to the flattest sphere's energy, "
                                      "which reads high on real media")
                elif flat_limit == "energy":
                    self.notes.append("flat limit: the line through the rows' energies reaches zero before kappa = 0 "
                                      "(rows far from a smooth trend); kappa = 0 scaled to the flattest sphere's "
                                      "energy instead, its uncertainty the disagreement")
            if flat_limit not in self.flat_alternatives:
                raise ValueError(f"flat_limit: {flat_limit!r} needs at least {_TREND_MIN_ROWS} rows of distinct "
                                 f"curvature, got {self.kappas.size}")
            amp = self.flat_alternatives[flat_limit]
        if np.any(amp <= 0):
            raise ValueError("rows: the flat limit's amplitude is not positive; cannot scale the flat anchor")
        self.amplitude = np.asarray(amp, dtype=np.float64)            # (C,)
        #: the flat anchor's standard uncertainty (C,): its disagreement with the next estimate the data allow
        #: (the line with the parabola; with three rows only, with the flattest sphere's energy)
        check = next((n for n in _FLAT_CHECKS.get(self.flat_limit, ()) if n in self.flat_alternatives), None)
        self.flat_sigma = (np.abs(self.flat_alternatives[check] - self.amplitude) if check is not None
                           else np.zeros_like(self.amplitude))
        self.flat_check = check
        self.knots = self.kappas if self.flat_measured else np.concatenate([[0.0], self.kappas])

    def anchor_shape(self, theta_deg) -> np.ndarray:
        """The flat limit's shape, 1 at theta = 0: the given :attr:`flat_shape` (linear between its points,
        its end values beyond them), else :meth:`fresnel_cos_shape`."""
        if self.flat_shape is None:
            return self.fresnel_cos_shape(theta_deg)
        t, v = self.flat_shape
        return np.interp(np.abs(np.asarray(theta_deg, dtype=np.float64)), t, v)

    def fresnel_cos_shape(self, theta_deg) -> np.ndarray:
        """The flat limit's shape of a slab, 1 at theta = 0: max(cos, 0), times the entry Fresnel transmittance
        T(theta) / T(0) when ``anchor_eta`` is given (a flat slab's exitance is proportional to the
        light it lets in, E cos(theta) T(theta); docs/METHOD.md's max(cos, 0) leaves T out)."""
        c = np.cos(np.radians(np.asarray(theta_deg, dtype=np.float64)))
        shape = np.maximum(c, 0.0)
        if self.anchor_eta is not None:
            shape = shape * np.where(c > 0, FresnelFalloff(eta=self.anchor_eta).evaluate(np.arccos(np.clip(c, 0.0, 1.0))),
                                     0.0)
        return shape

    @property
    def kappa_top_per_mm(self) -> float:
        """The most curved measured row: above it the table holds that row (clamped)."""
        return float(self.knots[-1])

    def _knot_values(self, theta_deg: np.ndarray, *, with_variance: bool):
        vals, var = [], []
        for r in self.rows:
            v, s2 = _theta_resample(r, theta_deg, with_variance=with_variance)
            vals.append(v)
            var.append(s2)
        vals = np.stack(vals)                                        # (K, W, C)
        self.theta_ringing = (int(np.any(vals < 0, axis=2).sum()),    # resampling along theta rang below 0
                              float(max(0.0, -vals.min() / float(np.max(self.amplitude)))))
        vals = np.maximum(vals, 0.0)
        if not self.flat_measured:
            anchor = self.anchor_shape(theta_deg)[:, None] * self.amplitude[None, :]
            vals = np.concatenate([anchor[None], vals])
            if with_variance:
                var = [np.zeros_like(anchor)] + var
        return vals, (np.stack(var) if with_variance else None)

    def _knot_model_terms(self, theta_deg: np.ndarray) -> dict[str, np.ndarray]:
        """The model terms at the knots, name -> (K, W, C): each row's view-model and fill uncertainty
        (resampled along theta like its values) and the flat anchor's amplitude uncertainty."""
        c = self.amplitude.size
        rows_term = []
        for r in self.rows:
            if r.model_stderr is None:
                rows_term.append(np.zeros((theta_deg.size, c)))
            else:
                xk, yk, _ = _mirror_knots(np.asarray(r.theta_deg, float), np.asarray(r.model_stderr, float))
                rows_term.append(np.maximum(interpolate(xk, yk, theta_deg, method="knot-aware"), 0.0))
        rows_term = np.stack(rows_term)
        flat = np.zeros_like(rows_term[:1])
        if not self.flat_measured:
            rows_term = np.concatenate([np.zeros_like(rows_term[:1]), rows_term])
            flat = self.anchor_shape(theta_deg)[None, :, None] * self.flat_sigma[None, None, :]
            if self.flat_shape is not None:       # the shape's own term: its disagreement with the slab's
                alt = np.abs(self.anchor_shape(theta_deg) - self.fresnel_cos_shape(theta_deg))
                flat = np.hypot(flat, alt[None, :, None] * self.amplitude[None, None, :])
        flat_term = np.zeros_like(rows_term)
        flat_term[0] = flat[0]
        return {"view_model_and_fill": rows_term, "flat_limit": flat_term}

    def _across_kappa(self, kvals: np.ndarray, kappa_per_mm: np.ndarray) -> np.ndarray:
        k_eval = np.minimum(kappa_per_mm, self.kappa_top_per_mm)
        if self.knots.size == 1:
            return np.repeat(kvals, k_eval.size, axis=0)
        return interpolate(self.knots, kvals, k_eval, method=self.method)

    def raw(self, theta_deg, kappa_per_mm) -> np.ndarray:
        """Unclamped, normalised values (H, W, C) on the outer product of ``kappa_per_mm`` (H,) and ``theta_deg`` (W,)."""
        theta_deg = np.asarray(theta_deg, dtype=np.float64).ravel()
        kappa = np.asarray(kappa_per_mm, dtype=np.float64).ravel()
        kvals, _ = self._knot_values(theta_deg, with_variance=False)
        return self._across_kappa(kvals, kappa) / self.amplitude

    def __call__(self, theta_deg, kappa_per_mm) -> np.ndarray:
        """Values (H, W, 3) clamped at 0 (gray repeated in R, G, B)."""
        out = np.maximum(self.raw(theta_deg, kappa_per_mm), 0.0)
        return np.repeat(out, 3, axis=2) if out.shape[2] == 1 else out

    def grid(self, width: int, height: int, *, kappa_min_per_mm: float = 0.0,
             kappa_max_per_mm: float = 0.07) -> np.ndarray:
        """The table at the texel centres of a (height, width) LUT, shape (H, W, 3)."""
        theta = (np.arange(width) + 0.5) / width * 180.0
        kappa = kappa_min_per_mm + (np.arange(height) + 0.5) / height * (kappa_max_per_mm - kappa_min_per_mm)
        return self(theta, kappa)


def check_flat_shape(theta_deg, shape) -> tuple[np.ndarray, np.ndarray]:
    """(theta_deg, shape) as arrays, checked: at least 2 points, theta strictly increasing within [0, 180],
    shape finite, >= 0 and 1 at the first point (which must be theta 0). ValueError naming what is wrong."""
    t = np.asarray(theta_deg, dtype=np.float64).ravel()
    v = np.asarray(shape, dtype=np.float64).ravel()
    if t.size < 2 or t.size != v.size:
        raise ValueError(f"flat_shape: expected at least 2 (theta, value) pairs of equal length, got {t.size} and {v.size}")
    if not (np.all(np.isfinite(t)) and t[0] == 0.0 and t[-1] <= 180.0 and np.all(np.diff(t) > 0)):
        raise ValueError("flat_shape: expected theta_deg strictly increasing from 0 to at most 180")
    if not (np.all(np.isfinite(v)) and np.all(v >= 0.0) and abs(v[0] - 1.0) < 1e-6):
        raise ValueError("flat_shape: expected finite values >= 0, 1 at theta 0")
    return t, v


def lut_function(rows: list[ProfileRow], *, method: str = DEFAULT_METHOD, gray: bool = True,
                 anchor_eta: float | None = None, flat_limit: str = DEFAULT_FLAT_LIMIT,
                 flat_shape=None) -> LutFunction:
    """The continuous table that :func:`build_lut` samples (see :class:`LutFunction`).

    Examples
    --------
    >>> import numpy as np
    >>> th = np.linspace(0.5, 179.5, 180)
    >>> p = np.maximum(np.cos(np.radians(th)), 0.05)[:, None]
    >>> row = ProfileRow(0.02, th, p, 0.01 * p, np.ones(180, bool), (0.0, 180.0))
    >>> f = lut_function([row])
    >>> f.grid(4, 2).shape
    (2, 4, 3)
    """
    return LutFunction(rows, method=method, gray=gray, anchor_eta=anchor_eta, flat_limit=flat_limit,
                       flat_shape=flat_shape)


def anchor_eta_from(view_falloff) -> float | None:
    """The refractive index a fitted view model carries, for the flat anchor (:func:`core.falloff.fresnel_eta`)."""
    return fresnel_eta(view_falloff)


def build_lut(rows: list[ProfileRow], *, width: int = 181, height: int = 64, kappa_min_per_mm: float = 0.0,
              kappa_max_per_mm: float = 0.07, method: str = DEFAULT_METHOD, gray: bool = True,
              view_falloff: dict | None = None, source: dict | None = None,
              anchor_eta: float | None = None, flat_limit: str = DEFAULT_FLAT_LIMIT, flat_shape=None) -> BuiltLut:
    """Interpolate measured rows into a (height, width) LUT over [kappa_min, kappa_max] x [0, 180] deg.

    Parameters
    ----------
    rows : list of ProfileRow
        At least one; values with C = 1 (gray) or 3 (R, G, B) channels. Rows of equal kappa
        are merged (inverse-variance mean).
    width, height : int
        Columns along theta (>= 2) and rows along kappa (>= 1), texel centres (docs/FORMATS.md section 7).
    method : one of ``core.splines.METHODS`` (or ``"paper-literal"``)
    gray : bool
        True for one gray channel (stored in R, G and B alike); three-channel rows are averaged
        into it (the paper's gray, section 3.2).

    Returns
    -------
    BuiltLut
        ``report`` holds ``clamped_negative_cells`` (cells where the spline went below 0, set
        to 0), ``max_negative_clamped`` (the deepest of them, on the LUT scale),
        ``extrapolated_rows`` and ``anchor_amplitude``.

    Raises
    ------
    ValueError
        Unknown method (the message lists them), bad sizes or rows.
    """
    f = LutFunction(rows, method=method, gray=gray, anchor_eta=anchor_eta, flat_limit=flat_limit, flat_shape=flat_shape)
    if int(width) != width or int(height) != height or width < 2 or height < 1:
        raise ValueError(f"width, height: expected integers, width >= 2 and height >= 1, got {width}x{height}")
    if not kappa_max_per_mm > kappa_min_per_mm >= 0:
        raise ValueError("kappa_min_per_mm, kappa_max_per_mm: expected 0 <= kappa_min < kappa_max")
    width, height = int(width), int(height)
    theta_out = (np.arange(width) + 0.5) / width * 180.0
    k_rows = kappa_min_per_mm + (np.arange(height) + 0.5) / height * (kappa_max_per_mm - kappa_min_per_mm)
    kvals, kvar = f._knot_values(theta_out, with_variance=True)
    kmeas = [(theta_out >= r.theta_measured_deg[0]) & (theta_out <= r.theta_measured_deg[1]) for r in f.rows]
    if not f.flat_measured:
        kmeas = [np.zeros(width, bool)] + kmeas
    knots, k_top = f.knots, f.kappa_top_per_mm
    k_eval = np.minimum(k_rows, k_top)
    out = f._across_kappa(kvals, k_rows)                                  # (H, W, C)
    if knots.size == 1:
        wts = np.ones((height, 1))
    else:
        wts = interpolation_weights(knots, k_eval, method=f.method)
    out_var = np.einsum("hk,kwc->hwc", wts ** 2, kvar)
    # the model terms are shared by every row (one view model, one fill rule, one flat anchor): they
    # propagate linearly (fully correlated), not in quadrature
    terms = {"pixel": np.sqrt(out_var)}
    terms.update({name: np.einsum("hk,kwc->hwc", np.abs(wts), t) for name, t in f._knot_model_terms(theta_out).items()})
    # interpolation across kappa: the other monotone-or-smooth spline's disagreement (zero at the knots)
    other = "knot-aware" if f.method == "pchip" else "pchip"
    terms["interpolation"] = (np.abs(interpolate(knots, kvals, k_eval, method=other) - out)
                              if knots.size > 2 else np.zeros_like(out))
    # above the most curved sphere the table holds its row: there the term is how far the line through the
    # last two rows moves on (the clamp's disagreement with the straight continuation)
    over = k_rows > k_top + 1e-12
    if knots.size >= 2 and np.any(over):
        slope = (kvals[-1] - kvals[-2]) / (knots[-1] - knots[-2])               # (W, C) per 1/mm
        terms["interpolation"][over] = np.abs((k_rows[over] - k_top)[:, None, None] * slope[None])
    negative = out < 0
    theta_cells, theta_depth = f.theta_ringing
    clamped_cells = int(np.any(negative, axis=2).sum()) + theta_cells
    max_negative = max(float(np.max(-out[negative] / np.broadcast_to(f.amplitude, out.shape)[negative]))
                       if negative.any() else 0.0, theta_depth)
    out = np.maximum(out, 0.0)
    # mask: extrapolated above the most curved sphere; filled where a bracketing row was filled
    mask = np.full((height, width), MASK_MEASURED, np.uint8)
    seg = np.clip(np.searchsorted(knots, k_eval, side="right") - 1, 0, max(knots.size - 2, 0))
    for j in range(height):
        lo = kmeas[seg[j]]
        hi = kmeas[min(seg[j] + 1, len(kmeas) - 1)]
        mask[j, ~(lo & hi)] = MASK_FILLED
        if knots.size > 1 and k_eval[j] == knots[seg[j] + 1]:
            mask[j] = np.where(kmeas[seg[j] + 1], MASK_MEASURED, MASK_FILLED)
    # measured cells fed by a bin seen only obliquely rest on the view model
    kmod = [np.zeros(width, bool)] if not f.flat_measured else []
    for r in f.rows:
        if r.modelled is None:
            kmod.append(np.zeros(width, bool))
        else:
            idx = np.clip(np.searchsorted(r.theta_deg, theta_out), 1, r.theta_deg.size - 1)
            near = np.where(np.abs(r.theta_deg[idx - 1] - theta_out) <= np.abs(r.theta_deg[idx] - theta_out), idx - 1, idx)
            kmod.append(np.asarray(r.modelled, bool)[near])
    for j in range(height):
        on_model = kmod[seg[j]] | kmod[min(seg[j] + 1, len(kmod) - 1)]
        mask[j, (mask[j] == MASK_MEASURED) & on_model] = MASK_VIEW_MODEL
    # filled cells fed by a bin the fitted medium filled (the lit pole's gap) come from the material
    kmat = [np.zeros(width, bool)] if not f.flat_measured else []
    for r in f.rows:
        kmat.append(np.zeros(width, bool) if r.material is None
                    else np.interp(theta_out, r.theta_deg, np.asarray(r.material, dtype=np.float64)) > 0.5)
    if any(k.any() for k in kmat):
        for j in range(height):
            from_material = kmat[seg[j]] | kmat[min(seg[j] + 1, len(kmat) - 1)]
            mask[j, (mask[j] == MASK_FILLED) & from_material] = MASK_MATERIAL
    extrapolated = k_rows > k_top + 1e-12
    mask[extrapolated] = MASK_EXTRAPOLATED
    scale = 1.0 / f.amplitude
    out = out * scale
    terms = {name: t * scale for name, t in terms.items()}
    sigma = np.sqrt(sum(t ** 2 for t in terms.values()))
    if out.shape[2] == 1:
        out = np.repeat(out, 3, axis=2)
        sigma = np.repeat(sigma, 3, axis=2)
        terms = {name: np.repeat(t, 3, axis=2) for name, t in terms.items()}
    lut = Lut(values=out.astype(np.float32), u_axis="theta", theta_min_deg=0.0, theta_max_deg=180.0,
              kappa_min_per_mm=kappa_min_per_mm, kappa_max_per_mm=kappa_max_per_mm,
              view_falloff=view_falloff or {"model": "none"},
              measured_kappa_per_mm=tuple(float(k) for k in f.kappas), source=source or {},
              extra={"interpolation": f.method, "channels_meaning": "gray" if f.gray else "rgb"})
    report = {"method": f.method, "clamped_negative_cells": clamped_cells, "max_negative_clamped": max_negative,
              "view_model_cells": int((mask == MASK_VIEW_MODEL).sum()),
              "clamped_negative_theta_samples": theta_cells,
              "extrapolated_rows": int(extrapolated.sum()), "anchor_amplitude": f.amplitude.tolist(),
              "flat_limit": {"method": f.flat_limit, "checked_against": f.flat_check,
                             "shape": "fresnel-cos" if f.flat_shape is None or f.flat_measured else "given",
                             "sigma_rel": (f.flat_sigma / f.amplitude).tolist(),
                             "alternatives_rel": {n: (a / f.amplitude).tolist() for n, a in f.flat_alternatives.items()}},
              "uncertainty": uncertainty_budget(out, terms, mask),
              "notes": list(f.notes)}
    return BuiltLut(lut=lut, sigma=sigma.astype(np.float32), mask=mask, anchor_amplitude=f.amplitude, report=report,
                    sigma_terms={n: t.astype(np.float32) for n, t in terms.items()})


def uncertainty_budget(values: np.ndarray, terms: dict[str, np.ndarray], mask: np.ndarray, *,
                       strong: float = 0.05) -> dict:
    """Each term's share of the uncertainty, relative to the value, over the strong cells.

    A cell is strong where its value is at least ``strong`` times its row's maximum (the cells whose
    relative error means something). Per term and in total: the median and the 90th percentile of
    sigma / value, overall and per mask class (measured, filled, extrapolated, on the view model, from the
    fitted material).
    """
    v = values.mean(axis=2)
    rowmax = np.maximum(v.max(axis=1, keepdims=True), 1e-300)
    sel = v >= strong * rowmax
    names = {MASK_MEASURED: "measured", MASK_FILLED: "filled", MASK_EXTRAPOLATED: "extrapolated",
             MASK_VIEW_MODEL: "view_model", MASK_MATERIAL: "material"}
    total = np.sqrt(sum(t ** 2 for t in terms.values()))

    def stats(t, where):
        r = (t.mean(axis=2) / np.maximum(v, 1e-300))[where]
        return {"median_rel": float(np.median(r)), "p90_rel": float(np.percentile(r, 90))} if r.size else None

    out = {"strong_cells": int(sel.sum()), "terms": {}, "by_mask": {}}
    for name, t in list(terms.items()) + [("total", total)]:
        out["terms"][name] = stats(t, sel)
    for code, name in names.items():
        s = stats(total, sel & (mask == code))
        if s is not None:
            out["by_mask"][name] = {**s, "cells": int((sel & (mask == code)).sum())}
    return out


def compare_methods(rows: list[ProfileRow], *, reference: str = "knot-aware", methods=METHODS,
                    threshold_steps: float = 0.5, **kw) -> dict:
    """Build with every method and say which cells each changes against ``reference``, and by how much.

    Parameters
    ----------
    rows, **kw
        As :func:`build_lut` (``width``, ``height``, ``kappa_max_per_mm``, ``gray``, ...).
    reference : str
        The method the others are measured against.
    methods : sequence of str
    threshold_steps : float
        A cell counts as changed where any channel moves by more than this many 8-bit steps.

    Returns
    -------
    dict
        method -> ``max_abs``, ``rms`` (LUT scale), ``max_steps_8bit``, ``rms_steps_8bit``,
        ``cells_changed`` (over ``threshold_steps``), ``cells_changed_over_1e-3``,
        ``changed_kappa_per_mm`` / ``changed_theta_deg`` ([lo, hi] of the changed cells, or
        None), ``max_at`` ({kappa_per_mm, theta_deg}), ``by_interval`` (one entry per gap
        between knots: its kappa ends and the largest change there in 8-bit steps), and
        ``clamped_negative_cells`` of that method.
    """
    ref_built = build_lut(rows, method=reference, **kw)
    ref = ref_built.lut.values.astype(np.float64)
    lut = ref_built.lut
    kappa = lut.kappa_centres_per_mm()
    theta = np.degrees(lut.theta_centres_rad())
    knots = np.concatenate([[0.0], np.array(lut.measured_kappa_per_mm)])
    knots = np.unique(np.concatenate([knots, [max(lut.kappa_max_per_mm, knots[-1])]]))
    out = {}
    for m in methods:
        built = ref_built if canonical_method(m) == canonical_method(reference) else build_lut(rows, method=m, **kw)
        d = built.lut.values.astype(np.float64) - ref
        cell = np.abs(d).max(axis=2)
        changed = cell > threshold_steps * STEP_8BIT
        j, i = np.unravel_index(int(np.argmax(cell)), cell.shape)
        rows_changed = np.nonzero(changed.any(axis=1))[0]
        cols_changed = np.nonzero(changed.any(axis=0))[0]
        by_interval = []
        for lo, hi in zip(knots[:-1], knots[1:]):
            sel = (kappa >= lo) & (kappa < hi) if hi < knots[-1] else (kappa >= lo)
            if sel.any():
                by_interval.append({"kappa_per_mm": [float(lo), float(hi)],
                                    "max_steps_8bit": float(cell[sel].max() / STEP_8BIT)})
        out[m] = {
            "max_abs": float(cell.max()), "rms": float(np.sqrt(np.mean(d ** 2))),
            "max_steps_8bit": float(cell.max() / STEP_8BIT),
            "rms_steps_8bit": float(np.sqrt(np.mean(d ** 2)) / STEP_8BIT),
            "cells_changed": int(changed.sum()), "cells_changed_over_1e-3": int((cell > 1e-3).sum()),
            "changed_kappa_per_mm": ([float(kappa[rows_changed[0]]), float(kappa[rows_changed[-1]])]
                                     if rows_changed.size else None),
            "changed_theta_deg": ([float(theta[cols_changed[0]]), float(theta[cols_changed[-1]])]
                                  if cols_changed.size else None),
            "max_at": {"kappa_per_mm": float(kappa[j]), "theta_deg": float(theta[i])},
            "by_interval": by_interval,
            "clamped_negative_cells": built.report["clamped_negative_cells"],
        }
    return out
