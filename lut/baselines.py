"""Baseline LUTs: Lambert, wrap lighting, Kubo et al.'s CDRF and Penner's pre-integrated skin.

Every baseline is a :class:`lut.io.Lut` of the same format as a measured LUT (docs/FORMATS.md section 7),
so the viewer, ``lut compare`` and the engines treat them alike: rows along kappa (row 0 =
kappa_min = 0 at the top), columns along theta or N.L, texel-centre sampling, RGB, no view falloff
(``{"model": "none"}``). Each formula is 1 at kappa = 0, theta = 0. Note that with texel-centre
sampling no texel sits exactly at (kappa = 0, theta = 0): texel (0, 0) holds the formula at the
first row's and column's centres.

One function per formula (arrays in, arrays out, radians and 1/mm):

- :func:`lambert`, :func:`wrap`, :func:`cdrf` (built on :func:`blur_clamped_cosine`),
- :func:`preintegrated` (built on :func:`ring_blur_clamped_cosine` and :func:`ring_kernel_norm`),

and one dispatcher, :func:`baseline_lut`, that tabulates any of them on a LUT grid.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from core.errors import did_you_mean
from lut.io import Lut

# --------------------------------------------------------------------------- tuning constants
#: Below this blur width (radians) the blur is skipped and max(cos, 0) returned bit for bit; the
#: largest change a blur of width s makes is s / sqrt(2 pi) (at theta = 90 deg), here < 4e-9.
SIGMA_EXACT_RAD = 1e-8
#: Above this width the CDRF blur uses the Fourier series on the circle, below it the erf closed
#: form with its periodic images (both exact to ~1e-15 in the overlap 0.02..0.75 rad).
SIGMA_SERIES_RAD = 0.5
_SERIES_TERMS = 10          # e^{-2 m^2 s^2} < e^{-60} for m > 10 and s > 0.5
#: Kernel cut-off: exp(-_TAIL) ~ 1e-18 is where the ring quadrature stops.
_TAIL = 41.5
_GL_NODES = 128
_CHUNK = 16384              # points per quadrature batch (memory: _CHUNK x _GL_NODES doubles)

#: d'Eon & Luebke, "Advanced Techniques for Realistic Real-Time Skin Rendering", GPU Gems 3 (2007),
#: ch. 14, the six-Gaussian fit to a three-layer skin profile: R(d) = sum_i w_i G(v_i, d) with
#: G(v, d) = exp(-d^2 / (2 v)) / (2 pi v). Variances in mm^2.
SKIN_VARIANCES_MM2 = (0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41)
#: The matching RGB weights (rows follow SKIN_VARIANCES_MM2; each column sums to 1).
SKIN_WEIGHTS_RGB = (
    (0.233, 0.455, 0.649),
    (0.100, 0.336, 0.344),
    (0.118, 0.198, 0.000),
    (0.113, 0.007, 0.007),
    (0.358, 0.004, 0.000),
    (0.078, 0.000, 0.000),
)


# --------------------------------------------------------------------------- helpers
def _as_float(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _reduce_theta(theta: np.ndarray) -> np.ndarray:
    """Map any finite angle onto [0, pi] using the even, 2 pi periodic symmetry (NaN/inf -> NaN)."""
    out = np.full(theta.shape, np.nan)
    ok = np.isfinite(theta)
    t = theta[ok]
    inside = (t >= 0.0) & (t <= np.pi)
    out[ok] = np.where(inside, t, np.abs(np.remainder(t + np.pi, 2.0 * np.pi) - np.pi))
    return out


def _check_kappa(kappa: np.ndarray) -> None:
    if np.any(kappa[np.isfinite(kappa)] < 0) or np.any(np.isinf(kappa)):
        raise ValueError("kappa_per_mm: expected finite curvatures >= 0")


def _scalar_or_array(out: np.ndarray):
    return out[()] if out.ndim == 0 else out


# --------------------------------------------------------------------------- Lambert and wrap
def lambert(theta_rad):
    """Lambert's cosine law, max(cos theta, 0).

    Parameters
    ----------
    theta_rad : array_like
        Angle between normal and light direction (radians). NaN stays NaN.

    Returns
    -------
    ndarray, same shape, float64.

    Source: Lambert, *Photometria* (1760); the LUT the paper compares against (docs/METHOD.md).

    Examples
    --------
    >>> round(float(lambert(np.pi / 3)), 12)
    0.5
    """
    return np.maximum(np.cos(_as_float(theta_rad)), 0.0)


def wrap(theta_rad, *, w: float):
    """Wrap lighting, max((cos theta + w) / (1 + w), 0).

    Parameters
    ----------
    theta_rad : array_like
        Angle between normal and light (radians).
    w : float
        Wrap amount, >= 0 (0 is Lambert; 1 lights the whole sphere).

    Source: Fernando, "Real-Time Approximations to Subsurface Scattering", GPU Gems (2004), ch. 16.

    Examples
    --------
    >>> round(float(wrap(np.pi / 2, w=0.5)), 12)
    0.333333333333
    """
    w = float(w)
    if not (math.isfinite(w) and w >= 0.0):
        raise ValueError(f"w: expected a finite wrap amount >= 0, got {w}")
    return np.maximum((np.cos(_as_float(theta_rad)) + w) / (1.0 + w), 0.0)


# --------------------------------------------------------------------------- CDRF
def _blur_erf(theta: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Closed form on the line, summed over the periodic images n = -1, 0, 1 (theta in [0, pi]).

    The clamped cosine is c(t) = sum_n c0(t - 2 pi n), c0 = cos on [-pi/2, pi/2], 0 elsewhere.
    Completing the square,

        int_a^b e^{it} N(t; theta, s^2) dt = e^{i theta - s^2/2} [erf(z_b) - erf(z_a)] / 2,
        z = (x - theta - i s^2) / (s sqrt 2),

    so (c0 * g)(theta) = e^{-s^2/2} Re{ e^{i theta} [erf(z_{pi/2}) - erf(z_{-pi/2})] / 2 }.
    For theta in [0, pi] and s <= 0.5 the images beyond |n| = 1 lie > 15 s away.
    """
    from scipy.special import erf

    s = sigma
    scale = 1.0 / (s * math.sqrt(2.0))
    shift = -1j * s * s
    acc = np.zeros(theta.shape, dtype=np.complex128)
    for n in (-1, 0, 1):
        t = theta - 2.0 * np.pi * n
        acc += erf((0.5 * np.pi - t + shift) * scale) - erf((-0.5 * np.pi - t + shift) * scale)
    out = np.exp(-0.5 * s * s) * np.real(np.exp(1j * theta) * 0.5 * acc)
    return np.clip(out, 0.0, 1.0)


