"""The simulated camera with real sensor layouts, end to end: plan -> sim capture (DNG) -> rawpy -> calibrate.

Every CFA tile, per-photosite black levels, masked borders (ActiveArea), a LinearizationTable
(12-bit codes, LibRaw linearises on decode), and the presets ``"sensor": "like-<camera>"`` laid out
as the real files in ../shared/realdata are. Truth: acquire/sim/truth.json; the rows are compared with
the plain (RGGB, 14-bit, one black level) session's, as tests/calibrate/test_conditions.py does.

Tolerances, measured (rows: percentage points of relative RMS against the truth):
- masked borders and a table on the plain layout keep the noise draw: the masked one's photosites are the
  plain one's and its rows within 0.02 point (measured 0.000); the table's photosites are within one
  code step above the plain one's and its rows within 0.05 point (measured 0.040; 0.009 when the limb model's
  lit profile was fixed: the image's own profile reads the sphere's interior, so the table's coarser codes
  move the centres by 0.003-0.011 mm, and the rows with them);
- another CFA tile draws other noise (each photosite sees another colour): at 640 px the rows of one
  seed move by up to 0.4 point with the noise alone (seeds 4-7 of the clean session: 0.59-0.96 %), so
  within 0.5 point (measured BGGR -0.45 / -0.34, GRBG -0.42 / -0.25, GBRG -0.22 / -0.23, the Canon
  preset -0.28 / -0.15, the Blackmagic -0.23 / -0.15); at 2000 px (slow) within 0.15 point
  (measured at most 0.091, BGGR's r25).
"""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import UserError
from acquire.sim.rig import SENSOR_PRESETS, _default_sensor, resolve_sensor
from acquire.sim.truth import load_truth, row_errors
from calibrate.pipeline import calibrate_session
from calibrate.rawio import open_raw
from tests.calibrate.conftest import clean_session
from tests.conftest import REALDATA

REAL = {"like-canon-eos60d": REALDATA / "canon_eos60d_mlvapp_img.dng",
        "like-blackmagic-pocket4k": REALDATA / "blackmagic_pocket4k_12bit.dng"}
LAYOUT = dict(masked_px=[8, 16], linearization="square-law-12bit", black_levels_dn=[512, 516, 508, 514])


def _sensor(**kw):
    return {**_default_sensor(), **kw}


def _session(tmp_path, name, width=640, **sim):
    folder = clean_session(tmp_path / name, width, "wax", (40, 25), seed=4, **sim)
    res = calibrate_session(folder)
    truth = load_truth(folder)
    centres = {s["id"]: np.array(s["centre_mm"]) for s in truth["spheres"]}
    dc = max(float(np.linalg.norm(s.fit.centre_mm - centres[s.spec.id])) for s in res.spheres)
    return folder, res, row_errors(truth, res), dc


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _session(tmp_path_factory.mktemp("plain"), "s")


