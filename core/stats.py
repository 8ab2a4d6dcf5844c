"""Robust statistics (pure numbers).

``MAD_SIGMA`` turns a median absolute deviation into the standard deviation of a normal
distribution (1 / Phi^-1(3/4) = 1.4826 to the four decimals the project has always used).
"""
from __future__ import annotations

import numpy as np

#: MAD -> sigma of a normal distribution
MAD_SIGMA = 1.4826


def mad_sigma(values) -> float:
    """Robust standard deviation: ``MAD_SIGMA * median(|x - median(x)|)`` (float64; NaN for no values).

    Examples
    --------
    >>> mad_sigma([1.0, 2.0, 3.0, 4.0, 100.0])
    1.4826
    """
    x = np.asarray(values, dtype=np.float64)
    return MAD_SIGMA * float(np.median(np.abs(x - np.median(x))))
