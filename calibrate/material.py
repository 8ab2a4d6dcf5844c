"""Fit the homogeneous medium behind the calibrated rows (pure numbers): per channel the reduced
scattering and absorption, from every measured phi = 0 profile at once.

The forward model is **the dipole** (Jensen, Marschner, Levoy, Hanrahan 2001) integrated over the lit
sphere with the chord distance, seen along the normal through the exit Fresnel law, plus the single
scattering of the refracted beam (:func:`core.radiance.single_scatter`, anisotropy ``g`` fixed):
the same physics as the dipole simulator (both use :mod:`core.dipole`), on a node grid fixed per
radius so that a fit evaluates it in microseconds (tests check the two agree). It is an
approximation of real transport: the Monte Carlo reference (``core.mc``) differs from it by
a few per cent near the terminator, which is why the fit reports its residual per row and its error
on Monte Carlo media (docs/METHOD.md, "The material behind the LUT").

Parameters, per channel c: the diffusion length ``ld_c = 1 / sigma_tr`` and the transport mean free
path ``mfp_c = 1 / sigma_t'`` (log-parameterised, so both stay positive), and one global scale (the
calibration's radiometric scale is unknown: one number for all channels, the rows' channels being
on one white-balanced scale). ``sigma_t' = 1 / mfp``, ``sigma_a = 1 / (3 ld^2 sigma_t')``,
``sigma_s' = sigma_t' - sigma_a``. The refractive index is fixed (the calibration's Fresnel view
fit gives it; else :data:`DEFAULT_ETA`): at phi = 0 the rows hardly constrain it.

Weights: each bin's ``stderr`` and ``model_stderr`` in quadrature; only measured bins count.
Uncertainties: from the Jacobian at the solution, covariance (J^T J)^-1 scaled by the reduced
chi^2 when it exceeds 1, widened where the rows' errors are coherent along theta (the spheres'
scatter, each row's model term as one shift: :func:`_rows_covariance`), and for rows from a
calibration by :data:`CALIBRATED_ROWS_FLOOR`. Where the fit cannot explain the rows (a non-homogeneous material, a
coating) it says so: a :class:`calibrate.warnings.QaWarning` per row whose relative RMS residual
exceeds :data:`ROW_RESIDUAL_LIMIT`, and one when the reduced chi^2 exceeds :data:`CHI2_LIMIT`.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from calibrate.warnings import QaWarning
from core.dipole import dipole_rd, ring_irradiance, s_nodes
from core.fresnel import fresnel_transmittance
from core.mcsurrogate import Surrogate, SurrogateRowModel, available
from core.radiance import Medium, single_scatter

#: The refractive index when the calibration did not fit one (paraffin-like; stated in docs/METHOD.md).
DEFAULT_ETA = 1.44
#: The phase anisotropy of the single-scattering term (fixed: the phi = 0 rows do not constrain it).
DEFAULT_G = 0.5
#: A row whose relative RMS residual exceeds this is not explained by one homogeneous medium.
ROW_RESIDUAL_LIMIT = 0.05
#: A reduced chi^2 above this says the rows disagree with the model beyond their stated errors.
CHI2_LIMIT = 10.0
#: The fit stops after this many evaluations (not counting the Jacobian's): a flat valley (a channel whose
#: transport mfp the rows do not constrain) otherwise costs seconds for no change in chi^2; the
#: stopped parameters' covariance then says how little they are constrained.
MAX_NFEV = 150
#: forward "mc": a candidate (g, eta) whose reduced chi^2 is within this factor of the best's is not told apart
#: from it by the rows. On the Monte Carlo truth rows of the 15-50 mm spheres (bench/bench_material_mc.py) the
#: wrong g's chi^2 came within 1.12 (g 0.8 wax: the wrong g 0.5 fitted *better*) and 1.22 (the wax) of the right
#: one's, and through calibrate within 1.05: the surrogate's own percent-level error hides the g signal of
#: these radii, while the 3 mm row of the two g differs by 5-9 %. Such candidates are kept together
#: (``MaterialFit.equivalent``): rows beyond the spheres are their mean, their spread part of sigma_model.
CANDIDATES_TOLD_APART = 1.5
#: Bins below this fraction of their row's maximum are left out (deep shadow: noise and fill).
MIN_FRACTION = 0.01
CHANNEL_NAMES = {1: ("gray",), 3: ("R", "G", "B")}
#: forward "mc": bootstrap draws of the surrogate's node noise (each a refit from the solution, ~0.3 s)
BOOTSTRAP_DRAWS = 8
BOOTSTRAP_SEED = 20261218


# --------------------------------------------------------------------------- the forward model
class SphereRowModel:
    """The dipole sphere's phi = 0 row at fixed theta bins: radiance for unit collimated irradiance.

    The ring irradiance J(theta, s) (the entry Fresnel law integrated over the azimuth) is computed
    once per sphere; a medium then costs one matrix-vector product per channel.
    """

    def __init__(self, radius_mm: float, theta_deg, *, eta: float = DEFAULT_ETA, g: float = DEFAULT_G,
                 single_scatter_term: bool = True, n_psi: int = 181):
        if not radius_mm > 0:
            raise ValueError(f"radius_mm: expected > 0, got {radius_mm}")
        self.radius_mm = float(radius_mm)
        self.theta_rad = np.radians(np.asarray(theta_deg, dtype=np.float64))
        self.eta, self.g, self.single = float(eta), float(g), bool(single_scatter_term)
        s, w = s_nodes(self.radius_mm, first_mm=0.02, growth=1.5)
        t = self.theta_rad
        # E(cos) = cos Ft(cos) for cos > 0, from a 4001-point table (within 1e-7 of the law; the
        # law itself on 4 million points costs seconds)
        grid = np.linspace(0.0, 1.0, 4001)
        table = grid * fresnel_transmittance(grid, self.eta)
        j = ring_irradiance(self.radius_mm, t, s, eta=self.eta, n_psi=n_psi,
                            entry=lambda c: np.interp(c, grid, table, left=0.0, right=1.0))
        self._j = j * (w * s)[None, :]                          # (T, S): includes the quadrature weights
        self._s = s
        self._exit = fresnel_transmittance(1.0, self.eta) / np.pi
        self._ss_geometry = np.zeros_like(t)
        if self.single:
            # at phi = 0 the single-scattering term is (sigma_s / sigma_t) times a geometry factor that
            # depends on theta, eta and g only: tabulated once with an absorption-free medium
            n = np.zeros(t.shape + (3,))
            n[:, 2] = 1.0
            l = np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
            self._ss_geometry = single_scatter(n, l, n, Medium((1.0,) * 3, (0.0,) * 3, self.eta), self.g)[:, 0]

    def row(self, sigma_s_prime: float, sigma_a: float) -> np.ndarray:
        """L(theta, phi = 0) (T,) of one channel."""
        out = self._exit * (self._j @ dipole_rd(self._s, sigma_s_prime_per_mm=sigma_s_prime,
                                                      sigma_a_per_mm=sigma_a, eta=self.eta))
        if self.single:
            ss = sigma_s_prime / (1.0 - self.g)
            out = out + ss / (ss + sigma_a) * self._ss_geometry
        return out


#: forward models: the dipole (analytic, any g and eta) and the Monte Carlo surrogate (core.mcsurrogate:
#: every scattering order on a smooth sphere, for the (g, eta) pairs that have a surrogate file)
FORWARD_MODELS = ("dipole", "mc")


@functools.lru_cache(maxsize=8)
def _surrogate(g: float, eta: float, folder: str | None):
    return Surrogate.load(g, eta, folder)


def row_model(forward: str, radius_mm: float, theta_deg, *, eta: float, g: float, single_scatter_term: bool = True,
              surrogate_folder: str | None = None, surrogate=None):
    """The forward model of one sphere's phi = 0 row (an object with ``row(sigma_s', sigma_a)``); ``surrogate``:
    a :class:`core.mcsurrogate.Surrogate` to use instead of the file's (a bootstrap replicate)."""
    if forward == "dipole":
        return SphereRowModel(radius_mm, theta_deg, eta=eta, g=g, single_scatter_term=single_scatter_term)
    if forward == "mc":
        sur = surrogate if surrogate is not None else _surrogate(float(g), float(eta), surrogate_folder)
        return SurrogateRowModel(sur, radius_mm, theta_deg)
    raise ValueError(f"forward: expected one of {', '.join(FORWARD_MODELS)}, got {forward!r}")


