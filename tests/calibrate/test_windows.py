"""Large frames are worked on in a window about each sphere, in threads, optionally strided:
none of it may change what is measured beyond the stated amounts, and memory must not grow with
the number of shots."""
from __future__ import annotations

import gc
import tracemalloc

import numpy as np
import pytest

import calibrate.pipeline as pipeline
from calibrate.pipeline import CalibrationOptions, auto_stride, calibrate_session
from calibrate.silhouette import SilhouetteError, fit_sphere_silhouette
from tests.conftest import load_truth, make_sim_session, row_errors


def _centre_errors(result, truth):
    return {s.spec.id: float(np.linalg.norm(s.fit.centre_mm - np.array(t["centre_mm"])))
            for s, t in zip(result.spheres, truth["spheres"])}


def test_windowed_shots_give_the_whole_frame_result(hires_session, monkeypatch):
    truth = load_truth(hires_session)
    whole = calibrate_session(hires_session, CalibrationOptions(workers=1))
    monkeypatch.setattr(pipeline, "WINDOW_ABOVE_PX", 0)          # 1280 px frames are windowed too
    win = calibrate_session(hires_session, CalibrationOptions(workers=1))
    assert all(s.fit.edge_points_px.min() > 0 for s in win.spheres)    # reported in whole-frame pixels
    # measured: the centres 0.001-0.004 mm apart (the window's border gives a slightly different
    # background level and noise), each 0.04-0.11 mm from the truth; rows 0.51-0.79 % off either way
    for a, b in zip(whole.spheres, win.spheres):
        assert np.linalg.norm(a.fit.centre_mm - b.fit.centre_mm) < 0.01
        assert abs(a.fit.ellipse_centre_px[0] - b.fit.ellipse_centre_px[0]) < 0.01
    assert max(_centre_errors(win, truth).values()) < 0.2
    ea, eb = row_errors(truth, whole), row_errors(truth, win)
    assert max(eb.values()) < 0.02
    assert all(abs(ea[k] - eb[k]) < 0.001 for k in ea)


def test_a_window_that_cuts_the_sphere_falls_back_to_the_whole_frame(hires_session, monkeypatch):
    whole = calibrate_session(hires_session, CalibrationOptions(workers=1))

    def tight(mos):                      # the top-left quarter: no sphere is wholly inside it
        rows, cols = mos.shape
        return 0, rows // 2 // 2 * 2, 0, cols // 2 // 2 * 2
    monkeypatch.setattr(pipeline, "_sphere_window", tight)
    res = calibrate_session(hires_session, CalibrationOptions(workers=1))
    for a, b in zip(whole.spheres, res.spheres):
        assert np.array_equal(a.fit.centre_mm, b.fit.centre_mm)
        assert np.array_equal(a.profile.corrected, b.profile.corrected)


def test_fit_on_a_window_rejects_an_outline_at_its_inner_side(hires_session):
    from calibrate.frames import camera_for, linear_frame, read_corrections
    from calibrate.rawio import full_green, open_frame
    from acquire.session import read_session

    s = read_session(hires_session)
    shot = next(x for x in s.shots if x.kind == "light")
    mos, _ = open_frame(s.shot_path(shot))
    frame = linear_frame(s, shot, mos, read_corrections(s))
    cam = camera_for(s, frame)
    spec = s.sphere(shot.sphere)
    fit = fit_sphere_silhouette(full_green(frame), cam, spec.radius_mm)
    (ex, ey), a = fit.ellipse_centre_px, fit.ellipse_axes_px[0]
    # a window ending 5 px inside the outline's right side
    x1 = int(ex + a - 5) // 2 * 2
    y0, x0 = max(int(ey - a - 40), 0) // 2 * 2, max(int(ex - a - 40), 0) // 2 * 2
    y1 = min(int(ey + a + 40), frame.shape[0]) // 2 * 2
    win = frame.crop(y0, y1, x0, x1)
    with pytest.raises(SilhouetteError) as e:
        fit_sphere_silhouette(full_green(win), cam, spec.radius_mm, origin_px=(x0, y0), frame_shape=frame.shape)
    assert e.value.reason == "window-edge"
    # a window with room all round gives the whole frame's fit
    y1, x1 = min(int(ey + a + 40), frame.shape[0]) // 2 * 2, min(int(ex + a + 40), frame.shape[1]) // 2 * 2
    win = frame.crop(y0, y1, x0, x1)
    fw = fit_sphere_silhouette(full_green(win), cam, spec.radius_mm, origin_px=(x0, y0), frame_shape=frame.shape)
    # measured 0.002 mm (the border statistics come from the window)
    assert np.linalg.norm(fw.centre_mm - fit.centre_mm) < 0.01


