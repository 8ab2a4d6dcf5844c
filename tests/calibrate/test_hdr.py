"""Exposure brackets: the merge keeps the dark side's signal within its noise; clipping never leaks."""
from __future__ import annotations

import numpy as np
import pytest

from calibrate.hdr import Exposure, merge_exposures
from calibrate.pipeline import calibrate_session
from tests.conftest import load_truth, make_sim_session


def _bracket(x, times, *, white=16000.0, read=2.0, rng):
    exps = []
    for t in times:
        s = rng.poisson(x * t) + rng.normal(0, read, x.shape)
        clipped = s >= white
        exps.append(Exposure(np.minimum(s, white)[..., None], clipped, t))
    return exps


def test_merge_is_unbiased_and_beats_every_single_exposure():
    rng = np.random.default_rng(0)
    x = np.concatenate([np.full(20000, 20.0), np.full(20000, 40000.0)]).reshape(1, -1)   # dark and bright (DN/s)
    times = (0.05, 0.25, 1.0)
    m = merge_exposures(_bracket(x, times, rng=rng), white_dn=16000.0)
    dark, bright = m.radiance[0, :20000, 0], m.radiance[0, 20000:, 0]
    # bright clips at 1.0 s (40000 DN): the two shorter exposures carry it
    assert not np.isnan(bright).any()
    assert bright.mean() == pytest.approx(40000, rel=2e-3)
    # dark side: mean within 3 standard errors of the truth, noise close to the long exposure's
    se = dark.std() / np.sqrt(dark.size)
    assert abs(dark.mean() - 20.0) < 3 * se
    single = [e.signal_dn[0, :20000, 0] / e.exposure_s for e in _bracket(x, times, rng=np.random.default_rng(1))]
    assert dark.std() <= min(s.std() for s in single) * 1.02
    # the reported stderr matches the scatter
    assert np.nanmedian(m.stderr[0, :20000, 0]) == pytest.approx(dark.std(), rel=0.1)


def test_all_clipped_is_nan_and_flagged():
    e = Exposure(np.full((2, 2, 1), 16000.0), np.ones((2, 2), bool), 0.1)
    m = merge_exposures([e, e], white_dn=16000.0)
    assert np.isnan(m.radiance).all() and m.all_clipped.all()


def test_bracketed_session_keeps_the_back_of_the_sphere(tmp_path):
    """A 50 mm sphere: 1 s clips the lit side, 0.05 s leaves the back in the read noise; merged, both hold."""
    folder = make_sim_session(tmp_path / "b", radii=(50,), width_px=480, exposures=(0.05, 0.25, 1.0), darks=1)
    single = make_sim_session(tmp_path / "s", radii=(50,), width_px=480, exposures=(0.05,), darks=1)
    truth = load_truth(folder)
    tt = np.array(truth["theta_deg"])
    errs = {}
    for name, f in (("bracket", folder), ("short", single)):
        res = calibrate_session(f)
        s = res.spheres[0]
        true = np.interp(s.profile.theta_deg, tt, truth["spheres"][0]["profile_phi0"]["gray"])
        lit = (s.profile.theta_deg > 30) & (s.profile.theta_deg < 80)
        k = np.sum(true[lit] * s.profile.corrected[lit, 0]) / np.sum(s.profile.corrected[lit, 0] ** 2)
        back = (s.profile.theta_deg > 110) & (s.profile.theta_deg < 150) & s.profile.measured
        errs[name] = float(np.sqrt(np.mean((k * s.profile.corrected[back, 0] - true[back]) ** 2)) / true[back].mean())
    # measured: bracket 4.9 % relative RMS on the dim back (a few DN per 50 ms), the short exposure alone 33 %
    assert errs["bracket"] < 0.1
    assert errs["bracket"] < 0.5 * errs["short"]
