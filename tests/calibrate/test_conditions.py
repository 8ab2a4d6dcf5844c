"""A real rig's conditions, simulated: each calibrates within tolerance or is refused for the right reason.

Tolerances (issue 15): geometry within 0.3 mm of the truth, each profile row within 1 point
(percentage point of relative RMS against the truth) of the same sphere photographed clean.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.optics import PinholeCamera
from acquire.sim.render import defocus, disc_kernel, motion_kernel
from acquire.sim.truth import load_truth, row_errors
from calibrate.pipeline import calibrate_session
from calibrate.silhouette import SilhouetteError, fit_sphere_silhouette
from tests.calibrate.conftest import clean_session


def _centre_errors_mm(folder, res):
    truth = {s["id"]: np.array(s["centre_mm"]) for s in load_truth(folder)["spheres"]}
    return {s.spec.id: float(np.linalg.norm(s.fit.centre_mm - truth[s.spec.id])) for s in res.spheres}


def test_disc_kernel_is_a_thin_lens_edge_of_its_width():
    k = disc_kernel(10.0)
    assert k.sum() == pytest.approx(1.0)
    img = np.zeros((40, 60, 3))
    img[:, 30:] = 1.0                       # the step between pixels 29 and 30
    row = defocus(img, 10.0)[20, :, 0]
    assert row[24] < 1e-9 and row[35] > 1 - 1e-9            # 0 -> 1 over the disc's 10 px
    assert row[29] == pytest.approx(1 - row[30], abs=1e-9)  # symmetric about the edge
    assert defocus(img, 0.0) is img                          # off: untouched


@pytest.mark.slow
def test_soft_edges_12px_at_24mp_calibrate_like_sharp(tmp_path, sharp_24mp):
    """The issue's refusal ("only 6 usable edge points ... too dark or too small") at 24 MP with
    soft edges. Measured with 12 px: centre 0.066 mm, row 0.51 % (sharp: 0.024 mm, 0.39 %);
    4 / 8 / 16 px: 0.008 / 0.011 / 0.17 mm, 0.40 / 0.43 / 0.68 %."""
    sharp_folder, sharp = sharp_24mp
    folder = clean_session(tmp_path / "soft", 6000, "wax", (25,), darks=0, defocus_px=12.0)
    res = calibrate_session(folder)
    assert max(_centre_errors_mm(folder, res).values()) < 0.3
    soft_err = row_errors(load_truth(folder), res)["r25"]
    sharp_err = row_errors(load_truth(sharp_folder), sharp)["r25"]
    assert soft_err < sharp_err + 0.01, (soft_err, sharp_err)
    assert res.warnings == (), res.warnings


def _outline_errors_px(folder, res):
    """sphere id -> (centre, semi-major axis) error of the fitted outline against the truth's, px."""
    truth = {s["id"]: s["ellipse"] for s in load_truth(folder)["spheres"]}
    return {s.spec.id: (float(np.hypot(*np.subtract(s.fit.ellipse_centre_px, truth[s.spec.id]["centre_px"]))),
                        abs(s.fit.ellipse_axes_px[0] - truth[s.spec.id]["axes_px"][0])) for s in res.spheres}


def test_soft_edges_at_640px(tmp_path):
    """4 px of defocus on a 640 px frame (37 px at 24 MP, beyond what the issue asks: a twentieth of
    the 25 mm sphere's 74 px radius). The outline's centre holds to 0.3 px and its radius to 0.2 px
    (measured 0.24, 0.15 px on the 25 mm sphere; the limb model's lit profile is not the wax's, and a
    4 px blur reaches into it), which at 640 px is 0.66 mm in depth (the sharp session: 0.28 mm), so
    it is held in pixels here; the rows within 1 point of the sharp session's."""
    sharp = clean_session(tmp_path / "sharp", 640, "wax", (40, 25))
    soft = clean_session(tmp_path / "soft", 640, "wax", (40, 25), defocus_px=4.0)
    r_sharp, r_soft = calibrate_session(sharp), calibrate_session(soft)
    e_sharp, e_soft = row_errors(load_truth(sharp), r_sharp), row_errors(load_truth(soft), r_soft)
    for sid, (dc, da) in _outline_errors_px(soft, r_soft).items():
        assert dc < 0.3 and da < 0.2, (sid, dc, da)
        assert e_soft[sid] < e_sharp[sid] + 0.01, (sid, e_soft, e_sharp)