def coefficients(ld_mm: float, mfp_mm: float) -> tuple[float, float]:
    """(sigma_s', sigma_a) per mm from the diffusion length 1/sigma_tr and transport mfp 1/sigma_t'."""
    st = 1.0 / mfp_mm
    sa = 1.0 / (3.0 * ld_mm * ld_mm * st)
    return st - sa, sa


# --------------------------------------------------------------------------- the fit
@dataclass(frozen=True)
class RowResidual:
    kappa_per_mm: float
    radius_mm: float
    rel_rms: float          # sqrt(mean((model - value)^2) / mean(value^2)) over the bins used
    chi2_per_bin: float
    bins: int


@dataclass(frozen=True)
class MaterialFit:
    """The fitted medium (module docstring). Per-channel tuples are (R, G, B) or (gray,)."""
    channels: tuple[str, ...]
    sigma_s_prime_per_mm: tuple[float, ...]
    sigma_a_per_mm: tuple[float, ...]
    sigma_s_prime_stderr: tuple[float, ...]
    sigma_a_stderr: tuple[float, ...]
    diffusion_length_mm: tuple[float, ...]
    diffusion_length_stderr: tuple[float, ...]
    transport_mfp_mm: tuple[float, ...]
    transport_mfp_stderr: tuple[float, ...]
    scale: float
    scale_rel_stderr: float
    eta: float
    g: float
    single_scatter: bool
    chi2_reduced: float
    bins: int
    rows: tuple[RowResidual, ...]
    covariance: np.ndarray = field(repr=False)   # of x = (log ld_c..., log mfp_c..., log scale)
    fit_seconds: float = 0.0
    warnings: tuple = ()
    model: str = "dipole + single scattering"
    eta_source: str = "fixed"
    mode: str = "global"
    theta_scale_deg: np.ndarray | None = field(default=None, repr=False)   # mode "curvature": the bins' theta
    theta_scale: np.ndarray | None = field(default=None, repr=False)       # and their scale (U, C)
    forward: str = "dipole"                      # FORWARD_MODELS
    surrogate_folder: str | None = None          # forward "mc": where the surrogate files are (None: core's)
    inside_model: bool = True                    # forward "mc": every fitted row inside the surrogate's grid
    alternatives: tuple = ()                     # forward "mc": (g, eta, reduced chi^2) of every surrogate tried
    covariance_fit: np.ndarray | None = field(default=None, repr=False)   # the rows' part of ``covariance``
    replicates: tuple = field(default=(), repr=False)   # forward "mc": (surrogate, x) per bootstrap draw, linear last
    #: forward "mc": the other candidates' fits (other g or eta) the rows do not tell apart from this one
    #: (:data:`CANDIDATES_TOLD_APART`); rows beyond the spheres are the mean over this fit and them
    equivalent: tuple = field(default=(), repr=False)

    def row_model(self, radius_mm: float, theta_deg):
        return row_model(self.forward, radius_mm, theta_deg, eta=self.eta, g=self.g,
                         single_scatter_term=self.single_scatter, surrogate_folder=self.surrogate_folder)

    def shape_factor(self, theta_deg) -> np.ndarray:
        """(T, C): 1 in mode "global"; in mode "curvature" the per-bin scale at theta (linear between
        bins, the end bins' beyond them)."""
        t = np.asarray(theta_deg, dtype=np.float64)
        if self.theta_scale is None:
            return np.ones((t.size, len(self.channels)))
        return np.stack([np.interp(t, self.theta_scale_deg, self.theta_scale[:, k]) for k in range(len(self.channels))],
                        axis=1)

    def x(self) -> np.ndarray:
        return np.log(np.concatenate([self.diffusion_length_mm, self.transport_mfp_mm, [self.scale]]))

    def predict(self, radius_mm: float, theta_deg, *, x: np.ndarray | None = None, scaled: bool = True) -> np.ndarray:
        """The model's phi = 0 row (T, C) of a sphere of ``radius_mm`` (``scaled``: on the rows' scale)."""
        x = self.x() if x is None else np.asarray(x, dtype=np.float64)
        model = self.row_model(radius_mm, theta_deg)
        return _predict(model, x, len(self.channels), scaled=scaled) * (self.shape_factor(theta_deg) if scaled else 1.0)

    def delta_rows(self, kappa_per_mm, kappa_top_per_mm: float, theta_deg, *, step: float = 1e-4):
        """The model's row at each kappa minus its row at ``kappa_top_per_mm`` (K, T, C) on the rows'
        scale, and the standard uncertainty of that difference from the parameters' covariance
        (linearised: the Jacobian of the difference, so what the two rows share cancels)."""
        c = len(self.channels)
        x0 = self.x()
        top = self.row_model(1.0 / kappa_top_per_mm, theta_deg)
        shape = self.shape_factor(theta_deg)         # mode "curvature": the per-bin scale (its own error left out)
        deltas, sigmas = [], []
        for k in np.atleast_1d(np.asarray(kappa_per_mm, dtype=np.float64)):
            model = self.row_model(1.0 / k, theta_deg)

            def diff(x):
                return _predict(model, x, c) - _predict(top, x, c)
            d0 = diff(x0)
            jac = np.empty(d0.shape + (x0.size,))
            for i in range(x0.size):
                x1 = x0.copy()
                x1[i] += step
                jac[..., i] = (diff(x1) - d0) / step
            deltas.append(d0 * shape)
            sigmas.append(np.sqrt(np.maximum(np.einsum("tci,ij,tcj->tc", jac, self.covariance, jac), 0.0)) * shape)
        return np.stack(deltas), np.stack(sigmas)

    def _stats(self, fn, *, step: float = 1e-4):
        """``fn(factory, x)`` over this fit and its :attr:`equivalent` candidates: their mean, with the root mean
        of their sigma_fit^2 and, in sigma_model, of their sigma_model^2 plus their spread about the mean (each
        candidate as likely: the rows do not tell them apart). One candidate: :meth:`_stats_one`."""
        if not self.equivalent:
            return self._stats_one(fn, step=step)
        parts = [self._stats_one(fn, step=step)] + [f._stats_one(fn, step=step) for f in self.equivalent]
        v = np.mean([p[0] for p in parts], axis=0)
        s_fit = np.sqrt(np.mean([p[1] ** 2 for p in parts], axis=0))
        s_model = np.sqrt(np.mean([p[2] ** 2 + (p[0] - v) ** 2 for p in parts], axis=0))
        return v, s_fit, s_model

    def _stats_one(self, fn, *, step: float = 1e-4):
        """``fn(factory, x)`` (an array) at the solution, with its standard uncertainty from the rows
        (the Jacobian through ``covariance_fit``, or ``covariance`` for the dipole) and, forward "mc", the
        surrogate's: the spread over the bootstrap replicates (each with its own nodes, so the noise at
        the nodes a new radius reads is in it too) and the linear interpolation's difference (returned
        apart: a model error, not noise). Returns (value, sigma_fit, sigma_model)."""
        x0 = self.x()
        cov = self.covariance_fit if self.covariance_fit is not None else self.covariance
        v0 = fn(self.row_model, x0)
        jac = np.empty(v0.shape + (x0.size,))
        for i in range(x0.size):
            x1 = x0.copy()
            x1[i] += step
            jac[..., i] = (fn(self.row_model, x1) - v0) / step
        var = np.maximum(np.einsum("...i,ij,...j->...", jac, cov, jac), 0.0)
        model = np.zeros_like(v0)
        if self.replicates:
            def factory_of(sur):
                return lambda r, th: row_model("mc", r, th, eta=self.eta, g=self.g, surrogate=sur)
            boot = np.array([fn(factory_of(sur), xb) for sur, xb in self.replicates[:-1]])
            if len(boot) >= 2:
                var = var + boot.var(axis=0, ddof=1)
            sur, xl = self.replicates[-1]
            model = np.abs(fn(factory_of(sur), xl) - v0)
        return v0, np.sqrt(var), model

    def extension(self, kappa_per_mm, kappa_top_per_mm: float, theta_deg, top_values, *, blend_dkappa_per_mm: float):
        """Rows above the top sphere for lut.extend (forward "mc"): the model's own row at each kappa on the
        rows' scale, blended linearly from the measured top row (``top_values`` (T, C) at ``theta_deg``) over
        ``blend_dkappa_per_mm`` so the table is continuous there:

            ext(kappa) = P(kappa) + w (top - P(kappa_top)),   w = max(0, 1 - (kappa - kappa_top) / blend)

        Returns (ext - top, sigma_fit, sigma_model), each (K, T, C) (lut.extend's ``model_delta``): the
        measured top row's own uncertainty stays in the LUT's other terms."""
        th = np.asarray(theta_deg, dtype=np.float64)
        ks = np.atleast_1d(np.asarray(kappa_per_mm, dtype=np.float64))
        top = np.asarray(top_values, dtype=np.float64)
        c = len(self.channels)
        w = np.clip(1.0 - (ks - kappa_top_per_mm) / max(blend_dkappa_per_mm, 1e-12), 0.0, 1.0)[:, None, None]

        def rows_at(factory, x):
            shape = self.shape_factor(th)
            p_top = _predict(factory(1.0 / kappa_top_per_mm, th), x, c) * shape
            return np.stack([_predict(factory(1.0 / k, th), x, c) * shape - w[i] * p_top
                             for i, k in enumerate(ks)])

        v, s_fit, s_model = self._stats(rows_at)
        return v + w * top - top, s_fit, s_model

    def row_uncertainty(self, radius_mm: float, theta_deg):
        """The model's row (T, C) on the rows' scale with (sigma_fit, sigma_model), as :meth:`_stats`."""
        th = np.asarray(theta_deg, dtype=np.float64)
        c = len(self.channels)
        return self._stats(lambda factory, x: _predict(factory(radius_mm, th), x, c) * self.shape_factor(th))

    def describe(self) -> str:
        """One line for the report and the console."""
        def per(vals, errs, fmt):
            return ", ".join(f"{v:{fmt}} (not constrained by the rows)" if e > abs(v) else f"{v:{fmt}} +- {e:{fmt}}"
                             for v, e in zip(vals, errs))
        worst = max(self.rows, key=lambda r: r.rel_rms)
        chans = "/".join(self.channels)
        others = ", ".join(f"g {f.g:g} eta {f.eta:.3g} (chi^2 {f.chi2_reduced:.3g})" for f in self.equivalent)
        also = (f"; the rows do not tell it from {others}: rows beyond the spheres are their mean, their spread in "
                "the uncertainty") if others else ""
        return (f"material ({self.model}, {self.mode} fit, eta {self.eta:.3g} {self.eta_source}, g {self.g:g}): "
                f"diffusion length {chans} {per(self.diffusion_length_mm, self.diffusion_length_stderr, '.3g')} mm, "
                f"transport mfp {per(self.transport_mfp_mm, self.transport_mfp_stderr, '.3g')} mm; reduced chi^2 "
                f"{self.chi2_reduced:.3g}, worst row {worst.radius_mm:g} mm at {100 * worst.rel_rms:.1f} % RMS{also}")

    def medium(self) -> Medium:
        """As :class:`core.radiance.Medium` (gray repeated in R, G, B)."""
        s = self.sigma_s_prime_per_mm * (3 if len(self.channels) == 1 else 1)
        a = self.sigma_a_per_mm * (3 if len(self.channels) == 1 else 1)
        return Medium(tuple(s), tuple(a), self.eta)

    def to_summary(self) -> dict:
        """summary.json's ``material`` (docs/FORMATS.md section 5)."""
        def per(values, errs):
            return {ch: {"value": float(v), "stderr": float(e)} for ch, v, e in zip(self.channels, values, errs)}
        return {
            "model": self.model, "mode": self.mode, "eta": self.eta, "eta_source": self.eta_source, "g": self.g,
            "sigma_s_prime_per_mm": per(self.sigma_s_prime_per_mm, self.sigma_s_prime_stderr),
            "sigma_a_per_mm": per(self.sigma_a_per_mm, self.sigma_a_stderr),
            "diffusion_length_mm": per(self.diffusion_length_mm, self.diffusion_length_stderr),
            "transport_mfp_mm": per(self.transport_mfp_mm, self.transport_mfp_stderr),
            "scale": self.scale, "scale_rel_stderr": self.scale_rel_stderr,
            "chi2_reduced": self.chi2_reduced, "bins": self.bins,
            "rows": [{"radius_mm": r.radius_mm, "rel_rms": r.rel_rms, "chi2_per_bin": r.chi2_per_bin, "bins": r.bins}
                     for r in self.rows],
            "fit_seconds": self.fit_seconds, "warnings": [str(w) for w in self.warnings],
            "forward": self.forward,
            **({"inside_model": self.inside_model, "bootstrap_draws": max(len(self.replicates) - 1, 0),
                "alternatives": [{"g": a, "eta": b, "chi2_reduced": c} for a, b, c in self.alternatives],
                "equivalent": [{"g": f.g, "eta": f.eta, "chi2_reduced": f.chi2_reduced} for f in self.equivalent]}
               if self.forward == "mc" else {}),
        }


