"""The silhouette's exposure on brackets (issue 13, item 6: Monte Carlo skin1 with a light sweep).

The outline is fitted on ``calibrate.steps.pick_silhouette_frame``'s pick (the longest exposure not
clipped on 2 % of its window); where that gives too few edge points the group's other exposures are
tried, longer first (``calibrate.steps.silhouette_frames``). Tolerance: as tests/calibrate/
test_geometry_uncertainty.py, each centre within 0.3 mm of truth.json or a ``geometry_uncertain``
warning naming the sphere, and every centre within 3 of its stated standard uncertainties.
"""
from __future__ import annotations

import numpy as np

from acquire.sim.truth import load_truth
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
