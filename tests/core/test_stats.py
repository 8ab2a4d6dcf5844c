"""core.stats: the robust sigma every stage uses."""
import numpy as np
import pytest

from core.stats import MAD_SIGMA, mad_sigma


def test_constant():
    assert MAD_SIGMA == 1.4826          # the four decimals every caller has always used


def test_normal_sample():
    """200 000 draws of N(3, 2.5^2): the MAD's relative standard error is 1.17 / sqrt(n) = 0.26 %;
    within 1 % (measured: 0.1 % for this seed)."""
    x = np.random.default_rng(12).normal(3.0, 2.5, 200_000)
    assert mad_sigma(x) == pytest.approx(2.5, rel=0.01)


def test_outliers_do_not_move_it():
    x = np.random.default_rng(5).normal(0.0, 1.0, 20_000)
    clean = mad_sigma(x)
    x[:500], x[500:1000] = 1e6, -1e6            # 5 % wild values, both sides: a few % wider
    assert mad_sigma(x) == pytest.approx(clean, rel=0.1)
    assert np.std(x) > 1e4


def test_same_numbers_as_the_literal():
    """Bit-identical with the expression it replaced."""
    x = np.random.default_rng(1).normal(size=1001)
    assert mad_sigma(x) == 1.4826 * float(np.median(np.abs(x - np.median(x))))
    assert mad_sigma([1.0, 2.0, 3.0, 4.0, 100.0]) == 1.4826
