"""The silhouette's exposure on brackets and its rough outline on a crescent (issue 13, item 6: Monte
Carlo skin1 with a light sweep).

The outline is fitted on ``calibrate.steps.pick_silhouette_frame``'s pick (the longest exposure not
clipped on 2 % of its window); where that gives too few edge points the group's other exposures are
tried, longer first (``calibrate.steps.silhouette_frames``). Tolerance: as tests/calibrate/
test_geometry_uncertainty.py, each centre within 0.3 mm of truth.json or a ``geometry_uncertain``
warning naming the sphere, and every centre within 3 of its stated standard uncertainties.
"""
from __future__ import annotations

import numpy as np
import pytest

from acquire.sim.truth import load_truth
from calibrate import silhouette
from calibrate.pipeline import calibrate_session
from calibrate.steps import silhouette_frames

TOL_MM = 0.3


class _Mos:
    def __init__(self, clipped_share):
        self.shape = (100, 100)
        self._n = int(clipped_share * 100 * 100)

    def saturated_count(self):
        return self._n


def test_silhouette_frames_pick_first_then_longer_then_shorter():
    frames = [("s4", 4.0, _Mos(0.30)), ("s025", 0.25, _Mos(0.0)), ("s1", 1.0, _Mos(0.0)), ("s2", 2.0, _Mos(0.05))]
    # the pick (1 s: the longest under 2 % clipped), then 2 s and 4 s, then 0.25 s
    assert [f[0] for f in silhouette_frames(frames)] == ["s1", "s2", "s4", "s025"]
    one = [("s", 0.25, _Mos(0.5))]
    assert silhouette_frames(one) == one                      # a single exposure: fitted as before


@pytest.mark.parametrize("dx, r_inner, jitter", [(40, 130, 1.0), (60, 150, 1.5), (35, 125, 2.0), (40, 130, 0.0)])
def test_rough_outline_of_a_crescent_is_its_outer_side(dx, r_inner, jitter, monkeypatch):
    """A sphere lit from behind shows a crescent: the disc of radius 100 px at (200, 200) less a larger
    disc shifted right by ``dx`` (its inner side, the terminator), its outer edge rippled by ``jitter``
    px. The rough outline is the outer side: centre and radius within 4 px (measured 0.1-2.9 px); the
    highest-inlier circle alone (``OUTSIDE_SHARE`` 1) took the inner side on the rippled ones, radius 26-53 px off
    (as on the Monte Carlo skin1 45 mm sphere lit from 150 deg at 1 s, its rough radius 142 px, not 130)."""
    yy, xx = np.mgrid[0:400, 0:400]
    img = np.random.default_rng(1).normal(0.0, 1.0, (400, 400)).astype(np.float32)
    ang = np.arctan2(yy - 200, xx - 200)
    outer = np.hypot(xx - 200, yy - 200) < 100 + jitter * np.sin(7 * ang) * np.cos(13 * ang)
    img[outer & (np.hypot(xx - 200 - dx, yy - 200) > r_inner)] += 500.0
    c, r = silhouette.rough_outline(img)
    assert np.hypot(c[0] - 200, c[1] - 200) < 4.0 and abs(r - 100) < 4.0, (c, r)
    if jitter > 0:
        monkeypatch.setattr(silhouette, "OUTSIDE_SHARE", 1.0)
        c0, r0 = silhouette.rough_outline(img)
        assert abs(r0 - 100) > 20.0, (c0, r0)               # the test's case: the inner side, without the check


def test_mc_skin1_sweep_with_a_bracket_calibrates_within_tolerance_or_says_so(tmp_path):
    """Monte Carlo skin1, the 35 and 15 mm spheres, a 5-angle sweep (30-150 deg), 0.25 + 1 s, 640 px,
    seed 4. Measured: r35 0.164 mm off (stated 0.073 mm), r15 0.483 mm (stated 0.397 mm, warned).
    (This small session fits on its picks alone; the bench's 8-sphere session, bench/bench_mc_accuracy.py,
    needed the fallback: its 45 mm sphere lit from 150 deg gave 8 % of its outline at 1 s and fitted at
    0.25 s.)"""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    folder = tmp_path / "s"
    s = plan_session(folder, radii_mm=(35, 15), darks=1, exposures_s=(0.25, 1.0),
                     light_angles_deg=[30.0, 60.0, 90.0, 120.0, 150.0])
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=640, seed=4, physics="mc", mc_medium="skin1")),
                       s).status == "complete"
    res = calibrate_session(folder)
    truth = {t["id"]: np.asarray(t["centre_mm"]) for t in load_truth(folder)["spheres"]}
    warned = {w.sphere for w in res.warnings if w.code == "geometry_uncertain"}
    assert {x.spec.id for x in res.spheres} == {"r35", "r15"}
    for x in res.spheres:
        err = float(np.linalg.norm(np.asarray(x.fit.centre_mm) - truth[x.spec.id]))
        assert err < TOL_MM or x.spec.id in warned, (x.spec.id, err, res.warnings)
        assert err < 3.0 * x.fit.centre_stderr_mm, (x.spec.id, err, x.fit.centre_stderr_mm)


def test_a_pick_with_too_few_edges_is_fitted_on_the_other_exposure(tmp_path, monkeypatch):
    """The fallback itself: a clean wax session (25 mm, 640 px, 0.25 + 1 s) whose picked shot is made to
    report too few edge points is fitted on its other exposure, its centre within 0.3 mm of truth.json
    (measured 0.198 mm);
    where every exposure reports it, the refusal names the picked shot (not the group's first file)."""
    from calibrate import pipeline
    from calibrate.silhouette import SilhouetteError
    from core.errors import UserError
    from tests.calibrate.conftest import clean_session

    folder = clean_session(tmp_path / "s", 640, "wax", (25,), exposures=(0.25, 1.0))
    truth = np.asarray(load_truth(folder)["spheres"][0]["centre_mm"])
    real = pipeline._fit_frame
    tried = []

    def dark_pick(session, spec, shot, mos, *args, fail_all=False, **kw):
        tried.append(shot.file)
        if len(tried) == 1 or fail_all:
            raise SilhouetteError("too-few-edges", "only 3 usable edge points (1% of the outline)")
        return real(session, spec, shot, mos, *args, **kw)

    monkeypatch.setattr(pipeline, "_fit_frame", dark_pick)
    res = calibrate_session(folder)
    assert len(tried) == 2 and tried[0] != tried[1], tried
    err = float(np.linalg.norm(np.asarray(res.spheres[0].fit.centre_mm) - truth))
    assert err < TOL_MM, err
    tried.clear()
    monkeypatch.setattr(pipeline, "_fit_frame", lambda *a, **k: dark_pick(*a, fail_all=True, **k))
    with pytest.raises(UserError) as exc:
        calibrate_session(folder)
    assert exc.value.where.endswith(tried[0]) and "only 3 usable edge points" in exc.value.what, exc.value
