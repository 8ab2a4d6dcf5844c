"""From per-pixel samples to theta profiles: binning, the view-falloff fit, correction to phi = 0,
and the Catmull-Rom fill of the unmeasured ends (core: pure numbers).

Paper sections 3.2-3.4 (docs/METHOD.md). Angles are radians in and out; bins are in degrees because the
files people read are.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from core.falloff import (CHANNELS, PAPER_C_DEG, Falloff, FresnelFalloff, FresnelTiltFalloff, GaussianFalloff,
                          PerChannelFalloff, describe_falloff, from_mapping)  # noqa: F401 - describe_falloff re-exported
from core.splines import interpolate, interpolation_weights


@dataclass(frozen=True)
class BinnedSamples:
    """Samples of one sphere binned by (theta, phi).

    Attributes
    ----------
    theta_edges_deg, phi_edges_deg : ndarray
    mean : ndarray (n_theta, n_phi, C)
        Robust (4-sigma clipped) mean per bin; NaN where empty.
    stderr : ndarray (n_theta, n_phi, C)
    count : ndarray (n_theta, n_phi) int
    phi_mean_rad : ndarray (n_theta, n_phi)
        Mean phi of the samples in each bin (the correction uses it, not the bin centre).
    theta_mean_rad : ndarray (n_theta, n_phi)
        Mean theta of the samples in each bin: within one theta row it differs with phi, which
        the falloff fit must not mistake for view dependence.
    tilt_mean : ndarray (n_theta, n_phi) or None
        With ``n_tilt`` > 1 the phi axis holds ``n_tilt`` blocks of phi bins, one per class of
        the view's tilt relative to the light (the cosine of the azimuth between the light's and
        the view's tangential directions: -1 away from the light, +1 towards it), and this is
        the mean tilt of each bin.
    """
    theta_edges_deg: np.ndarray
    phi_edges_deg: np.ndarray
    mean: np.ndarray
    stderr: np.ndarray
    count: np.ndarray
    phi_mean_rad: np.ndarray
    theta_mean_rad: np.ndarray
    tilt_mean: np.ndarray | None = None
    n_tilt: int = 1

    @property
    def theta_centres_deg(self) -> np.ndarray:
        return 0.5 * (self.theta_edges_deg[1:] + self.theta_edges_deg[:-1])


def bin_samples(theta_rad, phi_rad, values, *, theta_bin_deg: float = 1.0, phi_bin_deg: float = 2.0,
                clip_sigma: float = 4.0, tilt=None, n_tilt: int = 1) -> BinnedSamples:
    """Bin samples (N,) angles and (N, C) values by theta and phi with a sigma-clipped mean per bin.

    With ``tilt`` (N,) in [-1, 1] and ``n_tilt`` > 1, each phi bin is split by tilt class.
    """
    theta = np.degrees(np.asarray(theta_rad, dtype=np.float64))
    phi_r = np.asarray(phi_rad, dtype=np.float64)
    phi = np.degrees(phi_r)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    tl = np.zeros_like(theta) if tilt is None else np.asarray(tilt, dtype=np.float64)
    ok = np.isfinite(theta) & np.isfinite(phi) & np.all(np.isfinite(v), axis=1) & np.isfinite(tl)
    theta, phi, phi_r, v, tl = theta[ok], phi[ok], phi_r[ok], v[ok], tl[ok]
    te = np.arange(0.0, 180.0 + theta_bin_deg / 2, theta_bin_deg)
    pe = np.arange(0.0, 90.0 + phi_bin_deg / 2, phi_bin_deg)
    nt, npf1 = te.size - 1, pe.size - 1
    n_tilt = int(n_tilt) if tilt is not None else 1
    npf = npf1 * n_tilt
    it = np.clip((theta / theta_bin_deg).astype(np.int64), 0, nt - 1)
    kt = np.clip(((tl + 1.0) / 2.0 * n_tilt).astype(np.int64), 0, n_tilt - 1)
    ip = kt * npf1 + np.clip((phi / phi_bin_deg).astype(np.int64), 0, npf1 - 1)
    flat = it * npf + ip
    nb = nt * npf
    c = v.shape[1]

    def moments(weights):
        n = np.bincount(flat, weights=weights, minlength=nb)
        s = np.stack([np.bincount(flat, weights=weights * v[:, k], minlength=nb) for k in range(c)], axis=1)
        s2 = np.stack([np.bincount(flat, weights=weights * v[:, k] ** 2, minlength=nb) for k in range(c)], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = s / n[:, None]
            var = np.maximum(s2 / n[:, None] - mean ** 2, 0.0) * (n / np.maximum(n - 1, 1))[:, None]
        return n, mean, var

    w = np.ones(theta.size)
    n, mean, var = moments(w)
    if clip_sigma and theta.size:
        dev = np.abs(v - mean[flat]) > clip_sigma * np.sqrt(var[flat]) + 1e-12
        w = (~np.any(dev, axis=1)).astype(np.float64)
        n, mean, var = moments(w)
    phim = np.bincount(flat, weights=w * phi_r, minlength=nb)
    thm = np.bincount(flat, weights=w * np.radians(theta), minlength=nb)
    tlm = np.bincount(flat, weights=w * tl, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        phim = phim / n
        thm = thm / n
        tlm = tlm / n
        stderr = np.sqrt(var / n[:, None])
    empty = n == 0
    mean[empty] = np.nan
    stderr[empty] = np.nan
    phim[empty] = np.nan
    thm[empty] = np.nan
    tlm[empty] = np.nan
    return BinnedSamples(te, pe, mean.reshape(nt, npf, c), stderr.reshape(nt, npf, c),
                         n.astype(np.int64).reshape(nt, npf), phim.reshape(nt, npf), thm.reshape(nt, npf),
                         tlm.reshape(nt, npf) if tilt is not None else None, n_tilt)


def coarsen(b: BinnedSamples, theta_factor: int, phi_factor: int) -> BinnedSamples:
    """Merge blocks of ``theta_factor`` x ``phi_factor`` bins (count-weighted means, pooled errors).

    The last block along an axis may be partial (the grid is padded with empty bins).
    """
    ft, fp = int(theta_factor), int(phi_factor)
    if ft < 1 or fp < 1:
        raise ValueError(f"theta_factor, phi_factor: expected positive integers, got {ft}, {fp}")
    if b.n_tilt > 1 and fp != 1:
        raise ValueError("phi_factor: bins split by tilt class can only be coarsened along theta")
    nt0, np0, c = b.mean.shape
    nt, npf = -(-nt0 // ft) * ft, -(-np0 // fp) * fp
    pad = ((0, nt - nt0), (0, npf - np0))
    n = np.pad(b.count.astype(np.float64), pad)
    mean0 = np.pad(np.where(b.count[..., None] > 0, b.mean, 0.0), pad + ((0, 0),))
    var0 = np.pad(np.where(b.count[..., None] > 0, np.nan_to_num(b.stderr) ** 2 * b.count[..., None] ** 2, 0.0),
                  pad + ((0, 0),))
    phi0 = np.pad(np.where(b.count > 0, b.phi_mean_rad, 0.0), pad)
    th0 = np.pad(np.where(b.count > 0, b.theta_mean_rad, 0.0), pad)
    tl0 = np.pad(np.where(b.count > 0, b.tilt_mean, 0.0), pad) if b.tilt_mean is not None else None

    def block(a):
        return a.reshape(nt // ft, ft, npf // fp, fp, *a.shape[2:]).sum(axis=(1, 3))
    nn = block(n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = block(mean0 * n[..., None]) / nn[..., None]
        stderr = np.sqrt(block(var0)) / nn[..., None]
        phim = block(phi0 * n) / nn
        thm = block(th0 * n) / nn
        tlm = block(tl0 * n) / nn if tl0 is not None else None
    empty = nn == 0
    mean[empty] = np.nan
    stderr[empty] = np.nan
    phim[empty] = np.nan
    thm[empty] = np.nan
    if tlm is not None:
        tlm[empty] = np.nan
    te = np.append(b.theta_edges_deg[::ft][: nt // ft], b.theta_edges_deg[-1])
    pe = np.append(b.phi_edges_deg[::fp][: npf // fp], b.phi_edges_deg[-1])
    if b.n_tilt > 1:
        pe = b.phi_edges_deg
    return BinnedSamples(te, pe, mean, stderr, nn.astype(np.int64), phim, thm, tlm, b.n_tilt)


# --------------------------------------------------------------------------- view falloff
VIEW_MODELS = ("gaussian", "fresnel", "fresnel-tilt", "paper")
# PAPER_C_DEG (paper section 3.3: y = a + exp(-x^2 / c^2), a = 0, c = 93.32 deg) is core.falloff's


def _falloff(params) -> Falloff:
    """The typed model of a falloff mapping (or the model itself), checked (core.falloff.from_mapping)."""
    return from_mapping(params, "view_falloff")


def gaussian_falloff(phi_rad, *, c_deg: float, a: float = 0.0) -> np.ndarray:
    """The paper's view falloff y = a + exp(-phi^2 / c^2), phi in degrees (section 3.3)."""
    return GaussianFalloff(c_deg=c_deg, a=a).evaluate(phi_rad)