def _parameter_errors(x: np.ndarray, cov: np.ndarray, c: int) -> dict:
    """MaterialFit's sigma_s', sigma_a and every ``*_stderr`` field from x = (log ld, log mfp, log scale) and its
    covariance: sigma_s' and sigma_a by the delta method with each channel's 2x2 covariance of (log ld, log mfp)."""
    ld, mfp, _ = _unpack(x, c)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    ssp, sa, ssp_se, sa_se = [], [], [], []
    for k in range(c):
        idx = [k, c + k]
        sub = cov[np.ix_(idx, idx)]
        s0, a0 = coefficients(float(ld[k]), float(mfp[k]))
        # d/dlog ld, d/dlog mfp of sigma_a = mfp / (3 ld^2) and sigma_s' = 1/mfp - sigma_a
        da = np.array([-2.0 * a0, a0])
        ds = np.array([2.0 * a0, -1.0 / mfp[k] - a0])
        ssp.append(s0)
        sa.append(a0)
        ssp_se.append(float(np.sqrt(max(ds @ sub @ ds, 0.0))))
        sa_se.append(float(np.sqrt(max(da @ sub @ da, 0.0))))
    return {"sigma_s_prime_per_mm": ssp, "sigma_a_per_mm": sa, "sigma_s_prime_stderr": tuple(ssp_se),
            "sigma_a_stderr": tuple(sa_se),
            "diffusion_length_stderr": tuple(float(ld[k] * sd[k]) for k in range(c)),
            "transport_mfp_stderr": tuple(float(mfp[k] * sd[c + k]) for k in range(c)),
            "scale_rel_stderr": float(sd[2 * c])}


