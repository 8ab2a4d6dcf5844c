"""Engine units: one mesh in each engine's own unit reads the same LUT rows through each export.

Known truth: a torus modelled in millimetres (tube radius 10 mm, ring 30 mm: mean curvature from
1/20 to 1/13.3 per mm over its surface) is scaled to metres (Unity, Godot), centimetres (Unreal)
and kept in millimetres (raw). Its curvature is computed in each unit with :mod:`lut.curvature`;
each export's row lookup is then evaluated from the constants its own snippet bakes in
(``CDRF_SCALE_MM_PER_UNIT``, ``CDRF_KAPPA_MIN/MAX_PER_MM``, ``CDRF_LUT_HEIGHT``) with the snippet's
formula, and from its lut.json: every engine reads the same row (float row coordinate within 1e-9
of a row, the float rounding of 1000x scaled curvature) and the same values, and that row is the
one of the torus's analytic curvature in mm (within 0.1 row, the estimator's error on this mesh).
"""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from lut.build import ProfileRow, build_lut
from app.lut_cli import main
from lut.curvature import vertex_mean_curvature
from lut.export import export_lut
from lut.io import read_lut, sample_lut
from lut.mesh import torus
from lut.writers import write_lut_files
from lut.shaders import ROW_ORDER_NOTE

THETA = np.arange(0.5, 180.0, 1.0)
MM_PER_UNIT = {"raw": 1.0, "unreal": 10.0, "unity": 1000.0, "godot": 1000.0}


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    base = np.maximum(np.cos(np.radians(THETA)), 0.0)
    rows = [ProfileRow(1.0 / r, THETA, (base + (2.0 / r) * np.exp(-((THETA - 100) / 30) ** 2))[:, None],
                       np.full((THETA.size, 1), 1e-3), np.ones(THETA.size, bool), (0.0, 180.0))
            for r in (50, 40, 30, 20, 15)]
    folder = tmp_path_factory.mktemp("src")
    write_lut_files(build_lut(rows, view_falloff={"model": "none"}), folder)
    return folder / "lut.exr"


def _constants(snippet: str) -> dict:
    """The ``const float NAME = VALUE;`` lines of a GLSL or HLSL snippet."""
    return {m.group(1): float(m.group(2))
            for m in re.finditer(r"const float (CDRF_\w+) = ([-+0-9.eE]+);", snippet)}


def _snippet_row(snippet: str, kappa_per_unit: np.ndarray) -> np.ndarray:
    """The row coordinate (texel units, centre of row j at j) the snippet's cdrf_lut_uv reads."""
    c = _constants(snippet)
    kappa_per_mm = np.abs(kappa_per_unit) / c["CDRF_SCALE_MM_PER_UNIT"]            # cdrf_kappa_per_mm
    v = (kappa_per_mm - c["CDRF_KAPPA_MIN_PER_MM"]) / (c["CDRF_KAPPA_MAX_PER_MM"] - c["CDRF_KAPPA_MIN_PER_MM"])
    h = c["CDRF_LUT_HEIGHT"]
    v = np.clip(v, 0.5 / h, 1.0 - 0.5 / h)
    return v * h - 0.5