def fresnel_falloff(phi_rad, *, eta: float) -> np.ndarray:
    """Exit Fresnel transmittance of a dielectric of index eta, T(phi) / T(0) (unpolarised)."""
    return FresnelFalloff(eta=eta).evaluate(phi_rad)


def view_falloff(phi_rad, params, tilt=None) -> np.ndarray:
    """V(phi) for a fitted model dict (or a :class:`core.falloff.Falloff`); with ``per_channel``,
    the shared (channel-averaged) model's.

    Models: {"model": "gaussian", "c_deg", "a"} (the paper), {"model": "fresnel", "eta"} (the exit
    Fresnel transmittance of a dielectric) and {"model": "fresnel-tilt", "eta", "b2", "b4"}: Fresnel
    times ``tilt_factor``, which depends on ``tilt`` (the cosine of the azimuth between the light's
    and the view's tangential directions; 0 where not given), so V is no longer a function of phi alone.
    """
    f = _falloff(params)
    if isinstance(f, PerChannelFalloff):
        f = f.shared
    return f.evaluate(phi_rad, tilt)


@dataclass(frozen=True)
class FalloffFit:
    """A view-falloff model fitted to every (sphere, theta) row at which phi varies.

    ``params`` is the model dict; ``stderr`` the standard errors of its parameters;
    ``residual_by_phi`` the weighted RMS of log(data / model) per phi bin (separability check);
    ``rms_log`` the overall weighted RMS; ``n_rows`` and ``n_bins`` what the fit used.
    ``channels``: with ``per_channel``, the same model fitted to each of R, G, B on its own (one
    FalloffFit each, in channel order); empty otherwise. ``params`` stays the channel-averaged fit.
    """
    params: dict
    stderr: dict
    rms_log: float
    residual_by_phi: list = field(default_factory=list)
    n_rows: int = 0
    n_bins: int = 0
    warnings: tuple[str, ...] = ()
    at_bounds: tuple[str, ...] = ()
    channels: tuple = ()
    # the bins the fit used, for the report: arrays "phi_rad", "theta_rad", "tilt" (bin means), "weight", "source"
    # (index of the bin's BinnedSamples in the fit's input) and "log_residual", log(data / (P_row V(phi)))
    fitted_bins: dict | None = field(default=None, compare=False)


RGB = CHANNELS


def _falloff_rows(binned: list[BinnedSamples], channel: int | None, *, phi_max_deg: float, min_count: int,
                  min_phi_span_deg: float, noise_floor: float, min_snr: float) -> list[tuple]:
    """(log y, phi, weight, mean theta, tilt, index in ``binned``) of every (sphere, theta) row at which
    phi varies enough.

    ``channel``: the index of the channel to use, or None for the mean of all channels.
    """
    rows = []
    for src, b in enumerate(binned):
        if channel is None:
            y = b.mean.mean(axis=2)
            se = np.sqrt((b.stderr ** 2).mean(axis=2) / b.mean.shape[2])
        else:
            y, se = b.mean[..., channel], b.stderr[..., channel]
        for i in range(y.shape[0]):
            ok = (b.count[i] >= min_count) & np.isfinite(y[i]) & (y[i] > max(noise_floor, 0.0))
            ok &= np.nan_to_num(y[i]) > min_snr * np.nan_to_num(se[i], nan=np.inf)
            ok &= b.phi_mean_rad[i] <= np.radians(phi_max_deg)
            if ok.sum() < 3:
                continue
            ph = b.phi_mean_rad[i][ok]
            if np.degrees(ph.max() - ph.min()) < min_phi_span_deg:
                continue
            tl = b.tilt_mean[i][ok] if b.tilt_mean is not None else np.zeros(ok.sum())
            rows.append((np.log(y[i][ok]), ph, b.count[i][ok].astype(np.float64), b.theta_mean_rad[i][ok], tl, src))
    return rows