def _disc_image(r_px, amplitude, blur_px=0.0, seed=0):
    """A uniform disc (area-sampled) on a 400x300 frame with unit Gaussian noise."""
    y, x = np.mgrid[0:300, 0:400]
    offs = (np.arange(4) + 0.5) / 4 - 0.5
    img = sum(((x + ox - 200) ** 2 + (y + oy - 150) ** 2 < r_px ** 2).astype(np.float64) for oy in offs for ox in offs)
    img = img / 16 * amplitude
    if blur_px:
        img = defocus(np.repeat(img[..., None], 3, axis=2), blur_px)[..., 0]
    return (img + np.random.default_rng(seed).normal(0.0, 1.0, img.shape)).astype(np.float32)


CAM = PinholeCamera.from_sensor(width_px=400, height_px=300, sensor_width_mm=23.4, focal_length_mm=34.0)


def test_refusals_name_the_cause():
    # a 48 px disc: its width read as 4 times its spread, to within 10 % (measured 45 px)
    with pytest.raises(SilhouetteError, match=r"edge is (4[4-9]|5[0-3]) px wide \(limit 36 px\): focus the lens") as e:
        fit_sphere_silhouette(_disc_image(80, 400, blur_px=48), CAM, 20.0, limb_eta=None)
    assert e.value.reason == "soft-edges"
    with pytest.raises(SilhouetteError, match="too dark: its edge rises .* lengthen the exposure"):
        fit_sphere_silhouette(_disc_image(60, 10), CAM, 20.0, limb_eta=None)
    # a 10 px soft edge is fitted (centre to 0.01 px, radius to 0.1 px)
    fit = fit_sphere_silhouette(_disc_image(60, 400, blur_px=10), CAM, 20.0, limb_eta=None)
    assert np.allclose(fit.ellipse_centre_px, (200, 150), atol=0.01)
    assert fit.ellipse_axes_px[0] == pytest.approx(60, abs=0.1)


@pytest.fixture(scope="module")
def clean_640(tmp_path_factory):
    folder = clean_session(tmp_path_factory.mktemp("clean640") / "s", 640, "wax", (40, 25), seed=4)
    res = calibrate_session(folder)
    return folder, res


def _calibrated(tmp_path, **condition):
    folder = clean_session(tmp_path / "s", 640, "wax", (40, 25), seed=4, **condition)
    return folder, calibrate_session(folder)


def test_vignetting_within_tolerance(tmp_path, clean_640):
    """30 % of the light lost in the corners (falling as r^2): measured centres 0.13, 0.17 mm, rows
    0.39, 0.48 % (clean 0.96, 0.89 %: the darkening across a sphere happens to help on this session)."""
    folder, res = _calibrated(tmp_path, vignetting=0.3)
    assert max(_centre_errors_mm(folder, res).values()) < 0.3
    e, e0 = row_errors(load_truth(folder), res), row_errors(load_truth(clean_640[0]), clean_640[1])
    assert all(e[k] < e0[k] + 0.01 for k in e), (e, e0)
    assert res.warnings == (), res.warnings