def _with_equivalents(best: MaterialFit, members: list) -> MaterialFit:
    """``best`` with the candidates the rows do not tell apart from it: its parameters stay (what one medium
    with its g and eta says; the lit pole's fill reads them), their covariance adds the candidates' mean
    outer product of differences from them (every candidate as likely, best counted with zero), so the
    stated uncertainty covers the others' parameters too."""
    if not members:
        return best
    c = len(best.channels)
    x = best.x()
    extra = sum(np.outer(f.x() - x, f.x() - x) for f in members) / (len(members) + 1.0)
    cov = best.covariance + extra
    errors = _parameter_errors(x, cov, c)
    return replace(best, covariance=cov, equivalent=tuple(members),
                   **{k: v for k, v in errors.items() if k.endswith("stderr")})


def _unpack(x: np.ndarray, c: int):
    ld = np.exp(x[:c])
    mfp = np.exp(x[c:2 * c])
    return ld, mfp, float(np.exp(x[2 * c]))


def _predict(model: SphereRowModel, x: np.ndarray, c: int, *, scaled: bool = True) -> np.ndarray:
    ld, mfp, scale = _unpack(x, c)
    cols = []
    for k in range(c):
        ssp, sa = coefficients(float(ld[k]), float(mfp[k]))
        cols.append(model.row(ssp, sa))
    out = np.stack(cols, axis=1)
    return out * scale if scaled else out