def fit_view_falloff(binned: list[BinnedSamples], *, model: str = "gaussian", phi_max_deg: float = 80.0,
                     min_count: int = 5, min_phi_span_deg: float = 10.0, fit_a: bool = True,
                     noise_floor: float = 0.0, min_snr: float = 10.0, per_channel: bool = False) -> FalloffFit:
    """Fit V(phi) shared by all spheres, with a free amplitude per (sphere, theta) row.

    In the log domain, log y_ij = log P_i(theta_ij) + log V(phi_ij); each row's log P_i is
    profiled out as a straight line in the bins' mean theta (a row's bins do not all sit at the
    same theta, and P changes by percents per degree where it is steep), so the non-linear fit has
    only the model's one or two parameters.
    Weights are the bin counts (relative errors dominate: model error, not photon noise).
    Channels are averaged first (the falloff is mostly a geometric effect). Bins whose mean is below
    ``min_snr`` standard errors are left out: in the log domain their noise would swamp the shape.

    ``per_channel`` (R, G, B data only): also fit the same model to each channel on its own
    (nothing shared but the model; each channel's rows chosen by its own signal-to-noise), in
    ``FalloffFit.channels`` (left empty where a channel has no usable row). Whether the channels
    differ: :func:`channel_spread_sigma`; whether to use them: :func:`adopt_per_channel`.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> phi = rng.uniform(0, 1.3, 20000); theta = rng.uniform(0, np.pi, 20000)
    >>> y = np.stack([gaussian_falloff(phi, c_deg=c) * (2 + np.cos(theta)) for c in (70, 80, 90)], axis=1)
    >>> fit = fit_view_falloff([bin_samples(theta, phi, y, theta_bin_deg=4, phi_bin_deg=4)], fit_a=False,
    ...                        per_channel=True)
    >>> [round(f.params["c_deg"], 1) for f in fit.channels]
    [70.0, 80.0, 90.0]
    """
    kw = dict(phi_max_deg=phi_max_deg, min_count=min_count, min_phi_span_deg=min_phi_span_deg,
              noise_floor=noise_floor, min_snr=min_snr)
    shared = _fit_falloff_rows(_falloff_rows(binned, None, **kw), model=model, phi_max_deg=phi_max_deg, fit_a=fit_a)
    if not per_channel:
        return shared
    n_chan = {b.mean.shape[2] for b in binned}
    if n_chan != {3}:
        raise ValueError(f"per_channel: expected R, G, B data (3 channels), got {sorted(n_chan)} channel(s)")
    try:
        fits = tuple(_fit_falloff_rows(_falloff_rows(binned, k, **kw), model=model, phi_max_deg=phi_max_deg,
                                       fit_a=fit_a) for k in range(3))
    except ValueError:                      # a channel too dark for any row: the shared fit alone
        fits = ()
    return replace(shared, channels=fits)


