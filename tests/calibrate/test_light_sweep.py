"""Light-angle sweeps on non-separable simulated transport (diffusion + single scattering).

Figures measured when this test was written (640 px, radii 50, 30, 15 mm; relative RMS per row
wherever the truth is at least 5 % of the row's maximum, one global scale):
sweep of 5 angles 0.1-0.3 %; single angle (light at 90 deg) 0.55-0.66 % (the lit pole's gap filled by
the line in cos(theta) through calibrate.profiles.pole_fit_bins: this dipole world's rows are not one Monte
Carlo medium's, so the medium's row is not used; 0.7-0.9 % through 10 bins, 2.4-2.9 % by the mirrored
spline); the paper's fixed Gaussian (c = 93.32 deg) on the single-angle data 7.9-8.9 % (7.3-9.1 %, 7.7-7.9 %
then).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from acquire.engine import run_capture
from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, make_sim_rig
from calibrate.pipeline import CalibrationOptions, calibrate_session
from tests.conftest import load_truth, row_errors


def _sweep_session(folder, angles_deg, radii=(50, 30, 15)):
    s = plan_session(folder, radii_mm=radii, darks=1)
    shots = []
    for sh in s.shots:
        if sh.kind != "light":
            shots.append(sh)
            continue
        for a in angles_deg:
            r = math.radians(a)
            shots.append(replace(sh, file=sh.file.replace(".dng", f"_L{a:03d}.dng"),
                                 light_direction=(-math.sin(r), 0.0, -math.cos(r))))
    write_session(s.with_shots(shots))
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=640, seed=9)), s).status == "complete"
    return folder


def _row_errors(folder, result):
    return row_errors(load_truth(folder), result, region="significant")


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    return _sweep_session(base / "single", (90,)), _sweep_session(base / "sweep", (30, 60, 90, 120, 150))


def test_sweep_single_angle_and_the_papers_gaussian(sessions):
    single, sweep = sessions
    e_sweep = _row_errors(sweep, calibrate_session(sweep))
    e_single = _row_errors(single, calibrate_session(single))
    e_paper = _row_errors(single, calibrate_session(single, CalibrationOptions(view_model="paper")))
    assert max(e_sweep.values()) < 0.02, e_sweep
    assert max(e_single.values()) < 0.05, e_single
    assert min(e_paper.values()) > 1.5 * max(e_single.values()), (e_paper, e_single)


def test_sweep_observes_near_normal_and_says_how_much_rests_on_the_model(sessions):
    single, sweep = sessions
    r_single, r_sweep = calibrate_session(single), calibrate_session(sweep)
    for a, b in zip(r_single.spheres, r_sweep.spheres):
        assert b.light_directions == 5 and a.light_directions == 1
        lo, hi = b.profile.theta_deg[b.profile.measured][[0, -1]]
        assert lo < 5 and hi > 175                         # the sweep sees the lit pole and the back
        # theta 30-150 is seen near the normal in a sweep (30 deg steps: typically within 15 deg,
        # worst measured 33 deg on the 15 mm sphere), the lit pole never is in a single shot
        mid = (b.profile.theta_deg > 30) & (b.profile.theta_deg < 150)
        assert np.nanmedian(b.profile.min_phi_deg[mid]) < 15 and np.nanmax(b.profile.min_phi_deg[mid]) < 40
        assert np.nanmin(a.profile.min_phi_deg[a.profile.theta_deg < 30]) > 55
        assert a.profile.modelled.mean() > 2 * b.profile.modelled.mean()


def test_lut_mask_marks_cells_on_the_view_model(sessions):
    from lut.build import MASK_VIEW_MODEL
    from app.calibrate_job import build_products
    single, sweep = sessions
    n_single = int((build_products(calibrate_session(single)).built.mask == MASK_VIEW_MODEL).sum())
    n_sweep = int((build_products(calibrate_session(sweep)).built.mask == MASK_VIEW_MODEL).sum())
    assert n_single > 3 * max(n_sweep, 1), (n_single, n_sweep)


def test_groups_of_one_pose_share_the_silhouette_nearest_their_median():
    """consensus_fits: with 3+ light groups at one turntable angle, each takes the fit whose centre is
    nearest the median (one group's outlier outline no longer sets the sphere's geometry); 2 groups, or
    groups at other angles, keep their own."""
    from dataclasses import dataclass

    from calibrate.pipeline import consensus_fits

    @dataclass(frozen=True)
    class Fit:                                  # the fields consensus_fits reads of a SphereFit
        centre_mm: tuple
        centre_stderr_mm: float = 0.05
        limb_stderr_mm: float = 0.02

    good = [Fit(centre_mm=(0.0, 0.0, 300.0 + d)) for d in (0.1, -0.05, 0.02)]
    bad = Fit(centre_mm=(0.4, 0.0, 296.4))                        # the 3.6 mm outlier of a back-lit limb
    out = consensus_fits([(None, bad), (None, good[0]), (None, good[1]), (None, good[2])])
    assert all(f.centre_mm == good[2].centre_mm for f in out)     # median z 300.06: 300.02 is nearest
    # confirmed by the three good groups (within 3 combined sigma), not the outlier: the outline's part
    # sqrt(0.05^2 - 0.02^2) / sqrt(3), the limb's 0.02 kept whole (one medium's limb for every group)
    want = ((0.05 ** 2 - 0.02 ** 2) / 3 + 0.02 ** 2) ** 0.5
    assert all(f.centre_stderr_mm == pytest.approx(want, rel=1e-12) and f.limb_stderr_mm == 0.02 for f in out)
    two = consensus_fits([(None, bad), (None, good[0])])
    assert two[0] is bad and two[1] is good[0]
    mixed = consensus_fits([(0.0, bad), (0.0, good[0]), (90.0, good[1]), (90.0, good[2]), (0.0, good[2])])
    assert [f.centre_mm for f in mixed] == [good[2].centre_mm, good[2].centre_mm, good[1].centre_mm,
                                            good[2].centre_mm, good[2].centre_mm]
    assert mixed[2] is good[1] and mixed[3] is good[2]          # two groups at 90 deg keep their own