def _blur_series(theta: np.ndarray, sigma: np.ndarray, terms: int = _SERIES_TERMS) -> np.ndarray:
    """Fourier series on the circle: each cosine harmonic k is damped by exp(-k^2 s^2 / 2).

    max(cos t, 0) = 1/pi + cos(t)/2 + sum_{m>=1} (2/pi) (-1)^{m+1} / (4 m^2 - 1) cos(2 m t).
    """
    m = np.arange(1, terms + 1, dtype=np.float64)
    coeff = (2.0 / np.pi) * (-1.0) ** (m + 1) / (4.0 * m * m - 1.0)
    with np.errstate(over="ignore", under="ignore"):          # sigma -> inf: every harmonic -> 0
        s2 = (sigma * sigma)[..., None]
        damp = np.exp(-2.0 * m * m * s2)
        out = (1.0 / np.pi + 0.5 * np.exp(-0.5 * sigma * sigma) * np.cos(theta)
               + np.sum(coeff * damp * np.cos(2.0 * m * theta[..., None]), axis=-1))
    return np.clip(out, 0.0, 1.0)


def blur_clamped_cosine(theta_rad, sigma_rad):
    """max(cos, 0) convolved on the circle with a Gaussian of width ``sigma_rad``.

    f(theta) = int max(cos(theta - x), 0) g_sigma(x) dx over the whole line, which for the 2 pi
    periodic clamped cosine is the circular convolution with the wrapped Gaussian. Evaluated
    exactly (to ~1e-15) by one of three branches:

    - sigma < ``SIGMA_EXACT_RAD`` (1e-8): no blur, max(cos theta, 0) bit for bit;
    - sigma <= ``SIGMA_SERIES_RAD`` (0.5): the erf closed form with its periodic images;
    - larger: the Fourier series, which tends to the circular mean 1/pi as sigma grows
      (sigma = inf gives 1/pi).

    Parameters
    ----------
    theta_rad : array_like
        Angles (radians), any range (the function is even and 2 pi periodic).
    sigma_rad : array_like
        Gaussian widths (radians), >= 0; broadcast against ``theta_rad``.

    Returns
    -------
    ndarray, the broadcast shape, float64, in [0, 1]. NaN where an input is NaN.

    Properties: the circle integral (2) is conserved, the profile is non-increasing on [0, pi],
    and f(theta) - f(pi - theta) = exp(-sigma^2 / 2) cos(theta) exactly.

    Examples
    --------
    >>> round(float(blur_clamped_cosine(np.pi / 2, 1e-3)), 9)  # a blurred kink: sigma / sqrt(2 pi)
    0.000398942
    >>> bool(np.isclose(blur_clamped_cosine(0.3, 50.0), 1 / np.pi))
    True
    """
    theta, sigma = np.broadcast_arrays(_as_float(theta_rad), _as_float(sigma_rad))
    if np.any(sigma[~np.isnan(sigma)] < 0):
        raise ValueError("sigma_rad: expected blur widths >= 0")
    out = np.full(theta.shape, np.nan)
    exact = sigma < SIGMA_EXACT_RAD
    out[exact] = np.maximum(np.cos(theta[exact]), 0.0)
    t = _reduce_theta(theta)
    mid = (sigma >= SIGMA_EXACT_RAD) & (sigma <= SIGMA_SERIES_RAD)
    if np.any(mid):
        out[mid] = _blur_erf(t[mid], sigma[mid])
    big = sigma > SIGMA_SERIES_RAD
    if np.any(big):
        out[big] = _blur_series(t[big], sigma[big])
    out[np.isnan(t)] = np.nan
    return _scalar_or_array(out)