def _fit_falloff_rows(rows: list[tuple], *, model: str, phi_max_deg: float, fit_a: bool) -> FalloffFit:
    """The model fitted to rows of :func:`_falloff_rows` (the body of :func:`fit_view_falloff`)."""
    from scipy.optimize import least_squares

    if not rows:
        raise ValueError("no (sphere, theta) row has phi varying over enough bins to fit the view falloff")
    ly = np.concatenate([r[0] for r in rows])
    ph = np.concatenate([r[1] for r in rows])
    w = np.concatenate([r[2] for r in rows])
    rid = np.concatenate([np.full(r[0].size, k) for k, r in enumerate(rows)])
    sw = np.sqrt(w)
    wsum = np.bincount(rid, weights=w)
    th = np.concatenate([r[3] for r in rows])
    tilt = np.concatenate([r[4] for r in rows])
    dth = th - (np.bincount(rid, weights=w * th) / wsum)[rid]
    sxx = np.bincount(rid, weights=w * dth * dth)

    def logv(p, ph=ph, tilt=tilt):
        if model == "gaussian":
            f = GaussianFalloff(c_deg=p[0], a=p[1] if fit_a else 0.0)
        elif model == "paper":
            f = GaussianFalloff(c_deg=PAPER_C_DEG, a=0.0)
        elif model == "fresnel":
            f = FresnelFalloff(eta=p[0])
        else:
            f = FresnelTiltFalloff(eta=p[0], b2=p[1], b4=p[2])
        return np.log(np.maximum(f.evaluate(ph, tilt), 1e-12))

    def resid(p):
        # each row's log P is profiled out as a line in theta (its bins' mean theta differ with phi)
        r = ly - logv(p)
        r = r - (np.bincount(rid, weights=w * r) / wsum)[rid]
        slope = np.bincount(rid, weights=w * r * dth) / np.maximum(sxx, 1e-300)
        return sw * (r - slope[rid] * dth)

    if model == "gaussian":
        p0, lo, hi = ([90.0, 0.0], [5.0, -0.5], [1e4, 0.99]) if fit_a else ([90.0], [5.0], [1e4])
        names = ["c_deg", "a"] if fit_a else ["c_deg"]
    elif model == "fresnel":
        p0, lo, hi, names = [1.45], [1.01], [3.0], ["eta"]
    elif model == "paper":
        p0, lo, hi, names = [], [], [], []
    elif model == "fresnel-tilt":
        p0, lo, hi, names = [1.45, 0.0, 0.0], [1.01, -5.0, -5.0], [3.0, 5.0, 5.0], ["eta", "b2", "b4"]
    else:
        raise ValueError(f"model: expected one of {', '.join(VIEW_MODELS)}, got {model!r}")
    if p0:
        sol = least_squares(resid, p0, bounds=(lo, hi), x_scale="jac")
    else:                                       # the paper's fixed numbers: nothing to fit
        from types import SimpleNamespace
        sol = SimpleNamespace(x=np.zeros(0), fun=resid(np.zeros(0)), jac=np.zeros((len(ly), 0)))
    r = sol.fun
    dof = max(r.size - 2 * len(rows) - len(p0), 1)
    s2 = float(r @ r) / dof
    warnings = []
    try:
        if not p0:
            raise np.linalg.LinAlgError
        jtj = sol.jac.T @ sol.jac
        cond = np.linalg.cond(jtj)
        cov = np.linalg.inv(jtj) * s2
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        # judged by what matters, the uncertainty of V itself at phi = 60 deg (a condition number
        # depends on the parameters' units and is 1 for a one-parameter model)
        at60 = (np.array([np.radians(60.0)]), np.zeros(1))        # phi = 60 deg, side-on tilt
        steps = np.diag(np.maximum(np.abs(sol.x) * 1e-4, 1e-6))
        grad = np.array([(logv(sol.x + dp, *at60)[0] - logv(sol.x - dp, *at60)[0]) / (2 * dp[k])
                         for k, dp in enumerate(steps)])
        sd_v60 = float(np.sqrt(max(grad @ cov @ grad, 0.0)))
        if not np.isfinite(cond) or not np.isfinite(sd_v60) or sd_v60 > 0.05:
            warnings.append(f"view-falloff {model} fit is ill-conditioned: V(60 deg) uncertain by "
                            f"{100 * sd_v60:.0f}% (limit 5%): phi covers too little")
    except np.linalg.LinAlgError:
        se = np.full(len(p0), np.inf)
        if p0:
            warnings.append("view-falloff fit is singular: phi covers too little")
    params = {"model": model, **{n: float(v) for n, v in zip(names, sol.x)}}
    if model == "gaussian" and not fit_a:
        params["a"] = 0.0
    if model == "paper":
        params = {"model": "gaussian", "c_deg": PAPER_C_DEG, "a": 0.0}
    stderr = {f"{n}_stderr": float(v) for n, v in zip(names, se)}
    # residual by phi bin (2 deg): how well the separable model explains the data
    res_unw = r / sw
    edges = np.arange(0.0, phi_max_deg + 2.0, 2.0)
    k = np.clip(np.digitize(np.degrees(ph), edges) - 1, 0, edges.size - 2)
    by_phi = []
    for j in range(edges.size - 1):
        m = k == j
        if m.sum() >= 3:
            by_phi.append({"phi_deg": float(edges[j] + 1.0), "rms_log": float(np.sqrt(np.average(res_unw[m] ** 2, weights=w[m]))),
                           "mean_log": float(np.average(res_unw[m], weights=w[m])), "bins": int(m.sum())})
    at_bounds = tuple(f"{n} = {v:g}" for n, v, a, b in zip(names, sol.x, lo, hi)
                      if min(abs(v - a), abs(v - b)) < 1e-6 * max(1.0, abs(v)))
    return FalloffFit(params=params, stderr=stderr, rms_log=float(np.sqrt(np.average(res_unw ** 2, weights=w))),
                      residual_by_phi=by_phi, n_rows=len(rows), n_bins=int(r.size), warnings=tuple(warnings),
                      at_bounds=at_bounds, fitted_bins={"phi_rad": ph, "theta_rad": th, "tilt": tilt, "weight": w, "log_residual": res_unw,
                                                        "source": np.concatenate([np.full(r[0].size, r[5]) for r in rows])})



def channel_spread_sigma(fit: FalloffFit) -> dict[str, float]:
    """How far apart the per-channel fits are, in standard errors: parameter -> the largest
    |p_i - p_j| / sqrt(se_i^2 + se_j^2) over the pairs of channels (empty without ``fit.channels``;
    pairs without a finite, positive error count as 0).

    The channels' errors are taken as independent (each is the fit's own estimate, from its
    residual scatter).

    Examples
    --------
    >>> f = lambda eta, se: FalloffFit({"model": "fresnel", "eta": eta}, {"eta_stderr": se}, 0.0)
    >>> channel_spread_sigma(replace(f(1.44, 0.01), channels=(f(1.40, 0.01), f(1.44, 0.01), f(1.43, 0.02))))
    {'eta': 2.83}
    """
    out = {}
    names = [k for k in fit.params if k != "model" and f"{k}_stderr" in fit.stderr]
    for name in names:
        worst = 0.0
        for i in range(len(fit.channels)):
            for j in range(i + 1, len(fit.channels)):
                a, b = fit.channels[i], fit.channels[j]
                se = math.hypot(a.stderr[f"{name}_stderr"], b.stderr[f"{name}_stderr"])
                if math.isfinite(se) and se > 0:           # else the fits say nothing: no evidence
                    worst = max(worst, abs(a.params[name] - b.params[name]) / se)
        out[name] = round(worst, 2)
    return out if fit.channels else {}


def with_channels(fit: FalloffFit) -> dict:
    """The shared model dict with its per-channel parameters added under ``"per_channel"``
    (``{"R": {...}, "G": {...}, "B": {...}}``, each the model's parameters without ``model``):
    what ``summary.json`` and ``lut.json`` store (docs/FORMATS.md allows the extra key)."""
    if len(fit.channels) != 3:
        raise ValueError(f"fit.channels: expected the R, G, B fits, got {len(fit.channels)}")
    return PerChannelFalloff(shared=_falloff(fit.params), rgb=tuple(_falloff(f.params) for f in fit.channels)).to_mapping()


#: per-channel falloffs are used when two channels' parameters differ by more than this many standard errors
PER_CHANNEL_MIN_SIGMA = 3.0