#: forward "mc": the weight of one unit of log distance outside the surrogate's grid in the residuals
OUTSIDE_WEIGHT = 1e3
#: forward "mc": a medium closer than this (log units) to the grid's edge counts as outside it
EDGE_MARGIN = 1e-3


def _mc_start(data, c: int, sur, radii) -> np.ndarray:
    """A start for the Monte Carlo fit: per channel, the best node of a coarse grid in (1 - a', transport mfp)
    with that channel's own least-squares scale (the channels are fitted apart here, so the search is
    9 x 9 per channel), inside the surrogate's grid for every sphere; one scale, their weighted mean."""
    qs = np.exp(np.linspace(sur.x[0], sur.x[-1], 9))
    lo_m = radii.max() / math.exp(sur.y[-1])
    hi_m = radii.min() / math.exp(sur.y[0])
    ms = np.exp(np.linspace(math.log(lo_m) + 0.05, math.log(hi_m) - 0.05, 9))
    lds, mfps, scales, weights = [], [], [], []
    for k in range(c):
        best = (math.inf, 1.0, 1.0, 1.0, 1.0)
        for q in qs:
            for m in ms:
                st = 1.0 / m
                sa = q * st
                num = den = 0.0
                preds = []
                for _, model, v, se, use, _ in data:
                    pk = model.row(st - sa, sa)
                    u = use[:, k]
                    preds.append(pk)
                    num += float(np.sum((pk * v[:, k] / se[:, k] ** 2)[u]))
                    den += float(np.sum((pk * pk / se[:, k] ** 2)[u]))
                if not den > 0:
                    continue
                s = num / den
                chi = sum(float(np.sum((((s * pk - v[:, k]) / se[:, k]) ** 2)[use[:, k]]))
                          for pk, (_, _, v, se, use, _) in zip(preds, data))
                if chi < best[0]:
                    best = (chi, math.sqrt(m * m / (3.0 * q)), m, s, den)
        lds.append(best[1])
        mfps.append(best[2])
        scales.append(best[3])
        weights.append(best[4])
    scale = float(np.average(scales, weights=weights)) if sum(weights) > 0 else 1.0
    return np.log(np.concatenate([lds, mfps, [max(scale, 1e-300)]]))


#: the sphere-clustered (sandwich) estimate of the rows' covariance needs at least this many spheres
CLUSTER_MIN_ROWS = 3
#: Rows from a calibration (they carry ``model_stderr``): a relative standard uncertainty added to every
#: channel's diffusion length and transport mfp, the calibrated rows' own systematic error that no
#: covariance of theirs sees (on Monte Carlo sessions the waxes' mfp read 2-9 % low in every channel).
#: Set on bench/bench_mc_accuracy.py's 3 one-light sessions as the smallest whole percent that puts all 18
#: of their parameters within 2 sigma (11 of 18 without; 4.5 % is the exact smallest); on 6 held-out sessions
#: (bench/bench_geometry.py --coverage's: another seed, 6 spheres, 640 and 1920 px) 33 of 36 then lie within
#: 2 sigma (24 without, 32 at 4.5 %; bench/bench_material_mc.py --pipeline).
CALIBRATED_ROWS_FLOOR = 0.05