def _decoded_dn(path):
    """(the decoded photosites, their black levels), per photosite."""
    mos = open_raw(path)
    h, w = mos.mosaic.shape
    return mos.mosaic.astype(np.float64), np.tile(mos.black_dn, (h // 2, w // 2)).astype(np.float64)


def test_masked_border_and_table_keep_the_rows(tmp_path, plain):
    from acquire.sim.render import square_law_12bit

    plain_folder, _, e0, _ = plain
    for name, kw, tol in (("masked", dict(masked_px=[8, 16]), 0.0002),
                          ("table", dict(linearization="square-law-12bit"), 0.0005)):
        folder, res, e, dc = _session(tmp_path, name, sensor=_sensor(**kw))
        assert all(abs(e[k] - e0[k]) < tol for k in e), (name, e, e0)
        assert dc < 0.3 and res.warnings == (), (name, dc, res.warnings)
        # the decode itself: the same noise draw; the table's photosites at most one code step above the plain's
        for shot in (folder / "raw").glob("*.dng"):
            (got, black), (want, black0) = _decoded_dn(shot), _decoded_dn(plain_folder / "raw" / shot.name)
            if name == "masked":
                assert np.array_equal(got - black, want - black0), shot.name
            else:       # a value is stored as the first code at or above it (acquire/sim/dng.py)
                table = square_law_12bit().astype(np.float64)
                i = np.clip(np.searchsorted(table, want), 1, table.size - 1)
                diff = (got - black) - (want - black0)
                ok = (diff >= -0.5) & (diff <= table[i] - table[i - 1] + 0.5)
                assert np.all(ok), (shot.name, diff.min(), diff.max())
    import rawpy
    with rawpy.imread(str(next((tmp_path / "masked" / "raw").glob("r40*.dng")))) as raw:
        assert (raw.sizes.top_margin, raw.sizes.left_margin) == (8, 16)
        assert raw.raw_image_visible.shape == (456, 640)


@pytest.mark.parametrize("cfa", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_every_cfa_with_masked_border_table_and_black_per_site(tmp_path, plain, cfa):
    import rawpy

    _, _, e0, _ = plain
    folder, res, e, dc = _session(tmp_path, cfa, sensor=_sensor(cfa=cfa, **LAYOUT))
    with rawpy.imread(str(next((folder / "raw").glob("r40*.dng")))) as raw:
        # rawpy's raw_pattern is the full frame's, masked border included: the image's corner is 8, 16 in
        desc = raw.color_desc.decode()
        pat = np.roll(raw.raw_pattern, (-8, -16), axis=(0, 1))
        assert "".join(desc[i] for i in pat.ravel()) == cfa
        assert sorted(raw.black_level_per_channel) == sorted(LAYOUT["black_levels_dn"])
    mos = open_raw(next((folder / "raw").glob("r40*.dng")))
    assert mos.mosaic.shape == (456, 640) and mos.black_dn.ravel().tolist() == LAYOUT["black_levels_dn"]
    assert all(abs(e[k] - e0[k]) < 0.005 for k in e), (e, e0)
    assert dc < 0.3 and res.warnings == (), (dc, res.warnings)


@pytest.mark.parametrize("preset", sorted(SENSOR_PRESETS))
def test_presets_look_like_the_real_cameras(tmp_path, plain, preset):
    """A simulated shot read with rawpy as the real file is: its tile, black per channel, white level,
    margins, and where its LinearizationTable clips (open_raw's white level); the rows as the plain one's."""
    import rawpy

    if not REAL[preset].exists():
        pytest.skip("shared/realdata not present")
    _, _, e0, _ = plain
    folder, res, e, dc = _session(tmp_path, preset, sensor=preset)
    shot = next((folder / "raw").glob("r40*.dng"))
    facts = []
    for path in (shot, REAL[preset]):
        with rawpy.imread(str(path)) as raw:
            facts.append((raw.raw_pattern.tolist(), list(raw.black_level_per_channel), raw.white_level,
                          raw.sizes.top_margin, raw.sizes.left_margin, int(np.asarray(raw.tone_curve).max())))
        facts[-1] += (open_raw(path).white_level,)
    assert facts[0] == facts[1], facts
    assert all(abs(e[k] - e0[k]) < 0.005 for k in e), (e, e0)
    assert dc < 0.3 and res.warnings == (), (dc, res.warnings)


@pytest.mark.slow
def test_layouts_at_2000px_within_a_tenth_and_a_half(tmp_path):
    """At 2000 px the noise moves the rows less: every layout within 0.15 point of the plain session
    (measured BGGR -0.03 / -0.09, GRBG -0.03 / -0.06, GBRG +0.01 / -0.02, Canon +0.05 / +0.02,
    Blackmagic +0.02 / +0.02 points)."""
    _, _, e0, _ = _session(tmp_path, "plain", 2000)
    for name, sensor in [*((c, _sensor(cfa=c, **LAYOUT)) for c in ("BGGR", "GRBG", "GBRG")),
                         *((p, p) for p in sorted(SENSOR_PRESETS))]:
        _, res, e, dc = _session(tmp_path, name, 2000, sensor=sensor)
        assert all(abs(e[k] - e0[k]) < 0.0015 for k in e), (name, e, e0)
        assert dc < 0.3 and res.warnings == (), (name, dc, res.warnings)


@pytest.mark.parametrize("sensor, text", [
    ("like-canon-eos6d", "sensor: expected a table of sensor settings or one of like-canon-eos60d"),
    (_sensor(cfa="RGBG"), "sensor.cfa: expected one of RGGB, BGGR, GRBG, GBRG"),
    (_sensor(masked_px=[7, 16]), "sensor.masked_px: expected [top, left]: even whole numbers"),
    (_sensor(linearization="gamma"), "sensor.linearization: expected null, a table or one of log-stops-12bit"),
    (_sensor(linearization=[0, 5, 5, 9]), "sensor.linearization: expected null, a curve's name or a strictly "
                                          "increasing list"),
    (_sensor(black_levels_dn=[512, 512, 512]), "sensor.black_levels_dn: expected null or 4 whole numbers"),
    (_sensor(black_level_dn=20000), "sensor.black_level_dn: expected a whole number 0..16382"),
    (_sensor(white_level_dn=70000), "sensor.white_level_dn: expected a whole number 2..65535"),
    ({**_sensor(), "bits": 12}, "sensor.bits: not a sensor setting"),
], ids=["preset", "cfa", "masked", "curve", "table", "blacks", "black", "white", "unknown"])
def test_sensor_settings_are_checked_in_one_line(sensor, text):
    with pytest.raises(UserError) as e:
        resolve_sensor(sensor, "s/simulation.json")
    assert e.value.where == "s/simulation.json" and text in e.value.what, e.value.what
    assert "\n" not in e.value.what