def cdrf(theta_rad, kappa_per_mm, *, l_d_mm: float):
    """Kubo et al.'s curvature-dependent reflectance function, as docs/METHOD.md reads paper eq. 1.

    f(theta, kappa) = (max(cos, 0) * g_sigma)(theta), a Gaussian blur in theta of width
    sigma(kappa) = l_d * kappa radians (light diffuses a distance l_d inside the material, an
    angle of about l_d / r on a sphere of radius r).

    Parameters
    ----------
    theta_rad : array_like
        Angle between normal and light (radians).
    kappa_per_mm : array_like
        Curvature (1/mm), >= 0, broadcast against ``theta_rad``.
    l_d_mm : float
        Diffusion length of the material (mm), >= 0.

    Returns
    -------
    ndarray, the broadcast shape, float64. kappa = 0 gives max(cos theta, 0) exactly.

    Source: Kubo, Dobashi, Morishima, "Curvature-Dependent Reflectance Function for Rendering
    Translucent Materials", SIGGRAPH 2010 talk; the paper's eq. 1 (with its typo pi(k) read as
    sigma(k)). Evaluation: :func:`blur_clamped_cosine`.

    Examples
    --------
    >>> float(cdrf(0.0, 0.0, l_d_mm=10.0))
    1.0
    """
    l_d = float(l_d_mm)
    if not (math.isfinite(l_d) and l_d >= 0.0):
        raise ValueError(f"l_d_mm: expected a finite diffusion length >= 0 mm, got {l_d}")
    kappa = _as_float(kappa_per_mm)
    _check_kappa(kappa)
    with np.errstate(over="ignore"):                           # absurd kappa: sigma = inf, the 1/pi limit
        sigma = l_d * kappa
    return blur_clamped_cosine(theta_rad, sigma)


# --------------------------------------------------------------------------- pre-integrated
def ring_kernel_norm(beta):
    """int_{-pi}^{pi} exp(-2 beta sin^2(x / 2)) dx = 2 pi exp(-beta) I_0(beta).

    The ring integral of a Gaussian profile exp(-d^2 / (2 v)) at chord distance d = 2 r sin(x/2),
    with beta = r^2 / v. Uses the exponentially scaled Bessel function up to beta = 1e6 and its
    asymptotic series sqrt(2 pi / beta) (1 + 1/(8 beta) + 9/(128 beta^2)) beyond (where scipy's
    ``ive`` stops, and the series is exact to 1e-19).

    Examples
    --------
    >>> bool(np.isclose(ring_kernel_norm(0.0), 2 * np.pi))
    True
    """
    from scipy.special import ive

    beta = _as_float(beta)
    out = np.empty(beta.shape)
    small = beta <= 1e6
    out[small] = 2.0 * np.pi * ive(0, beta[small])
    b = beta[~small]
    out[~small] = np.sqrt(2.0 * np.pi / b) * (1.0 + 1.0 / (8.0 * b) + 9.0 / (128.0 * b * b))
    return _scalar_or_array(out)


