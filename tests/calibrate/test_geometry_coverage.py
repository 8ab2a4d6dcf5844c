"""The sphere centre's stated uncertainty covers its error, out of sample (issues 13 and 15).

Most of a centre's error lies along the line of sight: the distance rests on the outline's apparent
size, and a radial bias of the limb of a few hundredths of a pixel moves a 15 mm sphere at 640 px by
tenths of a mm. ``SphereFit.depth_stderr_mm`` / ``lateral_stderr_mm`` (written to summary.json as
``centre_depth_stderr_mm`` / ``centre_lateral_stderr_mm``) add to the jackknife and the limb model's
alternatives the limb's own edge term, ``calibrate.silhouette.LIMB_EDGE_PX``, which was set on the
dipole sample session and the Monte Carlo accuracy sessions of wax, wax_forward and skin1 (seed 2031). Here
it is checked on what it was not set on: Monte Carlo wax_forward (g 0.8) and skin1 at 640 px, another
placement and noise draw (seed 11), one light at 90 deg, six spheres each; the truth is each session's
truth.json (the simulator's placed centres).

Tolerance (measured once, seed 11; the figures are this test's own): at least 8 of the 12 spheres'
depth errors within 2 stated sigma (measured 12; with the jackknife and the alternatives alone, the
uncertainty before the edge term, 11), every one within 3 sigma (measured at most 1.97; before, 2.56),
and at least 10 of the 12 lateral errors within 2 stated sigma (both components together; measured 12).
The limb's bias is shared by one medium's spheres, so misses come together (wax_forward's six spheres
at 0.8-2.0 sigma, all too far: its limb reads +0.02 px on average). With the limb model's fixed lit
profile and the edge term set on the sample and MC wax alone (0.033 px) this test measured 8 of 12
(before the edge term 7, at most 2.50 sigma; before, 4.13), and on the simulator's first, bin-by-bin
field 9 of 12. The stated sigma must not buy its coverage by size: the median |depth error| / sigma is
at least 0.5 (measured 0.71; a sigma three times too large would give about 0.3).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from acquire.sim.truth import load_truth
from calibrate.outputs import summary_dict
from calibrate.pipeline import calibrate_session

RADII = (50, 40, 30, 25, 20, 15)


def _session(folder, medium):
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    s = plan_session(folder, radii_mm=RADII, darks=1, exposures_s=(0.25,))
    write_session(s)
    s = read_session(folder)
    rig = make_sim_rig(s, SimConfig(width_px=640, seed=11, physics="mc", mc_medium=medium))
    assert run_capture(rig, s).status == "complete"
    return folder


def _split(fit, truth_centre):
    """(depth error, lateral error) of a fit's centre against the truth: along the line of sight and across."""
    e = np.asarray(fit.centre_mm, dtype=np.float64) - truth_centre
    los = truth_centre / np.linalg.norm(truth_centre)
    depth = float(e @ los)
    return depth, float(np.linalg.norm(e - depth * los))


@pytest.mark.slow
def test_stated_centre_uncertainty_covers_the_error_on_media_it_was_not_set_on(tmp_path):
    zd, zl, zd_before = [], [], []
    for medium in ("wax_forward", "skin1"):
        folder = _session(tmp_path / medium, medium)
        res = calibrate_session(folder)
        truth = {s["id"]: np.asarray(s["centre_mm"], dtype=np.float64) for s in load_truth(folder)["spheres"]}
        summary = {s["id"]: s for s in json.loads(json.dumps(summary_dict(res)))["spheres"]}
        for s in res.spheres:
            depth, lateral = _split(s.fit, truth[s.spec.id])
            out = summary[s.spec.id]
            # summary.json states what the fit states (rounded to 4 decimals), the whole as the parts' quadrature
            assert out["centre_depth_stderr_mm"] == pytest.approx(s.fit.depth_stderr_mm, abs=1e-4)
            assert out["centre_lateral_stderr_mm"] == pytest.approx(s.fit.lateral_stderr_mm, abs=1e-4)
            assert out["centre_stderr_mm"] == pytest.approx(np.hypot(s.fit.depth_stderr_mm, s.fit.lateral_stderr_mm),
                                                            abs=1e-4)
            zd.append(abs(depth) / s.fit.depth_stderr_mm)
            zl.append(lateral / s.fit.lateral_stderr_mm)
            zd_before.append(abs(depth) / s.fit.centre_stderr_mm)
    zd, zl = np.array(zd), np.array(zl)
    report = (np.round(zd, 2).tolist(), np.round(zl, 2).tolist(), np.round(zd_before, 2).tolist())
    assert (zd <= 2.0).sum() >= 8, report
    assert (zd <= 3.0).all(), report
    assert (zl <= 2.0).sum() >= 10, report
    assert np.median(zd) >= 0.5, report


def test_the_edge_term_is_carried_to_depth_by_the_outline_size():
    """``depth_per_px``: d distance / d apparent radius = r cos^3(beta) / (f sin^2(beta)), against a
    numerical derivative of d(a) = r / sin(atan(a / f)) within 1e-6; 7.3 mm per px for a 15 mm sphere at
    320 mm on a 640 px frame (f 930 px). ``limb_edge_px`` is LIMB_EDGE_PX on a sharp edge and grows with a
    soft edge's window."""
    from core.optics import PinholeCamera
    from calibrate import silhouette as sil

    cam = PinholeCamera.from_sensor(width_px=640, height_px=456, sensor_width_mm=23.4, focal_length_mm=34.0)
    r, d = 15.0, 320.0
    beta = np.arcsin(r / d)
    a = cam.focal_px * np.tan(beta)
    h = 1e-4
    num = (r / np.sin(np.arctan((a - h) / cam.focal_px)) - r / np.sin(np.arctan((a + h) / cam.focal_px))) / (2 * h)
    assert sil.depth_per_px(cam, r, beta) == pytest.approx(num, rel=1e-6)
    assert 7.0 < sil.depth_per_px(cam, r, beta) < 7.6
    assert sil.limb_edge_px(0.0) == sil.limb_edge_px(0.74) == sil.LIMB_EDGE_PX      # focused: 0.57-0.74 px
    assert sil.LIMB_EDGE_PX < sil.limb_edge_px(0.8) < sil.limb_edge_px(0.95) < sil.limb_edge_px(1.0)
    assert sil.limb_edge_px(1.2) > 2 * sil.LIMB_EDGE_PX


def test_summary_states_null_where_the_centre_uncertainty_could_not_be_measured():
    """Too few edge points to jackknife: the uncertainty is infinite, written as null (never a number)."""
    from types import SimpleNamespace

    from calibrate.outputs import centre_stderr

    assert centre_stderr(SimpleNamespace(depth_stderr_mm=float("inf"), lateral_stderr_mm=0.02)) == {
        "centre_stderr_mm": None, "centre_depth_stderr_mm": None, "centre_lateral_stderr_mm": 0.02}
    assert centre_stderr(SimpleNamespace(depth_stderr_mm=0.3, lateral_stderr_mm=0.04))["centre_stderr_mm"] == \
        pytest.approx(0.3027, abs=1e-4)