def test_hot_pixels_left_out(tmp_path, clean_640):
    """300 photosites stuck at white (0.1 % of the frame; the dark frame has them too): left out like
    clipped ones, but not counted as over-exposure (before: "0.5 % of sphere pixels clipped in every
    exposure"); measured centres 0.10, 0.21 mm, rows 0.98, 0.76 % (clean 0.96, 0.89 %)."""
    folder, res = _calibrated(tmp_path, hot_pixels=300)
    assert res.warnings == (), res.warnings
    c, c0 = _centre_errors_mm(folder, res), _centre_errors_mm(*clean_640)
    assert all(c[k] < c0[k] + 0.3 for k in c), (c, c0)
    e, e0 = row_errors(load_truth(folder), res), row_errors(load_truth(clean_640[0]), clean_640[1])
    assert all(e[k] < e0[k] + 0.01 for k in e), (e, e0)


def test_grey_background_within_tolerance_and_named(tmp_path, clean_640):
    """A grey cloth behind the spheres at 1.5 % of their peak: the limb model gets the same background
    (before, it assumed black and the centres came out 0.48, 1.09 mm off; then 0.20, 0.24 mm; now, with the
    sphere's own limb profile, the background's ratio read at the same points in image and model and the
    edge points near the background's level dropped, 0.07, 0.09 mm), the rows hold (0.83, 0.71 %), and the
    warning names the background (it cannot be told from stray light, which would add to the sphere's own
    signal) and says what to do."""
    folder, res = _calibrated(tmp_path, background_level=0.002)
    c, c0 = _centre_errors_mm(folder, res), _centre_errors_mm(*clean_640)
    assert all(c[k] < 0.3 for k in c), (c, c0)
    assert any("background at" in w and "grey cloth" in w and "black out" in w for w in res.warnings), res.warnings
    e, e0 = row_errors(load_truth(folder), res), row_errors(load_truth(clean_640[0]), clean_640[1])
    assert all(e[k] < e0[k] + 0.01 for k in e), (e, e0)


def test_support_cup_hidden_arc_left_out(tmp_path):
    """A dark cup in front of the bottom 15 % of each outline (2000 px): its rim is not taken for the
    edge (the hidden arc's ends are found and left out of the fit), the hidden lit pixels are left
    out with a warning. Measured: centres 0.061, 0.092 mm, rows 0.36, 0.44 % (the clean session:
    0.014, 0.032 mm, 0.37, 0.48 %); before the rim was left out, 0.47, 0.73 mm at 640 px."""
    folder = clean_session(tmp_path / "s", 2000, "wax", (40, 25), seed=4, support_cover=0.15)
    res = calibrate_session(folder)
    assert max(_centre_errors_mm(folder, res).values()) < 0.3
    assert max(row_errors(load_truth(folder), res).values()) < 0.0048 + 0.01    # the clean worst + 1 point
    assert sum("of the lit side is at background level" in w and "left out" in w for w in res.warnings) == 2


def _sensor(**kw):
    from dataclasses import asdict

    from acquire.sim.render import Sensor
    return asdict(Sensor(**kw))


@pytest.mark.parametrize("layout", [
    dict(cfa="BGGR"),
    dict(cfa="GRBG", black_levels_dn=(256, 260, 252, 258)),
    dict(cfa="GBRG", black_level_dn=128, black_levels_dn=(128, 131, 126, 129), white_level_dn=4095,
         dn_per_radiance_s=60000.0, gain_e_per_dn=6.0, read_noise_dn=0.5),       # 12 bit
], ids=["BGGR-14bit", "GRBG-14bit-black-per-site", "GBRG-12bit-black-per-site"])
def test_sensor_layouts_give_the_same_profiles(tmp_path, clean_640, layout):
    """Each CFA tile, per-photosite black levels (as the real files in ../shared/realdata carry four),
    12 and 14 bit, read back through rawpy: the same spheres calibrate to rows within 0.5 point of the
    RGGB session's (the noise differs: BGGR measured -0.45, -0.33 points) and centres within 0.3 mm.
    Not simulated: masked borders and a linearization table (LibRaw applies the table itself)."""
    import rawpy

    folder = clean_session(tmp_path / "s", 640, "wax", (40, 25), seed=4, sensor=_sensor(**layout))
    with rawpy.imread(str(next((folder / "raw").glob("r40*.dng")))) as raw:
        desc = raw.color_desc.decode()
        assert "".join(desc[i] for i in raw.raw_pattern.ravel()) == layout["cfa"]
        assert raw.white_level == layout.get("white_level_dn", 16383)
        if "black_levels_dn" in layout:
            assert sorted(raw.black_level_per_channel) == sorted(layout["black_levels_dn"])
    res = calibrate_session(folder)
    assert max(_centre_errors_mm(folder, res).values()) < 0.3
    e, e0 = row_errors(load_truth(folder), res), row_errors(load_truth(clean_640[0]), clean_640[1])
    assert all(abs(e[k] - e0[k]) < 0.005 for k in e), (e, e0)
    assert res.warnings == (), res.warnings


