"""Exposure brackets merged into one linear radiance image (core: pure numbers).

Each exposure i gives an estimate x_i = s_i / t_i (signal in DN over exposure time) of the
radiance x; with shot noise and read noise, var(s_i) = s_i / g + sigma_r^2, so the
minimum-variance combination weights each estimate by

    w_i = t_i^2 / (max(x t_i, 0) / g + sigma_r^2)

using the pooled estimate x for the variance (two passes). Clipped photosites (and those within
``near_clip`` of the white level, where sensors turn non-linear) get weight 0. Near-black values
need no special case: their weight falls with t_i^2 / sigma_r^2, so the longest unclipped
exposure dominates the dark back of a sphere, and its signal is kept rather than thresholded away.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Exposure:
    """One exposure of a bracket, on 2x2 quads: ``signal_dn`` (h, w, C), ``clipped`` (h, w), ``exposure_s``."""
    signal_dn: np.ndarray
    clipped: np.ndarray
    exposure_s: float


@dataclass(frozen=True)
class MergedImage:
    """``radiance`` (h, w, C) float32 in DN/s (NaN where every exposure clipped), ``stderr`` alike,
    ``n_used`` (h, w) exposures used per quad, ``all_clipped`` (h, w)."""
    radiance: np.ndarray
    stderr: np.ndarray
    n_used: np.ndarray
    all_clipped: np.ndarray


def merge_exposures(exposures: list[Exposure], *, white_dn, read_noise_dn: float = 2.0,
                    gain_e_per_dn: float = 1.0, near_clip: float = 0.95) -> MergedImage:
    """Inverse-variance merge of an exposure bracket.

    Parameters
    ----------
    exposures : list of Exposure
        The same scene at different exposure times, all of one shape.
    white_dn : float or array (C,)
        White level minus black, per channel in the units of ``signal_dn`` (after white balance):
        signals above ``near_clip * white_dn`` are not used.
    read_noise_dn, gain_e_per_dn : float
        Noise model of the sensor (the gain only sets the balance between shot and read noise).

    Examples
    --------
    >>> import numpy as np
    >>> a = Exposure(np.full((1, 1, 1), 100.0), np.zeros((1, 1), bool), 0.1)
    >>> b = Exposure(np.full((1, 1, 1), 1000.0), np.zeros((1, 1), bool), 1.0)
    >>> float(merge_exposures([a, b], white_dn=16000).radiance[0, 0, 0])
    1000.0
    """
    if not exposures:
        raise ValueError("exposures: expected at least one")
    shape = exposures[0].signal_dn.shape
    if any(e.signal_dn.shape != shape for e in exposures):
        raise ValueError("exposures: every exposure must have the same shape")
    if any(not e.exposure_s > 0 for e in exposures):
        raise ValueError("exposures: exposure_s must be positive")
    white = np.broadcast_to(np.asarray(white_dn, dtype=np.float64), shape[-1:])
    if not np.all(white > 0) or read_noise_dn < 0 or not gain_e_per_dn > 0:
        raise ValueError("white_dn, read_noise_dn, gain_e_per_dn: expected positive values")
    # float32 and in place: a 50 mm sphere at 24 MP is 2 M quads x 3 channels per exposure
    lim = (near_clip * white).astype(np.float32)
    signals = [np.asarray(e.signal_dn, dtype=np.float32) for e in exposures]
    unusable = []
    for e, sig in zip(exposures, signals):
        bad = ~((sig < lim) & (sig > np.float32(-np.inf)))  # NaN and -Inf compare False: unusable too
        if e.clipped.any():
            bad |= e.clipped[..., None]
        unusable.append(bad)
    var_r = np.float32(max(read_noise_dn, 1e-3) ** 2)
    est = None
    for _ in range(2 if len(exposures) > 1 else 1):        # one exposure: the first pass is final
        num = np.zeros(shape, np.float32)
        den = np.zeros(shape, np.float32)
        for e, sig, bad in zip(exposures, signals, unusable):
            t = np.float32(e.exposure_s)
            rate = sig / t
            np.copyto(rate, np.float32(0.0), where=bad)
            w = np.maximum(est if est is not None else rate, np.float32(0.0))
            w *= t / np.float32(gain_e_per_dn)
            w += var_r
            np.divide(t * t, w, out=w)
            np.copyto(w, np.float32(0.0), where=bad)
            den += w
            rate *= w
            num += rate
        with np.errstate(invalid="ignore", divide="ignore"):
            est = num / den
    with np.errstate(invalid="ignore", divide="ignore"):
        stderr = 1.0 / np.sqrt(den)
    none = den <= 0
    est[none] = np.nan
    stderr[none] = np.nan
    n_used = np.sum([~np.any(bad, axis=-1) for bad in unusable], axis=0)
    all_clipped = np.all(none, axis=-1)
    return MergedImage(radiance=est, stderr=stderr, n_used=n_used, all_clipped=all_clipped)