def adopt_per_channel(fit: FalloffFit, *, min_sigma: float = PER_CHANNEL_MIN_SIGMA) -> FalloffFit:
    """``fit`` with its per-channel parameters in ``params`` (:func:`with_channels`) where they are worth it.

    Worth it: two channels differ in some parameter by more than ``min_sigma`` standard errors
    (:func:`channel_spread_sigma`) and every channel's fit is clean (no warning, no parameter at
    its bound). Otherwise ``fit`` unchanged: the shared model, its ``channels`` kept for the report.

    Off by default (``CalibrationOptions.per_channel_falloff``). On the simulator (640 px, three
    spheres, single scattering), a strongly chromatic wax (diffusion lengths 30, 9, 3 mm) gives
    6.4-8.3 standard errors between channels (eta R 1.43-1.46, B 1.32-1.33), yet correcting each
    channel with its own fit makes blue's phi = 0 rows worse, mean 0.89-0.96 % -> 1.04-1.14 %, and R
    and G no better (seeds 1, 2, 3, 5). A noise-free fit of the same model to the simulator's own
    radiance gives eta R 1.434, G 1.426, B 1.400: most of the fitted spread is the fit's bias, which
    differs between channels (their P(theta) differ in shape), not a difference in V. Before R and B
    were resampled to the quad centre (``calibrate.rawio.superpixels``) their half-pixel offset
    made the per-channel fits look worth it.
    """
    if len(fit.channels) != 3 or any(f.warnings or f.at_bounds for f in fit.channels):
        return fit
    spread = channel_spread_sigma(fit)
    if not spread or max(spread.values()) <= min_sigma:
        return fit
    return replace(fit, params=with_channels(fit))


def channel_falloffs(params, n_channels: int) -> list[dict]:
    """One model dict per channel: the shared model with each ``per_channel`` entry's parameters
    (the entry alone, as the shader snippets read it), or the shared dict for every channel."""
    return [f.to_mapping() for f in _falloff(params).channels(n_channels)]


# --------------------------------------------------------------------------- profile along theta
@dataclass(frozen=True)
class ThetaProfile:
    """A sphere's phi = 0 profile on a regular theta grid.

    Attributes
    ----------
    theta_deg : ndarray (T,)
        Bin centres, 0.5 .. 179.5 for 1-degree bins.
    raw : ndarray (T, C)
        Count-weighted mean over phi of the uncorrected bins (what the paper's Fig. 6 plots).
    corrected : ndarray (T, C)
        Corrected to phi = 0 and filled where unmeasured.
    stderr : ndarray (T, C)
    count : ndarray (T,)
    measured : ndarray (T,) bool
        False where the value is filled (Catmull-Rom along theta with mirrored ghost knots).
    min_phi_deg : ndarray (T,)
        The smallest view angle at which each theta was observed (NaN: not observed).
    modelled : ndarray (T,) bool
        Measured, but only far from the normal (min_phi_deg above the near-normal limit): the
        phi = 0 value there rests on the view model.
    material : ndarray (T,) bool, optional
        Filled from the fitted medium and the line in cos(theta) (the lit pole's gap with one light:
        calibrate.steps.material_pole_fills).
    """
    theta_deg: np.ndarray
    raw: np.ndarray
    corrected: np.ndarray
    stderr: np.ndarray
    count: np.ndarray
    measured: np.ndarray
    min_phi_deg: np.ndarray | None = None
    modelled: np.ndarray | None = None
    #: model uncertainty terms, name -> (T, C) standard uncertainty (see :func:`profile_model_terms`)
    model_terms: dict | None = None
    material: np.ndarray | None = None

    @property
    def model_stderr(self) -> np.ndarray | None:
        """The model terms combined in quadrature (T, C), or None when none were estimated."""
        if not self.model_terms:
            return None
        return np.sqrt(sum(np.asarray(t) ** 2 for t in self.model_terms.values()))


#: ``view_trend``: theta rows pooled on each side of a row for the within-row trend of log(y / V) in phi^2
TREND_POOL_BINS = 2
#: ``fill_pole``: measured bins nearest the lit pole to which the line in cos(theta) (and the fitted medium's
#: row, calibrate.steps.material_pole_fills) is fitted: 1.5 times the gap's bins, at least POLE_FIT_MIN_BINS
#: and at most POLE_FIT_BINS (:func:`pole_fit_bins`), so an extrapolation rests on a base as wide as the
#: distance it reaches. The nearest bins are seen most obliquely, where the view model errs most: with one
#: light (gaps of 18-28 bins) through 10 bins the line read the gap up to 6.4 % RMS off the truth, through 30
#: at most 2.6 % (bench/bench_pole_fill.py); with a sweep (gaps of 0-2 bins) 30 bins read a 2-bin gap 6 % low.
POLE_FIT_BINS = 30
POLE_FIT_MIN_BINS = 10


def pole_fit_bins(gap_bins: int) -> int:
    """How many measured bins the lit pole's fill of a gap of ``gap_bins`` bins is fitted to (POLE_FIT_BINS).

    >>> pole_fit_bins(2), pole_fit_bins(12), pole_fit_bins(24)
    (10, 18, 30)
    """
    return int(min(max(round(1.5 * gap_bins), POLE_FIT_MIN_BINS), POLE_FIT_BINS))
#: ``view_back``: the prior on the view's first-order anisotropy where it leans towards the light (tilt > 0,
#: the part of the sphere lit through the medium): relative uncertainty BACK_TILT_PRIOR sin(phi) tilt. The P1
#: radiance (fluence + 3 F.omega) is non-negative only for 3 |F| <= fluence, so the anisotropy lies in [0, 1];
#: knowing nothing more, uniform there: its RMS about the isotropic value 0 is 1 / sqrt(3) (docs/METHOD.md;
#: derived, not fitted to any medium)
BACK_TILT_PRIOR = 1.0 / math.sqrt(3.0)


def _correction_weights(b: BinnedSamples, falloff: dict, *, phi_max_deg: float, prefer_normal_deg: float | None):
    """The weights (theta, phi) with which :func:`correct_profile` combines a row's phi bins (channel mean),
    and V(phi) itself, and the bins used."""
    tilt = None if b.tilt_mean is None else np.nan_to_num(b.tilt_mean, nan=0.0)
    phi = np.nan_to_num(b.phi_mean_rad, nan=0.0)
    f = _falloff(falloff)
    # one V for the channel mean: a per-channel model's shared part (correct_profile uses each channel's)
    v = np.maximum((f.shared if isinstance(f, PerChannelFalloff) else f).evaluate(phi, tilt), 1e-12)
    y = b.mean.mean(axis=2)
    ok = (b.count >= 1) & np.isfinite(b.phi_mean_rad) & (b.phi_mean_rad <= np.radians(phi_max_deg))
    ok &= np.isfinite(y) & (y > 0)
    w = np.where(ok, b.count, 0).astype(np.float64) * v ** 2
    if prefer_normal_deg:
        w = w / (1.0 + (np.degrees(np.nan_to_num(b.phi_mean_rad, nan=90.0)) / prefer_normal_deg) ** 4)
    return w, v, ok, y