def test_off_axis_sphere_calibrates_and_warns_only_when_the_lens_bends_it(tmp_path):
    """Spheres 12 and 16 deg off the axis (2000 px): perspective is modelled, so the centres hold
    (measured 0.038, 0.098 mm; rows 1.05, 0.61 %), and the outline matches the perspective ellipse
    (0.04 +- 0.03, 0.02 +- 0.03 px of second harmonic). The same spheres through an unmodelled barrel lens (k1 = -0.15, the session told
    none): the outline departs from the perspective ellipse beyond its error, and that is said."""
    from dataclasses import replace

    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    centres = {"r40": [-62.0, -33.0, 320.0], "r25": [82.0, 50.0, 330.0]}
    folder = clean_session(tmp_path / "s", 2000, "wax", (40, 25), seed=4, centres_mm=centres)
    res = calibrate_session(folder)
    assert max(_centre_errors_mm(folder, res).values()) < 0.3
    assert max(row_errors(load_truth(folder), res).values()) < 0.0049 + 0.01       # clean worst + 1 point
    # the 16 deg sphere is past the fixed 15 deg limit (kept: another issue's test asks for it), but
    # the warning says no distortion is seen
    assert len(res.warnings) == 1 and "r25" in res.warnings[0] and "no distortion seen" in res.warnings[0], \
        res.warnings

    bent = tmp_path / "bent"
    s = plan_session(bent, radii_mm=(40, 25), darks=1)
    write_session(replace(s, camera=replace(s.camera, distortion=(-0.15, 0.02, 0.0, 0.0, 0.0))))
    s = read_session(bent)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=2000, seed=4, centres_mm=centres)), s).status == "complete"
    write_session(replace(s, camera=replace(s.camera, distortion=None)))
    w = calibrate_session(bent).warnings
    assert any("off the optical axis" in x and "departs from the perspective ellipse" in x and "distortion" in x
               for x in w), w