def _rows_covariance(a_inv: np.ndarray, chi2: float, jac: np.ndarray, res: np.ndarray, data) -> np.ndarray:
    """The parameters' covariance from the rows (fitted parameters, at the solution).

    ``(J^T J)^-1`` scaled by the reduced chi^2 treats every bin's error as its own; a calibrated row's
    errors are not (the view model, the fills and the surrogate's shape move a row along theta as a
    whole), and on Monte Carlo sessions that covariance alone left the truth 2-10 sigma away
    (docs/METHOD.md, "The material behind the LUT"). Two terms say how much more the rows allow:

    - **the spheres' scatter**: the cluster-robust (sandwich) covariance with each sphere's row as one
      cluster, ``G / (G - 1) A^-1 (sum_g J_g^T r_g r_g^T J_g) A^-1`` (from :data:`CLUSTER_MIN_ROWS`
      spheres); each parameter takes the larger of its two variances, the correlations ``(J^T J)^-1``'s;
    - **each row's stated model uncertainty as one shift**: the row moved by its ``model_stderr`` in every
      bin at once, through the linearised fit ``dx = A^-1 J_g^T (model_stderr / se)``, added per row.
    """
    cov = a_inv * max(chi2, 1.0)
    sizes = [int(d[4].sum()) for d in data]
    edges = np.concatenate([[0], np.cumsum(sizes)])
    spans = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    if len(spans) >= CLUSTER_MIN_ROWS:
        meat = np.zeros_like(a_inv)
        for a, b in spans:
            u = jac[a:b].T @ res[a:b]
            meat += np.outer(u, u)
        g = len(spans)
        cov_cl = g / (g - 1.0) * a_inv @ meat @ a_inv
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        s = np.sqrt(np.maximum(np.diag(cov), np.diag(cov_cl)))
        cov = cov / np.outer(d, d) * np.outer(s, s)
    for (r, _, _, se, use, _), a, b in zip(data, edges[:-1], edges[1:]):
        ms = getattr(r, "model_stderr", None)
        if ms is None or b == a:
            continue
        ms = np.nan_to_num(np.asarray(ms, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        dx = a_inv @ (jac[a:b].T @ (ms[use] / se[use]))
        cov = cov + np.outer(dx, dx)
    return cov


def _row_arrays(r):
    theta = np.asarray(r.theta_deg, dtype=np.float64)
    v = np.asarray(r.values, dtype=np.float64)
    se = np.asarray(r.stderr, dtype=np.float64)
    if getattr(r, "model_stderr", None) is not None:
        se = np.sqrt(se ** 2 + np.asarray(r.model_stderr, dtype=np.float64) ** 2)
    measured = np.asarray(r.measured, bool)
    if not (np.all(np.isfinite(v[measured])) and np.all(np.isfinite(se[measured]))):
        raise ValueError(f"rows: the {1.0 / r.kappa_per_mm:g} mm row has NaN or Inf in a measured bin "
                         "(value or stderr); expected finite numbers there")
    peak = np.nanmax(np.where(measured[:, None], v, np.nan), axis=0, keepdims=True) if measured.any() else 0.0
    use = measured[:, None] & np.isfinite(v) & (v >= MIN_FRACTION * peak)
    return theta, np.where(np.isfinite(v), v, 0.0), np.where(np.isfinite(se), se, 0.0), use


def fit_material(rows, *, eta: float | None = None, g: float | None = None, single_scatter_term: bool = True,
                 start_ld_mm: float = 8.0, start_mfp_mm: float = 1.5, eta_source: str | None = None,
                 mode: str = "global", forward: str = "dipole", surrogate_folder: str | None = None,
                 draws: int = BOOTSTRAP_DRAWS) -> MaterialFit:
    """Fit the medium to profile rows with the forward model ``forward`` (:data:`FORWARD_MODELS`).

    ``forward="dipole"``: g is ``g`` (default :data:`DEFAULT_G`), eta is ``eta`` (default
    :data:`DEFAULT_ETA`). ``forward="mc"``: the Monte Carlo surrogate (core.mcsurrogate) exists for a few
    (g, eta) pairs; every pair within reach of what is given (the given g and the nearest eta to the
    given one, or all pairs when neither is given) is fitted and the lowest reduced chi^2 is kept; the
    others are in ``alternatives``, so the report can say whether the rows tell g and eta apart. The kept
    fit's covariance adds the surrogate's own error: ``draws`` refits on bootstrap draws of its nodes'
    Monte Carlo noise, and the refit on its linear interpolation (``replicates``). Everything else as
    :func:`_fit_one`.
    """
    if forward == "dipole":
        return _fit_one(rows, eta=eta, g=DEFAULT_G if g is None else g, single_scatter_term=single_scatter_term,
                        start_ld_mm=start_ld_mm, start_mfp_mm=start_mfp_mm, eta_source=eta_source, mode=mode)
    if forward != "mc":
        raise ValueError(f"forward: expected one of {', '.join(FORWARD_MODELS)}, got {forward!r}")
    pairs = available(surrogate_folder)
    if not pairs:
        raise ValueError("forward: no Monte Carlo surrogate file (run tools/make_mc_surrogate.py)")
    if g is not None:
        gn = min({p[0] for p in pairs}, key=lambda v: abs(v - g))
        pairs = [p for p in pairs if p[0] == gn]
    if eta is not None:
        en = min({p[1] for p in pairs}, key=lambda v: abs(v - eta))
        pairs = [p for p in pairs if p[1] == en]
    fits = [_fit_one(rows, eta=e, g=gg, start_ld_mm=start_ld_mm, start_mfp_mm=start_mfp_mm, mode=mode,
                     eta_source=eta_source, forward="mc", surrogate_folder=surrogate_folder, eta_given=eta)
            for gg, e in pairs]
    best = min(fits, key=lambda f: (not f.inside_model, f.chi2_reduced))
    alts = tuple((f.g, f.eta, f.chi2_reduced) for f in fits)
    members = [f for f in fits if f is not best and f.inside_model == best.inside_model
               and f.chi2_reduced <= CANDIDATES_TOLD_APART * best.chi2_reduced]
    if draws > 0:
        members = [_fit_one(rows, eta=f.eta, g=f.g, mode=mode, eta_source=eta_source, forward="mc",
                            surrogate_folder=surrogate_folder, eta_given=eta, x_start=f.x(), draws=draws)
                   for f in [best] + members]
        best, members = members[0], members[1:]
    seconds = sum(f.fit_seconds for f in fits) + (sum(f.fit_seconds for f in [best] + members) if draws > 0 else 0.0)
    return replace(_with_equivalents(best, members), alternatives=alts, fit_seconds=seconds)


def _fit_one(rows, *, eta: float | None, g: float, single_scatter_term: bool = True, start_ld_mm: float = 8.0,
             start_mfp_mm: float = 1.5, eta_source: str | None = None, mode: str = "global", forward: str = "dipole",
             surrogate_folder: str | None = None, eta_given: float | None = None, surrogate=None,
             x_start: np.ndarray | None = None, max_nfev: int = MAX_NFEV, draws: int = 0) -> MaterialFit:
    """Fit the medium to profile rows (duck-typed :class:`lut.build.ProfileRow`: ``kappa_per_mm``,
    ``theta_deg``, ``values`` (T, C), ``stderr``, ``measured``, optional ``model_stderr``).

    Rows at kappa = 0 (a flat tile) are left out. Needs at least two spheres.

    ``mode``: ``"global"`` (one scale for every row and channel: the model's absolute theta shape is
    fitted) or ``"curvature"`` (one scale per theta bin and channel, shared by all spheres and solved in
    closed form for each trial medium: only how the rows change with curvature is fitted, the dipole's
    error in the theta shape is absorbed; what the LUT above the spheres uses, docs/METHOD.md).

    Raises
    ------
    ValueError
        Fewer than two spheres, or rows of different channel counts.
    """
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    rows = [r for r in rows if r.kappa_per_mm > 0]
    if len(rows) < 2:
        raise ValueError(f"rows: the material fit needs at least 2 spheres, got {len(rows)}")
    c = int(np.shape(rows[0].values)[1])
    if any(np.shape(r.values)[1] != c for r in rows) or c not in CHANNEL_NAMES:
        raise ValueError("rows: expected every row to hold the same 1 or 3 channels")
    if mode not in ("global", "curvature"):
        raise ValueError(f"mode: expected 'global' or 'curvature', got {mode!r}")
    per_bin = mode == "curvature"
    eta_given = eta if forward == "dipole" else eta_given
    eta = DEFAULT_ETA if eta is None else float(eta)
    data = []
    keys = np.unique(np.concatenate([np.round(np.asarray(r.theta_deg, dtype=np.float64), 6) for r in rows]))
    for r in rows:
        theta, v, se, use = _row_arrays(r)
        floor = 1e-3 * float(np.max(v))                      # a zero stderr would weigh a bin infinitely
        se = np.maximum(se, floor)
        model = row_model(forward, 1.0 / r.kappa_per_mm, theta, eta=eta, g=g, single_scatter_term=single_scatter_term,
                          surrogate_folder=surrogate_folder, surrogate=surrogate)
        data.append((r, model, v, se, use, np.searchsorted(keys, np.round(theta, 6))))

    n_used = sum(int(d[4].sum()) for d in data)
    if n_used < 4 * c + 2:
        raise ValueError(f"rows: {n_used} measured bins above {100 * MIN_FRACTION:g} % of their row's maximum, too "
                         f"few for {2 * c + 1} parameters")

    def bin_scale(x, preds=None):
        """The per-theta-bin scale (U, C) that best matches the rows for medium x (weighted least squares)."""
        preds = preds if preds is not None else [_predict(d[1], x, c) for d in data]
        num = np.zeros((keys.size, c))
        den = np.zeros((keys.size, c))
        for p, (_, _, v, se, use, idx) in zip(preds, data):
            w = np.where(use, 1.0 / se ** 2, 0.0)
            np.add.at(num, idx, w * p * v)
            np.add.at(den, idx, w * p * p)
        return np.where(den > 0, num / np.maximum(den, 1e-300), 0.0), den > 0

    def predictions(x):
        preds = [_predict(d[1], x, c) for d in data]
        if not per_bin:
            return preds
        sc = bin_scale(x, preds)[0]
        return [p * sc[d[5]] for p, d in zip(preds, data)]

    def resid(x):
        return np.concatenate([((p - v) / se)[use] for p, (_, _, v, se, use, _) in zip(predictions(x), data)])

    # start: the scale that matches the first guess in least squares
    x0 = np.log(np.concatenate([[start_ld_mm] * c, [start_mfp_mm] * c, [1.0]]))
    num = den = 0.0
    for _, model, v, se, use, _ in data:
        p = _predict(model, x0, c)
        num += float(np.sum((p * v / se ** 2)[use]))
        den += float(np.sum((p * p / se ** 2)[use]))
    x0[-1] = math.log(max(num / den, 1e-300))
    sur_grid = None
    if forward == "mc":
        sur_grid = data[0][1].surrogate
        radii = np.array([d[1].radius_mm for d in data])
        if x_start is None:
            x0 = _mc_start(data, c, sur_grid, radii)
    if x_start is not None:
        x0 = np.array(x_start, dtype=np.float64)
    lo = np.log(np.concatenate([[0.05] * c, [0.005] * c, [1e-12]]))
    hi = np.log(np.concatenate([[1e4] * c, [1e3] * c, [1e12]]))
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

    def feasible(x):
        ld, mfp, _ = _unpack(x, c)
        return np.all(ld > mfp / math.sqrt(3.0) * 1.0001)      # sigma_a < sigma_t'

    n_free = x0.size - 1 if per_bin else x0.size          # per bin: the global scale is the bins' (fixed at 1)
    if per_bin:
        x0[-1] = 0.0

    def full(xf):
        return np.concatenate([xf, [0.0]]) if per_bin else xf

    def outside(x):
        """forward "mc": how far (in the grid's log coordinates) each channel's medium leaves the surrogate's
        grid at the smallest and largest sphere; zero inside (keeps the fit where the model is defined)."""
        if sur_grid is None:
            return np.zeros(0)
        ld, mfp, _ = _unpack(x, c)
        gx = np.log(mfp ** 2 / (3.0 * ld ** 2))
        out = [np.maximum(sur_grid.x[0] - gx, 0.0), np.maximum(gx - sur_grid.x[-1], 0.0)]
        for r in (radii.min(), radii.max()):
            gy = np.log(r / mfp)
            out += [np.maximum(sur_grid.y[0] - gy, 0.0), np.maximum(gy - sur_grid.y[-1], 0.0)]
        return OUTSIDE_WEIGHT * np.concatenate(out)

    def resid_guarded(xf):
        x = full(xf)
        if not feasible(x):
            return np.full(sum(int(d[4].sum()) for d in data) + outside(x).size, 1e6)
        return np.concatenate([resid(x), outside(x)])

    sol = least_squares(resid_guarded, x0[:n_free], bounds=(lo[:n_free], hi[:n_free]), x_scale=1.0, method="trf",
                        xtol=1e-8, ftol=1e-8, max_nfev=max_nfev)
    x = full(sol.x)
    res = resid(x)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(res)) and np.all(np.isfinite(sol.jac))):
        raise ValueError("rows: the material fit did not converge to finite parameters")
    n = res.size
    sc, defined = bin_scale(x)
    dof = max(n - n_free - (int(defined.sum()) if per_bin else 0), 1)
    chi2 = float(np.sum(res ** 2) / dof)
    jac = sol.jac[:n]          # per bin: of the projected residual (variable projection), the reduced Jacobian
    try:
        cov_f = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov_f = np.linalg.pinv(jac.T @ jac)
    cov = np.zeros((x.size, x.size))
    cov[:n_free, :n_free] = _rows_covariance(cov_f, chi2, jac, res, data)
    if any(getattr(d[0], "model_stderr", None) is not None for d in data):
        idx = np.arange(2 * c)                      # log ld and log mfp: a relative floor is additive here
        cov[idx, idx] += CALIBRATED_ROWS_FLOOR ** 2
    cov_fit = cov.copy()
    replicates: tuple = ()
    if forward == "mc" and draws > 0:
        # the surrogate's own error: a parametric bootstrap of its nodes' Monte Carlo noise (each draw
        # refitted from the solution) and the linear interpolation as the alternative to the cubic
        base = surrogate if surrogate is not None else _surrogate(float(g), float(eta), surrogate_folder)
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        variants = [base.perturbed(rng) for _ in range(draws)] + [base.linear()]
        reps = []
        for sur in variants:
            fb = _fit_one(rows, eta=eta, g=g, mode=mode, forward="mc", surrogate=sur, x_start=x, max_nfev=40,
                          single_scatter_term=single_scatter_term)
            reps.append((sur, fb.x()))
        xs = np.array([xb for _, xb in reps[:-1]])
        if len(xs) >= 2:
            cov = cov + np.cov(xs.T)
        dl = reps[-1][1] - x
        cov = cov + np.outer(dl, dl)
        replicates = tuple(reps)
    ld, mfp, scale = _unpack(x, c)
    errors = _parameter_errors(x, cov, c)
    rows_out, warns = [], []
    for p, (r, model, v, se, use, _) in zip(predictions(x), data):
        rel = float(np.sqrt(np.sum(((p - v) ** 2)[use]) / max(np.sum((v ** 2)[use]), 1e-300)))
        chi = float(np.sum((((p - v) / se) ** 2)[use]) / max(int(use.sum()), 1))
        rr = RowResidual(float(r.kappa_per_mm), 1.0 / float(r.kappa_per_mm), rel, chi, int(use.sum()))
        rows_out.append(rr)
        if not use.any():
            warns.append(QaWarning(code="material_row_unused", value=0, limit=1,
                                   message=f"material fit: the {rr.radius_mm:g} mm sphere's row has no measured bin "
                                   f"above {100 * MIN_FRACTION:g} % of its maximum and was left out of the fit"))
        elif rel > ROW_RESIDUAL_LIMIT:
            warns.append(QaWarning(code="material_row_residual", value=rel, limit=ROW_RESIDUAL_LIMIT,
                                   message=f"material fit: the {rr.radius_mm:g} mm sphere's row is {100 * rel:.1f} % "
                                   f"RMS from the fitted homogeneous medium (limit {100 * ROW_RESIDUAL_LIMIT:g} %): "
                                   "not one homogeneous material, a coating, or a calibration error"))
    if chi2 > CHI2_LIMIT:
        warns.append(QaWarning(code="material_chi2", value=chi2, limit=CHI2_LIMIT,
                               message=f"material fit: reduced chi^2 {chi2:.3g} (limit {CHI2_LIMIT:g}): the rows "
                               f"differ from the {'Monte Carlo' if forward == 'mc' else 'dipole'} medium by more than their stated errors; the parameters' "
                               f"uncertainties are scaled by sqrt({chi2:.3g})"))
    inside = True
    if forward == "mc":
        # on the grid's edge (the penalty holds the fit there when the rows want a medium beyond it) counts as
        # outside: the model is flat past the edge, so the rows do not constrain that channel
        edge = EDGE_MARGIN
        out_ch = [names_k for k, names_k in enumerate(CHANNEL_NAMES[c])
                  if not all(d[1].inside(*coefficients(float(ld[k]), float(mfp[k])), margin=-edge) for d in data)]
        inside = not out_ch
        if not inside:
            warns.append(QaWarning(code="material_outside_model", value=len(out_ch), limit=0,
                                   message=f"material fit: channel {', '.join(out_ch)}: the medium the rows ask for "
                                   "lies at or beyond the edge of the Monte Carlo surrogate's grid (reduced albedo "
                                   "0.6-0.999, radius 0.5-200 transport mean free paths) for at least one sphere: "
                                   "its parameters there are not constrained by the rows (often a calibration "
                                   "that is not of one homogeneous material, or a medium the grid does not reach)"))
    names = CHANNEL_NAMES[c]
    if forward == "mc":
        model_name = f"Monte Carlo (surrogate, g {g:g}, eta {eta:g})"
        src = eta_source or ("nearest surrogate to the given eta" if eta_given is not None else "lowest chi^2 of the surrogates")
    else:
        model_name = "dipole + single scattering" if single_scatter_term else "dipole"
        src = eta_source or ("given" if eta_given is not None else f"default {DEFAULT_ETA:g}")
    return MaterialFit(
        channels=names, sigma_s_prime_per_mm=tuple(float(v) for v in errors["sigma_s_prime_per_mm"]),
        sigma_a_per_mm=tuple(float(v) for v in errors["sigma_a_per_mm"]),
        diffusion_length_mm=tuple(float(v) for v in ld), transport_mfp_mm=tuple(float(v) for v in mfp),
        **{k: v for k, v in errors.items() if k.endswith("stderr")},
        scale=scale, eta=eta, g=float(g), single_scatter=single_scatter_term,
        chi2_reduced=chi2, bins=n, rows=tuple(rows_out), covariance=cov, covariance_fit=cov_fit, replicates=replicates,
        fit_seconds=time.perf_counter() - t0, warnings=tuple(warns),
        model=model_name, eta_source=src, forward=forward, surrogate_folder=surrogate_folder, inside_model=inside,
        mode=mode, theta_scale_deg=keys[defined.any(axis=1)] if per_bin else None,
        theta_scale=sc[defined.any(axis=1)] if per_bin else None)