def _ring_blur_points(theta: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Adaptive Gauss-Legendre ring integral, theta in [0, pi], 1-D arrays, beta finite.

    D = int cos(theta + x) exp(-2 beta sin^2(x / 2)) dx / ring_kernel_norm(beta) over the one
    interval of length pi where cos(theta + x) > 0, x in [-pi/2 - theta, pi/2 - theta], on which
    the integrand is smooth. The kernel is cut where it falls below e^-41.5: |x| < X with
    1 - cos X = 41.5 / beta, so however narrow the kernel is, all nodes sit under it (no kernel
    ever slips between quadrature nodes). Nodes are placed in the kernel's own variable x, so the
    steep kernel is evaluated exactly and only the gentle cos(theta + x) sees rounding.
    """
    xg, wg = np.polynomial.legendre.leggauss(_GL_NODES)
    out = np.empty(theta.shape)
    for start in range(0, theta.size, _CHUNK):
        sl = slice(start, start + _CHUNK)
        th, be = theta[sl], beta[sl]
        one_minus_cos = _TAIL / np.maximum(be, 1e-300)
        full = one_minus_cos >= 1.0          # kernel wider than a quarter circle: no cut
        reach = np.where(full, np.inf, 2.0 * np.arcsin(np.sqrt(np.minimum(one_minus_cos, 1.0) / 2.0)))
        lo = np.maximum(-0.5 * np.pi - th, -reach)
        hi = np.maximum(np.minimum(0.5 * np.pi - th, reach), lo)
        centre, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
        x = centre[:, None] + half[:, None] * xg[None, :]
        s = np.sin(0.5 * x)
        with np.errstate(under="ignore"):
            f = np.cos(th[:, None] + x) * np.exp(-2.0 * be[:, None] * s * s)
        out[sl] = (f @ wg) * half / ring_kernel_norm(be)
    return np.clip(out, 0.0, 1.0)


def ring_blur_clamped_cosine(theta_rad, beta):
    """max(cos, 0) blurred on the circle by the ring kernel of one Gaussian profile.

    D(theta) = int cos(theta + x)^+ exp(-2 beta sin^2(x/2)) dx / int exp(-2 beta sin^2(x/2)) dx,
    x over [-pi, pi]: Penner's ring integral for R(d) = exp(-d^2 / (2 v)), d = 2 r sin(x/2),
    beta = r^2 / v (a von Mises kernel of concentration beta). beta = inf is no blur (the flat
    limit), beta = 0 the circular mean 1/pi. Above beta = 1e16 (kernel narrower than 1e-8 rad)
    max(cos theta, 0) is returned bit for bit.

    Parameters
    ----------
    theta_rad : array_like
        Angles (radians), any range.
    beta : array_like
        Concentrations r^2 / v, >= 0 (inf allowed), broadcast against ``theta_rad``.

    Returns
    -------
    ndarray, the broadcast shape, float64, in [0, 1]; NaN where an input is NaN.

    Examples
    --------
    >>> bool(np.isclose(ring_blur_clamped_cosine(2.0, 0.0), 1 / np.pi))
    True
    """
    theta, beta = np.broadcast_arrays(_as_float(theta_rad), _as_float(beta))
    if np.any(beta[~np.isnan(beta)] < 0):
        raise ValueError("beta: expected concentrations >= 0")
    out = np.full(theta.shape, np.nan)
    exact = beta > 1e16
    out[exact] = np.maximum(np.cos(theta[exact]), 0.0)
    t = _reduce_theta(theta)
    rest = (beta <= 1e16) & ~np.isnan(t)
    if np.any(rest):
        out[rest] = _ring_blur_points(t[rest], beta[rest])
    out[np.isnan(t)] = np.nan
    return _scalar_or_array(out)


def _profile_components(profile: str, sigma_mm) -> tuple[np.ndarray, np.ndarray]:
    """(variances (N,) mm^2, weights (N, 3)) of a sum-of-Gaussians profile."""
    if profile == "skin":
        if sigma_mm is not None:
            raise ValueError("sigma_mm: only for profile='gaussian' (the skin profile has fixed widths)")
        return np.array(SKIN_VARIANCES_MM2), np.array(SKIN_WEIGHTS_RGB)
    if profile == "gaussian":
        if sigma_mm is None:
            raise ValueError("sigma_mm: required for profile='gaussian' (profile width in mm, one or R,G,B)")
        s = np.atleast_1d(_as_float(sigma_mm)).ravel()
        if s.size == 1:
            s = np.repeat(s, 3)
        if s.size != 3 or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"sigma_mm: expected one or three finite widths > 0 mm, got {sigma_mm!r}")
        return s * s, np.eye(3)
    raise ValueError(f"profile: expected 'skin' or 'gaussian', got {profile!r}")


def preintegrated(theta_rad, kappa_per_mm, *, profile: str = "skin", sigma_mm=None):
    """Penner & Borshukov's pre-integrated skin diffuse term, per RGB channel.

    D(theta, r) = int_{-pi}^{pi} cos(theta + x)^+ R(2 r sin(x/2)) dx / int_{-pi}^{pi} R(2 r sin(x/2)) dx,
    r = 1 / kappa. For a sum of Gaussians R = sum_i w_i G(v_i, d), G(v, d) = exp(-d^2/(2v)) / (2 pi v),
    each component is a ring blur of concentration beta_i = r^2 / v_i, weighted by its own ring
    integral: D = sum_i w_i n_i D_i / sum_i w_i n_i with n_i = ring_kernel_norm(beta_i) / (2 pi v_i).

    Parameters
    ----------
    theta_rad : array_like
        Angle between normal and light (radians).
    kappa_per_mm : array_like
        Curvature 1/r (1/mm), >= 0, broadcast against ``theta_rad``. kappa = 0 is the flat limit,
        max(cos theta, 0) exactly (as is any kappa < 1e-8 / sqrt(v_max)).
    profile : {"skin", "gaussian"}
        ``"skin"``: d'Eon & Luebke's six Gaussians (``SKIN_VARIANCES_MM2``, ``SKIN_WEIGHTS_RGB``).
        ``"gaussian"``: one Gaussian of width ``sigma_mm``.
    sigma_mm : float or sequence of 3 floats, optional
        The Gaussian's standard deviation (mm), one for all channels or one per R, G, B.

    Returns
    -------
    ndarray, broadcast shape + (3,), float64 in [0, 1]; NaN where an input is NaN.

    Source: Penner & Borshukov, "Pre-Integrated Skin Shading", GPU Pro 2 (2011), ch. II.1;
    profile: d'Eon & Luebke, GPU Gems 3 (2007), ch. 14.

    Examples
    --------
    >>> preintegrated(0.0, 0.0).tolist()
    [1.0, 1.0, 1.0]
    """
    variances, weights = _profile_components(profile, sigma_mm)
    theta, kappa = np.broadcast_arrays(_as_float(theta_rad), _as_float(kappa_per_mm))
    _check_kappa(kappa)
    shape = theta.shape
    theta, kappa = theta.ravel(), kappa.ravel()
    out = np.full((theta.size, 3), np.nan)
    flat = kappa * math.sqrt(float(variances.max())) < 1e-8
    out[flat] = np.maximum(np.cos(theta[flat]), 0.0)[:, None]
    curved = ~flat & ~np.isnan(kappa)
    if np.any(curved):
        th, k = theta[curved], kappa[curved]
        num = np.zeros((th.size, 3))
        den = np.zeros((th.size, 3))
        for v, w in zip(variances, weights):
            if not np.any(w > 0):
                continue
            with np.errstate(under="ignore"):                  # k -> inf: beta -> 0, the 1/pi limit
                beta = (1.0 / k) ** 2 / v
            n_i = ring_kernel_norm(beta) / (2.0 * np.pi * v)
            d_i = ring_blur_clamped_cosine(th, beta)
            num += (w[None, :] * n_i[:, None]) * d_i[:, None]
            den += w[None, :] * n_i[:, None]
        out[curved] = np.clip(num / den, 0.0, 1.0)
    return out.reshape(shape + (3,))


# --------------------------------------------------------------------------- dispatch
def _gray(f):
    return lambda theta, kappa, **p: np.repeat(np.asarray(f(theta, kappa, **p))[..., None], 3, axis=-1)


#: name -> (function of (theta_rad, kappa_per_mm, **params) giving (..., 3), required params,
#: optional params, one line for help texts)
BASELINES: dict[str, tuple[Any, tuple[str, ...], tuple[str, ...], str]] = {
    "lambert": (_gray(lambda t, k: np.broadcast_to(lambert(t), np.broadcast(t, k).shape)), (), (),
                "max(cos theta, 0)"),
    "wrap": (_gray(lambda t, k, w: np.broadcast_to(wrap(t, w=w), np.broadcast(t, k).shape)), ("w",), (),
             "max((cos theta + w) / (1 + w), 0), Fernando 2004; param w >= 0"),
    "cdrf": (_gray(lambda t, k, l_d_mm: cdrf(t, k, l_d_mm=l_d_mm)), ("l_d_mm",), (),
             "clamped cosine blurred by sigma = l_d_mm * kappa, Kubo et al. 2010; param l_d_mm"),
    "preintegrated": (preintegrated, (), ("profile", "sigma_mm"),
                      "Penner & Borshukov 2011 ring integral; profile=skin (d'Eon & Luebke) or "
                      "profile=gaussian with sigma_mm"),
}


def baseline_lut(name: str, *, width: int, height: int, kappa_max_per_mm: float = 0.07,
                 u_axis: str = "theta", **params) -> Lut:
    """Tabulate a baseline on a LUT grid (texel centres, docs/FORMATS.md section 7).

    Parameters
    ----------
    name : {"lambert", "wrap", "cdrf", "preintegrated"}
    width, height : int
        Columns (theta or N.L) and rows (kappa from 0 to ``kappa_max_per_mm``).
    kappa_max_per_mm : float
    u_axis : {"theta", "ndotl"}
    **params
        The formula's parameters: ``w`` (wrap), ``l_d_mm`` (cdrf), ``profile`` and ``sigma_mm``
        (preintegrated).

    Returns
    -------
    Lut with ``view_falloff={"model": "none"}``, no measured curvatures, and
    ``source={"baseline": name, "params": {...}}``.

    Raises
    ------
    ValueError
        Unknown name (the message lists the choices), unknown or missing parameter, bad value.

    Examples
    --------
    >>> baseline_lut("cdrf", width=4, height=2, l_d_mm=10.0).values.shape
    (2, 4, 3)
    """
    if name not in BASELINES:
        hint = did_you_mean(name, BASELINES)
        raise ValueError(f"name: unknown baseline {name!r}, expected one of {', '.join(BASELINES)}"
                         + (f" ({hint})" if hint else ""))
    func, required, optional, _ = BASELINES[name]
    unknown = sorted(set(params) - set(required) - set(optional))
    if unknown:
        accepted = ", ".join(required + optional) or "none"
        raise ValueError(f"params: {name} does not take {', '.join(unknown)} (accepted: {accepted})")
    missing = [p for p in required if p not in params]
    if missing:
        raise ValueError(f"params: {name} needs {', '.join(missing)}")
    if int(width) != width or int(height) != height or width < 2 or height < 1:
        raise ValueError(f"width, height: expected integers, width >= 2 and height >= 1, got {width}x{height}")
    grid = Lut(values=np.zeros((int(height), int(width), 3), np.float32), u_axis=u_axis,
               kappa_min_per_mm=0.0, kappa_max_per_mm=float(kappa_max_per_mm))
    theta = grid.theta_centres_rad()[None, :]
    kappa = grid.kappa_centres_per_mm()[:, None]
    values = np.asarray(func(theta, kappa, **params), dtype=np.float64)
    clean = {k: (v if isinstance(v, str) else np.asarray(v, dtype=float).tolist()) for k, v in params.items()}
    return replace(grid, values=values, view_falloff={"model": "none"}, measured_kappa_per_mm=(),
                   source={"baseline": name, "params": clean})


# --------------------------------------------------------------------------- defaults
#: Parameters a baseline takes when none are given (the viewer's too): w = 0.5 (Fernando's example),
#: l_d = 8 mm (inside the 7-12 mm diffusion lengths of the rig's wax, docs/METHOD.md).
DEFAULT_PARAMS = {"wrap": {"w": 0.5}, "cdrf": {"l_d_mm": 8.0}, "preintegrated": {}}