@pytest.mark.parametrize("cfa", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_masked_borders_and_black_per_site_decode_to_the_image(tmp_path, cfa):
    """A DNG with 8 masked rows and 16 masked columns (ActiveArea), four black levels and a 12-bit
    white level, read through rawpy: calibrate's decoder returns the image alone, its CFA tile and
    each photosite's black (the real files in ../shared/realdata carry four black levels too)."""
    from acquire.sim.dng import write_dng
    from calibrate.rawio import open_raw

    rng = np.random.default_rng(0)
    m = rng.integers(300, 4000, (40, 60)).astype(np.uint16)
    blacks = (256, 258, 254, 260)
    p = write_dng(tmp_path / "m.dng", m, black_level=blacks, white_level=4095, cfa=cfa, masked_px=(8, 16))
    mos = open_raw(p)
    assert np.array_equal(mos.mosaic, m)
    assert "".join("RGB"[c] for c in mos.pattern.ravel()) == cfa
    assert mos.black_dn.ravel().tolist() == list(blacks) and mos.white_level == 4095
    frame = mos.frame()
    assert np.allclose(frame.signal_dn, m - np.tile(np.array(blacks).reshape(2, 2), (20, 30)))
    with pytest.raises(ValueError, match="even margins"):
        write_dng(tmp_path / "odd.dng", m, black_level=256, white_level=4095, masked_px=(7, 3))


def test_linearization_table_is_applied_on_decode(tmp_path):
    """A companded DNG (12-bit codes through a square-law LinearizationTable to 14-bit linear values):
    calibrate's decoder sees the linear values (LibRaw applies the table), to within one code's step."""
    from acquire.sim.dng import write_dng
    from calibrate.rawio import open_raw

    # the square law's distinct values (its first codes repeat 0, 1, ...): strictly increasing
    table = np.unique(np.rint((np.arange(4096) / 4095.0) ** 2 * 16383).astype(np.uint16))
    rng = np.random.default_rng(1)
    linear = rng.integers(600, 16000, (40, 60)).astype(np.uint16)
    p = write_dng(tmp_path / "c.dng", linear, black_level=512, white_level=16383, linearization=table)
    got = open_raw(p).mosaic.astype(np.int64)
    step = np.diff(table.astype(np.int64))[np.minimum(np.searchsorted(table, linear), table.size - 2)]
    assert np.all(got >= linear) and np.all(got - linear <= step)


def test_motion_kernel_is_a_segment_of_its_length():
    """The line kernel conserves light, is centred, and spreads along its direction as a uniform
    segment does (variance L^2 / 12, plus the bilinear splat's under a pixel: measured 9.35 for 9)."""
    k = motion_kernel(12.0, 30.0)
    ys, xs = np.mgrid[0:k.shape[0], 0:k.shape[1]] - k.shape[0] // 2
    a = np.radians(30.0)
    along = xs * np.cos(a) + ys * np.sin(a)
    across = -xs * np.sin(a) + ys * np.cos(a)
    assert abs(k.sum() - 1.0) < 1e-12 and abs((k * xs).sum()) < 1e-9 and abs((k * ys).sum()) < 1e-9
    assert abs((k * along ** 2).sum() - 144.0 / 12.0) < 0.5
    assert (k * across ** 2).sum() < 0.2


@pytest.mark.parametrize("condition", [
    # measured: centres 0.007 / 0.092 mm, rows +0.11 / +0.01 points (at 24 MP, 12 px: 0.061 mm, -0.01 point)
    {"motion_px": 4.0, "motion_angle_deg": 30.0},
    # 60 specks over the frame, about 8 on the 40 mm sphere: centres 0.068 / 0.069 mm, rows +0.05 / +0.07 points
    {"dust_spots": 60},
], ids=["motion-blur", "dust"])
def test_motion_blur_and_dust_at_2000px(sharp_2000, tmp_path, condition):
    """Motion blur of 4 px at 2000 px (12 px at 24 MP), 30 deg from the rows (the edges soft on part
    of the outline only), and dust on the sensor (soft dark specks, the same in every shot): geometry
    within 0.3 mm and rows within 1 point of the sharp session, no warning."""
    sharp, r_sharp = sharp_2000
    moved = clean_session(tmp_path / "moved", 2000, "wax", (40, 25), **condition)
    r_moved = calibrate_session(moved)
    e_sharp, e_moved = row_errors(load_truth(sharp), r_sharp), row_errors(load_truth(moved), r_moved)
    truth = load_truth(moved)
    for s in r_moved.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        assert np.linalg.norm(np.asarray(s.fit.centre_mm) - np.asarray(t["centre_mm"])) < 0.3, s.spec.id
        assert e_moved[s.spec.id] < e_sharp[s.spec.id] + 0.01, (s.spec.id, e_moved, e_sharp)
    assert not r_moved.warnings


@pytest.fixture(scope="module")
def sharp_2000(tmp_path_factory):
    folder = clean_session(tmp_path_factory.mktemp("sharp2000") / "s", 2000, "wax", (40, 25))
    return folder, calibrate_session(folder)