def test_each_engine_reads_the_same_rows_from_its_own_unit(source, tmp_path):
    mm = torus(30.0, 10.0, 64, 32)
    rows, readings = {}, {}
    for preset, mm_per_unit in MM_PER_UNIT.items():
        vertices = mm.vertices / mm_per_unit                              # the mesh as that engine holds it
        kappa_per_unit = vertex_mean_curvature(vertices, mm.faces)        # 1/engine unit
        out = tmp_path / preset
        res = export_lut(source, out, preset=preset, size=(91, 32), u_axis="ndotl")   # no scale given
        meta = json.loads((out / "lut.json").read_text())
        assert meta["scene_scale_mm_per_unit"] == mm_per_unit
        glsl, hlsl = (out / "lut.glsl").read_text(), (out / "lut.hlsl").read_text()
        assert "return abs(kappa_per_unit) / CDRF_SCALE_MM_PER_UNIT;" in glsl and hlsl.count("/ CDRF_SCALE_MM_PER_UNIT") == 1
        r_glsl, r_hlsl = _snippet_row(glsl, kappa_per_unit), _snippet_row(hlsl, kappa_per_unit)
        np.testing.assert_array_equal(r_glsl, r_hlsl)
        # lut.json's own description of the lookup gives the same row
        k_mm = np.abs(kappa_per_unit) / meta["scene_scale_mm_per_unit"]
        v = (k_mm - meta["kappa_min_per_mm"]) / (meta["kappa_max_per_mm"] - meta["kappa_min_per_mm"])
        np.testing.assert_allclose(np.clip(v * meta["height"] - 0.5, 0, meta["height"] - 1), r_glsl, atol=1e-9)
        rows[preset] = r_glsl
        readings[preset] = sample_lut(res.lut, k_mm[:, None], np.radians(THETA)[None, ::10])
    for preset in MM_PER_UNIT:
        np.testing.assert_allclose(rows[preset], rows["raw"], rtol=0, atol=1e-9, err_msg=preset)
        np.testing.assert_allclose(readings[preset], readings["raw"], rtol=0, atol=1e-6, err_msg=preset)
    # and the row is the one of the torus's analytic mean curvature (1/mm), within the estimator's error
    lut = read_lut(tmp_path / "raw" / "lut.exr")
    outer = np.hypot(mm.vertices[:, 0], mm.vertices[:, 1]) - 30.0                # R cos(v) term, mm
    cos_v = outer / 10.0
    h_true = (30.0 + 2 * 10.0 * cos_v) / (2 * 10.0 * (30.0 + 10.0 * cos_v))
    row_true = (h_true - lut.kappa_min_per_mm) / (lut.kappa_max_per_mm - lut.kappa_min_per_mm) * lut.height - 0.5
    # the curvature estimator's error on a 64 x 32 torus is 0.3 % of kappa: 0.08 of a row of this 32-row LUT
    assert np.abs(rows["raw"] - row_true).max() < 0.1


def test_an_explicit_scale_overrides_the_preset(source, tmp_path):
    res = export_lut(source, tmp_path / "o", preset="unity", scene_scale_mm_per_unit=10.0, size=(31, 8))
    assert res.lut.scene_scale_mm_per_unit == 10.0
    assert _constants((tmp_path / "o" / "lut.hlsl").read_text())["CDRF_SCALE_MM_PER_UNIT"] == 10.0
    notes = (tmp_path / "o" / "IMPORT.md").read_text()
    assert "a unit of 10 mm (set by --scene-scale-mm-per-unit; Unity (URP / HDRP)'s own is 1000 mm)" in notes


def test_unity_header_says_what_its_code_does(source, tmp_path):
    export_lut(source, tmp_path / "u", preset="unity", size=(31, 8))
    export_lut(source, tmp_path / "r", preset="raw", size=(31, 8))
    unity = (tmp_path / "u" / "lut.hlsl").read_text()
    raw = (tmp_path / "r" / "lut.hlsl").read_text()
    assert ROW_ORDER_NOTE in raw and ROW_ORDER_NOTE not in unity
    header = unity.split("\n\n")[0]
    assert "without a vertical flip" not in header and "flips v where it samples (cdrf_unity_uv)" in header
    assert "1 unit = 1000 mm, m (Unity unit)" in header and "1 unit = 1 mm, mm" in raw.split("\n\n")[0]
    assert "cdrf_unity_uv(cdrf_lut_uv(" in unity