def test_threads_do_not_change_the_result(sample_session):
    one = calibrate_session(sample_session, CalibrationOptions(workers=1))
    two = calibrate_session(sample_session, CalibrationOptions(workers=2))
    assert [s.spec.id for s in one.spheres] == [s.spec.id for s in two.spheres]
    for a, b in zip(one.spheres, two.spheres):
        assert np.array_equal(a.fit.centre_mm, b.fit.centre_mm)
        assert np.array_equal(a.profile.corrected, b.profile.corrected, equal_nan=True)
    assert one.falloff.params == two.falloff.params and one.warnings == two.warnings


def test_memory_follows_the_sphere_not_the_frames(tmp_path, monkeypatch):
    """Shots are decoded one at a time and only a window about the sphere is kept: a bracket of 6
    shots needs little more than one of 2, far less than holding whole frames would."""
    monkeypatch.setattr(pipeline, "WINDOW_ABOVE_PX", 0)
    folders = {n: make_sim_session(tmp_path / f"b{n}", radii=(40,), width_px=1280, seed=3,
                                   exposures=tuple(0.05 * 2 ** i for i in range(n))) for n in (2, 6)}
    calibrate_session(folders[2], CalibrationOptions(workers=1))    # imports and caches out of the way
    peaks = {}
    for n, folder in folders.items():
        gc.collect()                 # garbage of earlier work must not be freed inside the measurement
        tracemalloc.start()
        try:
            calibrate_session(folder, CalibrationOptions(workers=1))
            peaks[n] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    # what is held per shot is a window about the sphere, not the frame (a 40 mm sphere at 1280 px:
    # measured 662x664 photosites, 0.38 of the frame)
    from acquire.session import read_session
    s = read_session(folders[6])
    held = pipeline._group_frames(s, [x for x in s.shots if x.kind == "light"], CalibrationOptions(), [],
                                  lambda msg: None)
    assert len(held) == 6
    for _, _, mos in held:
        assert mos.frame_shape == (914, 1280) and mos.mosaic.size < 0.45 * 914 * 1280, mos.shape
    frame_bytes = 1280 * 914 * 6             # one whole frame linearised: float32 signal, channel, mask
    # measured: 29.1 MB with 2 shots, 38.2 MB with 6: 2.3 MB a shot (the window's mosaic and quads),
    # a third of a whole frame
    assert (peaks[6] - peaks[2]) / 4 < 0.5 * frame_bytes, peaks


def test_pixel_stride_trades_pixels_for_time_within_tolerance(hires_session):
    truth = load_truth(hires_session)
    full = calibrate_session(hires_session, CalibrationOptions(pixel_stride=1))
    half = calibrate_session(hires_session, CalibrationOptions(pixel_stride=2))
    for a, b in zip(full.spheres, half.spheres):
        assert b.pixel_stride == 2 and a.pixel_stride == 1
        assert b.pixels_used == pytest.approx(a.pixels_used / 4, rel=0.05)
    # measured: rows 0.51-0.79 % off with every quad, 0.82-1.03 % with a quarter of them (at 1280 px
    # the spheres are small; the end-to-end tolerance is 2 %)
    assert max(row_errors(truth, half).values()) < 0.02
    assert max(_centre_errors(half, truth).values()) < 0.2       # the silhouette fit is not strided


def test_auto_stride():
    assert auto_stride((0, 99, 0, 99)) == 1                 # 10k quads: every one
    assert auto_stride((0, 547, 0, 547)) == 1               # 300k
    assert auto_stride((0, 999, 0, 999)) == 2               # 1 M: a quarter
    assert auto_stride((0, 1372, 0, 1372)) == 3             # a 50 mm sphere at 24 MP: 1.9 M


@pytest.mark.parametrize("flag, value, expected", [
    ("--workers", "-1", "expected an integer 0..64"),
    ("--pixel-stride", "17", "expected an integer 0..16"),
    ("--pixel-stride", "two", "expected an integer"),
])
def test_cli_rejects_bad_speed_settings(sample_session, capsys, flag, value, expected):
    from app.calibrate_cli import main
    with pytest.raises(SystemExit) as e:
        main([str(sample_session), flag, value])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert flag in err and expected in err


def test_rgb_rows_with_r_and_b_at_the_quad_centre(sample_calibration, sample_session):
    """--channels rgb on the sample session: with R and B resampled at the quad centre their rows are
    as close to the truth as G's (measured R 0.44-0.83 %, G 0.27-0.73 %, B 0.55-0.93 %; taken at their
    photosites, half a pixel off, R was 1.44-1.75 % and B 1.04-1.55 %)."""
    truth = load_truth(sample_session)
    res = calibrate_session(sample_session, CalibrationOptions(channels="rgb", view_model="fresnel"))
    for ch in "RGB":
        errs = row_errors(truth, res, channel=ch)
        assert max(errs.values()) < 0.01, (ch, errs)
