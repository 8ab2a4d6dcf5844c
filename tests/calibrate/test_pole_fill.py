"""The lit pole's fill with one light (calibrate.steps.material_pole_fills): known truth in, the gap recovered.

Truth: the committed Monte Carlo tables' phi = 0 rows (acquire/sim/mc_tables, 4-degree bins) of the wax, the
g = 0.8 wax and skin1 at the 8 radii 15-50 mm, with the bins below 20 deg hidden as one light hides them. The
fill fits the medium with the Monte Carlo surrogate (core/mc_surrogate: other runs on a grid, interpolated)
to the bins that remain and reads the gap from it and from the line in cos(theta); the truth's gap is never
seen. Through calibrate on rendered sessions: tests/calibrate/test_mc_accuracy.py and bench/bench_pole_fill.py.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from acquire.sim.mctable import truth_rows
from calibrate.profiles import pole_fill_line, pole_fit_bins
from calibrate.steps import material_pole_fills

RADII = (15, 20, 25, 30, 35, 40, 45, 50)
GAP_DEG = 20.0


def _spheres(medium: str, radii=RADII, rename: str = ""):
    """Gray rows of the medium's truth with the gap hidden: (sphere-like objects, the truth values (T, 1))."""
    header, rows = truth_rows(medium, radii)
    out = []
    for r in rows:
        v = r.values.mean(axis=1, keepdims=True)
        se = np.sqrt((r.stderr ** 2).sum(axis=1, keepdims=True)) / 3.0
        meas = r.theta_deg > GAP_DEG
        prof = SimpleNamespace(theta_deg=r.theta_deg, corrected=np.where(meas[:, None], v, 0.0), stderr=se,
                               measured=meas, model_stderr=None)
        rid = f"{rename}r{1.0 / r.kappa_per_mm:g}"
        out.append((SimpleNamespace(spec=SimpleNamespace(id=rid, radius_mm=1.0 / r.kappa_per_mm), profile=prof), v))
    return header, out


@pytest.mark.parametrize("medium", ["wax", "wax_forward", "skin1"])
def test_the_gap_is_read_from_the_fitted_medium_and_the_line(medium):
    """The gap's mean relative error per sphere: measured -0.6 to +1.1 % (wax), +0.5 to +2.6 % (g = 0.8 wax),
    -1.7 to +1.7 % (skin1): asserted within 3 %. The fill is the mean of the medium's row (scaled to the bins
    nearest the pole) and the line through them, so each half is checked against the fill too; its stderr is
    positive and finite."""
    header, sph = _spheres(medium)
    pf = material_pole_fills([s for s, _ in sph], {"model": "fresnel", "eta": header["eta"]})
    assert pf.fit is not None and set(pf.fills) == {s.spec.id for s, _ in sph}, pf.note
    assert pf.note.startswith("lit pole of 8 sphere(s) filled by the mean of the fitted medium's row"), pf.note
    for s, truth in sph:
        fill, se = pf.fills[s.spec.id]
        lo = fill.shape[0]
        assert lo == int(np.argmax(s.profile.measured)) == 5
        assert abs(float(np.mean(fill[:, 0] / truth[:lo, 0] - 1.0))) < 0.03, s.spec.id
        line = pole_fill_line(s.profile.theta_deg, s.profile.corrected, s.profile.stderr, s.profile.measured)[0]
        medium_row = 2.0 * fill - line
        assert np.all(medium_row > 0) and np.all(np.isfinite(se)) and np.all(se > 0)


def test_rows_of_two_media_are_filled_by_the_line_and_the_note_says_why():
    """Four spheres of the wax and four of skin1 are not one homogeneous medium: some row lies more than 5 % RMS
    from the best fit (calibrate.material.ROW_RESIDUAL_LIMIT), so no gap is filled from it; the note names
    the row."""
    _, wax = _spheres("wax", (15, 25, 35, 45))
    _, skin = _spheres("skin1", (20, 30, 40, 50), rename="s")
    spheres = [s for s, _ in wax + skin]
    pf = material_pole_fills(spheres, {"model": "fresnel", "eta": 1.44})
    assert pf.fills == {}
    assert pf.note.startswith("lit pole filled by the line in cos(theta), not from the fitted medium: material "
                              "fit: the "), pf.note
    assert "RMS from the fitted homogeneous medium (limit 5 %)" in pf.note


def test_nothing_to_fill_where_every_lit_pole_was_measured():
    _, sph = _spheres("wax", (15, 30))
    for s, v in sph:
        s.profile.measured[:] = True
        s.profile.corrected[:] = v
    pf = material_pole_fills([s for s, _ in sph], {"model": "fresnel", "eta": 1.44})
    assert pf.fills == {} and pf.fit is None and pf.note == ""


def test_the_fit_base_grows_with_the_gap():
    """The fill rests on 1.5 x the gap's bins, at least 10 and at most 30: a sweep's 2-bin gap on 10 bins, one
    light's 20-bin gap on 30 (through 10 the line read one light's gap up to 6.4 % RMS off, bench_pole_fill)."""
    assert [pole_fit_bins(n) for n in (0, 1, 2, 7, 8, 12, 20, 40)] == [10, 10, 10, 10, 12, 18, 30, 30]
    th = np.arange(0.5, 180.0, 1.0)
    v = (1.0 + np.cos(np.radians(th)))[:, None]
    few = th > 20.0
    few[50:] = False                                   # 30 measured bins after a 21-bin gap: just enough
    assert pole_fill_line(th, v, 0.01 * v, few) is not None
    few[49] = False                                    # 29: too few for the line that gap needs
    assert pole_fill_line(th, v, 0.01 * v, few) is None