def view_trend_rel(b: BinnedSamples, falloff: dict, *, phi_max_deg: float, prefer_normal_deg: float | None,
                   pool: int = TREND_POOL_BINS, regressor: str = "p1", pooled: bool = True) -> np.ndarray:
    """What the data show of the separable model's failure along each theta row (T,), relative.

    Within a theta row every phi bin divided by V(phi) estimates the same P(theta); where the
    estimates drift, the separable model does not hold there. The drift is regressed on
    x = sin(phi) tilt (``regressor="p1"``, where the bins carry a tilt: the first-order anisotropy of
    the P1 radiance, L ~ fluence + 3 F.omega, changes L by a multiple of it; with one light
    x = -cot(theta) cos(phi) along a row) or on x = phi^2 (``"phi2"``, or without tilt): log(y / V)
    against x, the row and ``pool`` rows on each side pooled, each row's own mean removed (so
    P(theta) does not enter), bin counts as weights. The row's value rests on its weighted mean x;
    at phi = 0, x = 0: the term is |slope| |<x>|, with the slope's standard error times |<x>| added
    in quadrature. 0 where a row has fewer than 2 bins. Capped at 1.

    Each row's estimate is noisy and passes near 0 wherever the pooled slope changes sign, while the
    model's failure it estimates changes smoothly along theta: the term of a row is the RMS of the
    estimates over the same rows its slope pooled (those with an estimate); ``pooled=False``: each
    row's own estimate. On Monte Carlo sessions with one light this alone took the strong LUT cells within
    2 sigma from 88.0-89.6 % to 90.0-92.4 %, at a median sigma 4-6 % larger (bench/bench_mc_accuracy.py;
    docs/METHOD.md, "Uncertainty", for the figures with the other terms).
    """
    w, v, ok, y = _correction_weights(b, falloff, phi_max_deg=phi_max_deg, prefer_normal_deg=prefer_normal_deg)
    n = np.where(ok, b.count, 0).astype(np.float64)
    z = np.where(ok, np.log(np.where(ok, y, 1.0) / v), 0.0)
    ph = np.nan_to_num(b.phi_mean_rad, nan=0.0)
    if regressor == "p1" and b.tilt_mean is not None:
        x = np.where(ok, np.sin(ph) * np.nan_to_num(b.tilt_mean, nan=0.0), 0.0)
    else:
        x = np.where(ok, ph ** 2, 0.0)
    t = y.shape[0]
    cz, cx, cw = [], [], []
    for r in range(t):                                      # each row centred on its own weighted means
        m = n[r] > 0
        if m.sum() < 2:
            cz.append(None); cx.append(None); cw.append(None)
            continue
        cz.append(z[r][m] - np.average(z[r][m], weights=n[r][m]))
        cx.append(x[r][m] - np.average(x[r][m], weights=n[r][m]))
        cw.append(n[r][m])
    out = np.zeros(t)
    est = np.zeros(t, dtype=bool)
    for i in range(t):
        if n[i].sum() == 0:
            continue
        rows = [r for r in range(max(0, i - pool), min(t, i + pool + 1)) if cz[r] is not None]
        if not rows:
            continue
        zc = np.concatenate([cz[r] for r in rows])
        xc = np.concatenate([cx[r] for r in rows])
        ww = np.concatenate([cw[r] for r in rows])
        sxx = float(np.sum(ww * xc * xc))
        if sxx <= 0:
            continue
        slope = float(np.sum(ww * xc * zc) / sxx)
        xbar = abs(float(np.sum(w[i] * x[i]) / max(np.sum(w[i]), 1e-300)))
        d = abs(slope) * xbar
        if ww.size > 2:
            res = zc - slope * xc
            s2 = float(np.sum(ww * res ** 2) / ww.sum())
            se = math.sqrt(s2 / sxx * ww.sum() / (ww.size - 1) / max(float(ww.mean()), 1e-300))
            d = math.hypot(d, se * xbar)
        out[i], est[i] = min(d, 1.0), True
    if not pooled:
        return out
    rms = np.zeros(t)
    for i in np.nonzero(n.sum(axis=1) > 0)[0]:
        near = [r for r in range(max(0, i - pool), min(t, i + pool + 1)) if est[r]]
        if near:
            rms[i] = math.sqrt(float(np.mean(out[near] ** 2)))
    return rms


def view_back_rel(b: BinnedSamples, falloff: dict, *, phi_max_deg: float, prefer_normal_deg: float | None,
                  prior: float = BACK_TILT_PRIOR) -> np.ndarray:
    """The prior on the view's anisotropy where it leans towards the light, per theta row (T,), relative.

    Where the view leans towards the light (tilt > 0: mostly the back of the sphere, lit only through
    the medium) the outgoing light carries the flux along the surface, away from the light: to first
    order (the P1 radiance, L ~ fluence + 3 F.omega) a relative change ``prior sin(phi) tilt`` that a
    separable V(phi), fitted mostly on the lit side, does not hold, and that one light cannot measure
    (its tilt is fixed by theta and phi). Averaged over the row's bins with the correction's weights,
    so a sweep's near-normal bins carry little of it. Capped at 1.
    """
    w, _, _, _ = _correction_weights(b, falloff, phi_max_deg=phi_max_deg, prefer_normal_deg=prefer_normal_deg)
    phi = np.nan_to_num(b.phi_mean_rad, nan=0.0)
    tilt = np.zeros_like(phi) if b.tilt_mean is None else np.nan_to_num(b.tilt_mean, nan=0.0)
    d = prior * np.sin(phi) * np.clip(tilt, 0.0, 1.0)
    if b.n_tilt > 1:
        # where a (theta, phi) bin was seen in two tilt classes or more (a light sweep), the data hold the
        # tilt there (the view models with a tilt term, the row's trend): no prior
        t, npf = b.count.shape[0], b.count.shape[1] // b.n_tilt
        seen = ((b.count.reshape(t, b.n_tilt, npf) > 0).sum(axis=1) >= 2)
        d = np.where(np.tile(seen, (1, b.n_tilt)), 0.0, d)
    return np.minimum((w * d).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300), 1.0)