def test_scene_in_engine_units_reports_area_outside_the_measured_range(source, tmp_path, capsys):
    """A 20 mm sphere (inside 1/50..1/15 per mm), a 5 mm one (above) and a 100 mm one (below), in metres.

    Areas: 4 pi r^2 each, so above = 25 / (400 + 25 + 10000), below = 10000 / 10425 of the total.
    """
    import trimesh

    from lut.mesh import icosphere

    meshes = []
    for r_mm, name in ((20.0, "mid.obj"), (5.0, "ear.obj"), (100.0, "wall.obj")):
        m = icosphere(r_mm / 1000.0, 3)
        trimesh.Trimesh(m.vertices, m.faces, process=False).export(str(tmp_path / name))
        meshes.append(str(tmp_path / name))
    out = tmp_path / "o"
    assert main(["export", str(source), "--out", str(out), "--preset", "unity", "--scene", *meshes]) == 0
    cap = capsys.readouterr()
    meta = json.loads((out / "lut.json").read_text())["export"]["scene"]
    assert meta["scene_scale_mm_per_unit"] == 1000.0
    total = 400.0 + 25.0 + 10000.0
    # vertex areas of an icosphere sum to its polyhedral area: 1.2 % under 4 pi r^2 at 3 subdivisions, for all
    assert meta["area_above_measured_fraction"] == pytest.approx(25.0 / total, rel=1e-3)
    assert meta["area_below_measured_fraction"] == pytest.approx(10000.0 / total, rel=1e-3)
    per = {m["name"]: m for m in meta["per_mesh"]}
    assert per["ear.obj"]["above_measured_fraction"] == 1.0 and per["wall.obj"]["below_measured_fraction"] == 1.0
    assert per["mid.obj"]["above_measured_fraction"] == 0.0 == per["mid.obj"]["below_measured_fraction"]
    assert f"{25.0 / total:.2%} of the scene's area lies above it (held at the last measured row)" in cap.out
    assert f"{10000.0 / total:.2%} below it" in cap.out


def test_raw_scene_without_a_scale_is_refused(source, tmp_path, capsys):
    from lut.mesh import icosphere
    import trimesh

    m = icosphere(20.0, 2)
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(str(tmp_path / "s.obj"))
    rc = main(["export", str(source), "--out", str(tmp_path / "o"), "--scene", str(tmp_path / "s.obj")])
    err = capsys.readouterr().err
    assert rc == 1 and "--scene-scale-mm-per-unit with --preset raw" in err and "Traceback" not in err


def _bilinear_u(values, u):
    """Rows of ``values`` (H, W, C) read at u (texel centres, clamp to edge): an independent numpy reading."""
    w = values.shape[1]
    x = np.clip(np.asarray(u) * w - 0.5, 0.0, w - 1.0)
    i0 = np.floor(x).astype(int)
    i1 = np.minimum(i0 + 1, w - 1)
    f = (x - i0)[None, :, None]
    return values[:, i0] * (1 - f) + values[:, i1] * f


def test_ndotl_precision_is_measured_and_printed(source, tmp_path, capsys):
    """An engine preset stores u = 0.5 N.L + 0.5. Read the exported table along that axis and the input along
    theta (same rows: same kappa range and height) at theta every 0.1 deg: the largest difference is the
    figure the export prints and writes into IMPORT.md."""
    out = tmp_path / "u"
    assert main(["export", str(source), "--out", str(out), "--preset", "unity"]) == 0
    cap = capsys.readouterr()
    src, exp = read_lut(source), read_lut(out / "lut.exr")
    assert exp.u_axis == "ndotl" and exp.height == src.height and src.u_axis == "theta"
    theta = np.radians(np.linspace(0.0, 180.0, 1801))
    a = _bilinear_u(exp.values.astype(np.float64), 0.5 * np.cos(theta) + 0.5)
    b = _bilinear_u(src.values.astype(np.float64), theta / np.pi)
    err = np.abs(a - b).max(axis=(0, 2))
    steps = err.max() * 255
    where = np.cos(theta[err.argmax()])
    text = f"the N.L axis loses up to {steps:.2f} 8-bit steps against the theta-axis input (at N.L = {where:.3f}"
    assert text in cap.err or text in cap.out
    assert text in (out / "IMPORT.md").read_text()
    assert steps > 0.1 and where > 0.9                  # the loss is real, and it sits near N.L = 1
