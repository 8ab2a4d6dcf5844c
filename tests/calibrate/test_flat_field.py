"""Flat-field shots end to end: ``acquire plan --flats`` -> the simulated rig renders a lit diffuser
through its vignetting -> calibrate divides every shot by the normalised flat.

Truth: acquire/sim/truth.json (the rows) and the simulator's own vignetting law, 1 - v r^2 with r the
distance from the principal point over the corner's (acquire/sim/render.py lens_conditions).
Tolerances, measured at 2000 px on the 50 and 25 mm spheres (as bench/bench_conditions.py --quick):
30 % vignetting moves the rows +0.38 / +0.29 points off the clean session without a flat (the
README's figure), and with one flat-field shot +0.025 / -0.029 points: held within 0.1 point. At
640 px the noise alone moves the rows by up to 0.4 point (seeds 4-7), so the rows are held there
only at 2000 px.
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from acquire.engine import run_capture
from acquire.plan import expand_plan, plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, make_sim_rig, sim_camera_model
from acquire.sim.truth import load_truth, row_errors
from app.acquire_cli import main
from calibrate.frames import read_corrections
from calibrate.pipeline import calibrate_session
from tests.calibrate.conftest import MEDIA
from tests.conftest import user_error_line


def _session(folder, width, radii, flats=0, **sim):
    s = plan_session(folder, radii_mm=radii, darks=1, exposures_s=(0.25,), flats=flats)
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=width, **{"seed": 4, **MEDIA["wax"], **sim})), s).status \
        == "complete"
    return folder


def test_plan_takes_flats_after_the_samples_with_the_diffuser_placed(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "s"), "--radii", "20", "--exposures", "0.1", "0.4", "--flats", "2",
                 "--flat-exposure", "0.05"]) == 0
    s = read_session(tmp_path / "s")
    flats = [x for x in s.shots if x.kind == "flat"]
    assert [x.file for x in flats] == ["raw/flat_50ms_00.dng", "raw/flat_50ms_01.dng"]
    assert all(x.sphere is None and x.exposure_s == 0.05 for x in flats)
    steps = expand_plan(s)
    i = next(k for k, st in enumerate(steps) if st.shot is flats[0])
    placed = [st for st in steps[:i] if st.action == "place_sphere"]
    assert placed[-1].params == {"sphere": None, "diffuser": True}
    assert [st for st in steps[:i] if st.action == "light"][-1].params == {"on": True}
    # a sample after a flat is placed again (one placement state: a resumed run replays the last)
    s2 = plan_session(tmp_path / "t", radii_mm=(20,), flats=1)
    s2 = replace(s2, shots=(s2.shots[-1], *s2.shots[:-1]))
    acts = [(st.action, st.params.get("sphere")) for st in expand_plan(s2) if st.action == "place_sphere"]
    assert acts == [("place_sphere", None), ("place_sphere", "r20")]
    capsys.readouterr()
    rc = main(["plan", str(tmp_path / "u"), "--radii", "20", "--flat-exposure", "0.05"])
    user_error_line(rc, capsys, "--flat-exposure", "without --flats")
    rc = main(["plan", str(tmp_path / "v"), "--radii", "20", "--flats", "-1"])
    user_error_line(rc, capsys, "--flats", "expected a number of flat-field shots 0..1000")


def test_the_simulated_flat_shows_the_vignetting_and_survives_hot_pixels(tmp_path):
    """The flat calibrate reads (quads, median 1) is the simulator's vignetting law to its noise: the
    ratio's scatter 0.7 % per quad (measured 0.0071; shot noise of a 6000 DN flat), no trend left
    (slope against r^2 measured 0.0002). Hot pixels (clipped in the flat too) are filled from their
    neighbours, not a refusal."""
    folder = _session(tmp_path / "s", 640, (40,), flats=1, vignetting=0.3, hot_pixels=300)
    s = read_session(folder)
    flat = read_corrections(s).flat
    cfg = SimConfig.from_json(json.loads((folder / "simulation.json").read_text()))
    cam = sim_camera_model(s, cfg)
    ys, xs = np.mgrid[0:flat.shape[0], 0:flat.shape[1]] * 2 + 0.5
    rr = ((xs - cam.cx) ** 2 + (ys - cam.cy) ** 2) / (cam.cx ** 2 + cam.cy ** 2)
    ratio = flat / (1.0 - 0.3 * rr)
    ratio /= np.median(ratio)
    assert np.all(np.isfinite(flat)) and ratio.std() < 0.01, ratio.std()
    assert abs(np.polyfit(rr.ravel(), ratio.ravel(), 1)[0]) < 0.003


@pytest.fixture(scope="module")
def clean_2000(tmp_path_factory):
    folder = _session(tmp_path_factory.mktemp("clean") / "s", 2000, (50, 25))
    res = calibrate_session(folder)
    return row_errors(load_truth(folder), res), res


def test_vignetting_30pct_with_a_flat_is_within_a_tenth_of_a_point(tmp_path, clean_2000):
    e0, r0 = clean_2000
    assert r0.warnings == ()
    rows = {}
    for name, flats in (("without", 0), ("with", 1)):
        folder = _session(tmp_path / name, 2000, (50, 25), flats=flats, vignetting=0.3)
        res = calibrate_session(folder)
        assert res.warnings == (), (name, res.warnings)
        rows[name] = row_errors(load_truth(folder), res)
    # without a flat the rows stay off by the README's figure (+0.38 / +0.29 points measured) ...
    assert rows["without"]["r50"] - e0["r50"] > 0.002, (rows, e0)
    # ... and the flat brings them back (measured +0.025 / -0.029 points)
    assert all(abs(rows["with"][k] - e0[k]) < 0.001 for k in e0), (rows, e0)


def test_a_sample_after_the_flat_takes_the_diffusers_place(tmp_path):
    """Shots in any order: the simulated operator takes the diffuser away when a sphere is placed."""
    import rawpy

    s = plan_session(tmp_path / "s", radii_mm=(20,), flats=1, exposures_s=(0.25,))
    s = replace(s, shots=(s.shots[-1], *s.shots[:-1]))       # the flat first
    write_session(s)
    s = read_session(tmp_path / "s")
    assert run_capture(make_sim_rig(s, SimConfig(width_px=160, seed=4)), s).status == "complete"
    with rawpy.imread(str(tmp_path / "s" / "raw" / "flat_250ms_00.dng")) as raw:
        flat = raw.raw_image_visible.astype(float) - 512
    with rawpy.imread(str(next((tmp_path / "s" / "raw").glob("r20_*.dng")))) as raw:
        sphere = raw.raw_image_visible.astype(float) - 512
    assert flat[:8, :8].mean() > 2000 and abs(sphere[:8, :8].mean()) < 20     # the corner: lit / black


def test_a_dark_flat_is_one_line_naming_it(tmp_path):
    """A flat that holds nothing after its dark (the diffuser unlit: here the dark frame copied over it)
    is refused by name, not divided by (a median of 0 gave NaN gains and a 'minimum gain nan')."""
    from core.errors import UserError
    folder = _session(tmp_path / "s", 320, (40,), flats=1)
    s = read_session(folder)
    flat = next(x for x in s.shots if x.kind == "flat")
    dark = next(x for x in s.shots if x.kind == "dark")
    s.shot_path(flat).write_bytes(s.shot_path(dark).read_bytes())
    with pytest.raises(UserError) as exc:
        read_corrections(s)
    assert "flat field is dark" in str(exc.value) and flat.file in str(exc.value)