def pole_fill_line(theta_deg: np.ndarray, values: np.ndarray, stderr: np.ndarray, measured: np.ndarray, *,
                   nfit: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The fill of the gap at the lit pole (theta below the first measured bin): the line in cos(theta)
    through the ``nfit`` measured bins nearest the pole (default :func:`pole_fit_bins` of the gap), (values,
    stderr) of the gap's bins (lo, C), clamped at zero; None where there is no gap or fewer than ``nfit`` bins
    were measured.

    Near the pole the exitance follows the light let in, about linear in cos(theta) (even about the pole,
    as a smooth function on the sphere must be: 1 - cos(theta) ~ theta^2 / 2). On Monte Carlo wax, g 0.8
    wax and skin1 with one light (24 spheres) the mirrored spline, whose slope vanishes at theta = 0 and
    which flattens the row where the measured bins still rise, read the gap 3-14 % low on every sphere
    (mean 8 %), this line 0.2-10 % low (mean 4 %; docs/METHOD.md). The stderr is the bins' own, carried
    through the line's least squares."""
    idx = np.nonzero(measured)[0]
    if idx.size == 0 or idx[0] == 0:
        return None
    nfit = pole_fit_bins(int(idx[0])) if nfit is None else nfit
    if idx.size < nfit:
        return None
    lo, sel = idx[0], idx[:nfit]
    ct = np.cos(np.radians(theta_deg))
    a = np.stack([np.ones(sel.size), ct[sel]], axis=1)
    x0 = np.stack([np.ones(lo), ct[:lo]], axis=1)
    w = x0 @ np.linalg.pinv(a)                                          # (lo, nfit): the gap from the bins
    return np.maximum(w @ values[sel], 0.0), np.sqrt((w ** 2) @ (stderr[sel] ** 2))


def pole_fill_alternative(theta_deg: np.ndarray, corrected: np.ndarray, measured: np.ndarray, *,
                          nfit: int | None = None) -> np.ndarray:
    """|another fill - the fill| in the unmeasured gap at the lit pole (theta below the first measured bin),
    (T, C): the line in cos(theta) through the ``nfit`` measured bins nearest the pole
    (:func:`pole_fill_line`) against ``corrected``'s fill there. Zero elsewhere and where fewer than
    ``nfit`` bins were measured (calibrate fills the gap with that line, so for its profiles this is 0;
    :func:`profile_model_terms` then takes the splines as the alternatives)."""
    out = np.zeros_like(corrected, dtype=np.float64)
    line = pole_fill_line(theta_deg, corrected, np.zeros_like(corrected), measured, nfit=nfit)
    if line is not None:
        out[:line[0].shape[0]] = np.abs(line[0] - corrected[:line[0].shape[0]])
    return out


def profile_model_terms(b: BinnedSamples, corrected: np.ndarray, measured: np.ndarray, *, falloff: dict,
                        alternatives: list[dict], phi_max_deg: float, min_count: int,
                        prefer_normal_deg: float | None = None) -> dict[str, np.ndarray]:
    """The model terms of one sphere's phi = 0 profile: what the data alone cannot tell.

    ``view_model``: at each measured theta bin, the largest change of the corrected value when
    another view model that was fitted to the same data (``alternatives``, parameter mappings)
    replaces the one used (``falloff``); near the normal every model gives V = 1 and the term
    vanishes, where a bin was seen only obliquely it is the models' disagreement.
    ``view_trend``: the separable model's failure the row's own bins show (:func:`view_trend_rel`).
    ``view_back``: the prior on the view's anisotropy where it leans towards the light (:func:`view_back_rel`).
    ``fill``: at each unmeasured bin, the largest change when the gap is filled by another spline
    (PCHIP, centripetal Catmull-Rom) instead of the knot-aware Catmull-Rom; in the gap at the lit
    pole, filled by the line in cos(theta) (:func:`pole_fill_line`), by any of the three splines
    (and where no line was fitted, the line against the spline: :func:`pole_fill_alternative`).

    ``corrected`` (T, C) is the filled profile, ``measured`` (T,) bool. Returns name -> (T, C) >= 0.
    """
    out = {"view_model": np.zeros_like(corrected), "fill": np.zeros_like(corrected)}
    base = correct_profile(b, falloff, phi_max_deg=phi_max_deg, min_count=min_count,
                           prefer_normal_deg=prefer_normal_deg)[1]
    for alt in alternatives:
        other = correct_profile(b, alt, phi_max_deg=phi_max_deg, min_count=min_count,
                                prefer_normal_deg=prefer_normal_deg)[1]
        d = np.abs(other - base)
        ok = measured[:, None] & np.isfinite(d)
        out["view_model"] = np.maximum(out["view_model"], np.where(ok, d, 0.0))
    kw = dict(phi_max_deg=phi_max_deg, prefer_normal_deg=prefer_normal_deg)
    for name, rel in (("view_trend", view_trend_rel(b, falloff, **kw)), ("view_back", view_back_rel(b, falloff, **kw))):
        out[name] = np.where(measured[:, None], rel[:, None] * np.abs(corrected), 0.0)
    if np.any(~measured) and measured.any():
        # a bin filled between measured bins is made of them, so it carries their view terms too: each term
        # relative to the value, linear across the gap (the gaps at the ends keep the fill's own terms)
        theta = b.theta_centres_deg
        idx = np.nonzero(measured)[0]
        inner = ~measured & (np.arange(measured.size) > idx[0]) & (np.arange(measured.size) < idx[-1])
        mag = np.maximum(np.abs(corrected), 1e-300)
        for name in ("view_model", "view_trend", "view_back"):
            rel = out[name] / mag
            for c in range(rel.shape[1]):
                filled = np.interp(theta, theta[measured], rel[measured, c])
                out[name][:, c] = np.where(inner, filled * np.abs(corrected[:, c]), out[name][:, c])
    if np.any(~measured) and measured.sum() >= 2:
        theta = b.theta_centres_deg
        vals = np.where(measured[:, None], corrected, 0.0)
        zeros = np.zeros_like(vals)
        for method in ("knot-aware", "pchip", "centripetal"):       # at the lit pole the line is the fill
            alt, _ = fill_theta(theta, vals, zeros, measured, method=method)
            out["fill"] = np.maximum(out["fill"], np.where(measured[:, None], 0.0, np.abs(alt - corrected)))
        out["fill"] = np.maximum(out["fill"], pole_fill_alternative(theta, corrected, measured))
    return out


def correct_profile(b: BinnedSamples, falloff: dict, *, phi_max_deg: float = 80.0, min_count: int = 5,
                    prefer_normal_deg: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Divide each (theta, phi) bin by V(phi) and combine the phi bins of each theta with weights n V^2.

    Every non-empty bin takes part (a small sphere has a few pixels per bin); ``min_count`` applies
    to the theta row's total. The standard error uses the row's pooled per-pixel scatter, so bins
    holding a single pixel carry their share of it. With ``falloff["per_channel"]`` (R, G, B data)
    each channel is divided by its own V (:func:`channel_falloffs`).

    ``prefer_normal_deg`` (light-angle sweeps): bins seen near the normal are preferred, weights
    times 1 / (1 + (phi / prefer_normal_deg)^4), so where a sweep observed a theta near phi = 0
    the view model only nudges it, and it bridges the gap only where nothing nearer was seen.

    Returns (raw, corrected, stderr, count) per theta bin; NaN where the row has fewer than
    ``min_count`` pixels.
    """
    tilt = None if b.tilt_mean is None else np.nan_to_num(b.tilt_mean, nan=0.0)
    phi = np.nan_to_num(b.phi_mean_rad, nan=0.0)
    v = np.stack([f.evaluate(phi, tilt) for f in _falloff(falloff).channels(b.mean.shape[2])], axis=-1)
    ok = (b.count >= 1) & np.isfinite(b.phi_mean_rad) & (b.phi_mean_rad <= np.radians(phi_max_deg))
    ok &= np.all(np.isfinite(b.mean), axis=2)
    n = np.where(ok, b.count, 0).astype(np.float64)
    vs = np.maximum(v, 1e-12)
    w = n[..., None] * v ** 2                                           # (theta, phi, channel)
    if prefer_normal_deg:
        w = w / (1.0 + (np.degrees(np.nan_to_num(b.phi_mean_rad, nan=90.0)) / prefer_normal_deg) ** 4)[..., None]
    wsum = w.sum(axis=1)
    mean0 = np.where(ok[..., None], b.mean, 0.0)
    # pooled per-pixel variance of the corrected values, per theta row and channel
    se0 = np.where((ok & (b.count >= 2))[..., None], b.stderr, 0.0)
    var_px = (se0 / vs) ** 2 * n[..., None]                             # stderr^2 * n = per-pixel variance
    m2 = (ok & (b.count >= 2))
    n2 = np.where(m2, n - 1, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pooled = (var_px * n2[..., None]).sum(axis=1) / n2.sum(axis=1)[:, None]
        corr = (w * mean0 / vs).sum(axis=1) / wsum
        # rows without a multi-pixel bin borrow the sphere's typical relative per-pixel scatter
        rel = pooled / corr ** 2
        ok_rel = np.isfinite(rel) & (corr > 0)
        typical = np.array([np.median(rel[ok_rel[:, k], k]) if ok_rel[:, k].any() else np.nan
                            for k in range(rel.shape[1])])
        pooled = np.where(np.isfinite(pooled), pooled, typical[None, :] * corr ** 2)
        se = np.sqrt((w ** 2 / np.maximum(n, 1)[..., None]).sum(axis=1) * pooled) / wsum
        raw = (n[..., None] * mean0).sum(axis=1) / n.sum(axis=1)[:, None]
    count = n.sum(axis=1).astype(np.int64)
    bad = np.any(wsum <= 0, axis=1) | (count < min_count)
    corr[bad] = np.nan
    se[bad] = np.nan
    se[~bad] = np.where(np.isfinite(se[~bad]), se[~bad], np.abs(corr[~bad]))   # nothing known at all: 100 %
    raw[count == 0] = np.nan
    return raw, corr, se, count


def min_phi_per_theta(b: BinnedSamples, *, min_count: int = 1) -> np.ndarray:
    """Smallest mean phi (degrees) among each theta row's bins holding at least ``min_count`` pixels; NaN if none."""
    ph = np.where(b.count >= min_count, np.degrees(np.nan_to_num(b.phi_mean_rad, nan=np.inf)), np.inf)
    out = ph.min(axis=1)
    return np.where(np.isfinite(out), out, np.nan)


def fill_theta(theta_deg: np.ndarray, values: np.ndarray, stderr: np.ndarray, measured: np.ndarray, *,
               method: str = "knot-aware") -> tuple[np.ndarray, np.ndarray]:
    """Fill unmeasured theta bins by a spline through the measured ones with mirrored ghost knots.

    The profile is even about theta = 0 and theta = 180 deg (docs/METHOD.md), so the knots are
    reflected to -theta and 360 - theta; the spline then has zero slope at both ends. Values are
    clamped at zero (radiance is never negative). Returns (filled values, filled stderr).
    """
    x = theta_deg[measured]
    if x.size < 2:
        raise ValueError("measured: expected at least two measured theta bins")
    y = values[measured]
    s = stderr[measured]
    xk = np.concatenate([-x[::-1], x, 360.0 - x[::-1]])
    yk = np.concatenate([y[::-1], y, y[::-1]])
    sk = np.concatenate([s[::-1], s, s[::-1]])
    # drop a ghost that coincides with a real knot (theta exactly 0 or 180)
    keep = np.concatenate([[True], np.diff(xk) > 1e-9])
    xk, yk, sk = xk[keep], yk[keep], sk[keep]
    out = values.copy()
    err = stderr.copy()
    gap = ~measured
    if np.any(gap):
        out[gap] = interpolate(xk, yk, theta_deg[gap], method=method)
        wts = interpolation_weights(xk, theta_deg[gap], method=method)
        err[gap] = np.sqrt((wts ** 2) @ (sk ** 2))
    return np.maximum(out, 0.0), err
