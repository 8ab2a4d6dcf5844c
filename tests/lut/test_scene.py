"""Scene-aware export: the kappa range of generated meshes with known curvature, and what is left out."""
from __future__ import annotations

import json

import numpy as np
import pytest

from lut.build import ProfileRow, build_lut
from app.lut_cli import main
from lut.export import export_lut
from lut.io import read_lut
from lut.mesh import icosphere, torus
from lut.writers import write_lut_files
from lut.scene import MeshCurvature, mesh_curvature, scene_kappa_range

THETA = np.arange(0.5, 180.0, 1.0)
PAPER_RADII = (50, 45, 40, 35, 30, 25, 20, 15)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    base = np.maximum(np.cos(np.radians(THETA)), 0.0)
    rows = [ProfileRow(1.0 / r, THETA, (base + (2.0 / r) * np.exp(-((THETA - 100) / 30) ** 2))[:, None],
                       np.full((THETA.size, 1), 1e-3), np.ones(THETA.size, bool), (0.0, 180.0)) for r in PAPER_RADII]
    folder = tmp_path_factory.mktemp("src")
    write_lut_files(build_lut(rows, view_falloff={"model": "none"}), folder)
    return folder / "lut.exr"


def _write_mesh(mesh, path):
    import trimesh

    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(str(path))
    return path


def test_mesh_curvature_is_in_lut_units():
    m = icosphere(0.02, 4)                                  # 20 mm sphere modelled in metres
    c = mesh_curvature(m.vertices, m.faces, scale_mm_per_unit=1000.0, name="sphere")
    np.testing.assert_allclose(c.kappa_per_mm, 0.05, rtol=1e-9)
    assert c.total_area_mm2 == pytest.approx(4 * np.pi * 20.0 ** 2, rel=2e-3)
    assert c.concave_fraction == 0.0


def test_torus_range_covers_its_analytic_curvature():
    t = torus(3.0, 1.0, 192, 96)                            # R = 30 mm, r = 10 mm, in centimetres
    c = mesh_curvature(t.vertices, t.faces, scale_mm_per_unit=10.0, name="torus")
    r = scene_kappa_range([c], lut_kappa_min_per_mm=0.0, lut_kappa_max_per_mm=0.07, measured_max_per_mm=1 / 15)
    # H = (R + 2 r cos v) / (2 r (R + r cos v)): 0.025 (inside) .. 0.0625 /mm (outside)
    assert 0.0245 < r.quantile_per_mm[0] < 0.027 and 0.061 < r.quantile_per_mm[1] < 0.0628
    assert r.kappa_min_per_mm < 0.025 and r.kappa_max_per_mm > 0.0625
    assert r.kappa_max_per_mm <= 0.07 and r.warnings == []
    assert r.below_fraction + r.above_fraction < 0.011


def test_constant_curvature_gets_a_very_small_lut(source, tmp_path, capsys):
    mesh = _write_mesh(icosphere(0.02, 4), tmp_path / "sphere.obj")
    out = tmp_path / "o"
    assert main(["export", str(source), "--out", str(out), "--scene", str(mesh),
                 "--scene-scale-mm-per-unit", "1000"]) == 0
    text = capsys.readouterr()
    lut = read_lut(out / "lut.exr")
    assert lut.kappa_min_per_mm == pytest.approx(0.049, rel=1e-3) and lut.kappa_max_per_mm == pytest.approx(0.051, rel=1e-3)
    assert lut.height <= 2 and lut.width * lut.height <= 0.05 * 181 * 64
    assert lut.scene_scale_mm_per_unit == 1000.0
    assert "left out: kappa 0..0.049 /mm and 0.051..0.07 /mm" in text.out
    assert "sphere.obj" in text.out and "warning" not in text.err
    meta = json.loads((out / "lut.json").read_text())
    assert meta["export"]["scene"]["meshes"] == ["sphere.obj"]                # a file name, not a local path
    # the small LUT reads what the full one reads on the sphere, within half an 8-bit step
    src = read_lut(source)
    theta = np.radians(np.linspace(0, 180, 361))
    from lut.io import sample_lut
    assert np.abs(sample_lut(lut, 0.05, theta) - sample_lut(src, 0.05, theta)).max() <= 0.5 / 255 + 1e-6


def test_curvature_beyond_the_measured_range_is_warned_per_mesh(source, tmp_path, capsys):
    big = _write_mesh(icosphere(40.0, 3), tmp_path / "head.ply")        # kappa 0.025
    ear = _write_mesh(icosphere(4.0, 3), tmp_path / "ear.ply")          # kappa 0.25, far past 1/15
    out = tmp_path / "o"
    assert main(["export", str(source), "--out", str(out), "--scene", str(big), str(ear),
                 "--scene-scale-mm-per-unit", "1"]) == 0
    cap = capsys.readouterr()
    warnings = [line for line in cap.err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "ear.ply: 100.0% of its area" in warnings[0]
    assert "above the measured range (0.06667 /mm; up to 0.25 /mm)" in warnings[0]
    lut = read_lut(out / "lut.exr")
    assert lut.kappa_max_per_mm == pytest.approx(0.07)                  # clipped to the input LUT
    assert lut.kappa_min_per_mm < 0.025


def test_partial_fraction_out_of_range():
    inside = MeshCurvature("a.obj", np.full(90, 0.03), np.ones(90))
    mixed = MeshCurvature("b.obj", np.concatenate([np.full(75, 0.03), np.full(25, 0.1)]), np.ones(100))
    r = scene_kappa_range([inside, mixed], lut_kappa_min_per_mm=0.0, lut_kappa_max_per_mm=0.07,
                          measured_max_per_mm=1 / 15)
    assert r.warnings == ["b.obj: 25.0% of its area has kappa above the measured range (0.06667 /mm; up to 0.1 /mm):"
                          " the LUT is extrapolated there (the most curved sphere's row)"]
    assert r.per_mesh[1]["beyond_measured"] == pytest.approx(0.25)


def test_scene_and_kappa_range_exclude_each_other(source, tmp_path):
    from core.errors import UserError

    mesh = _write_mesh(icosphere(20.0, 2), tmp_path / "s.obj")
    with pytest.raises(UserError, match="not both"):
        export_lut(source, tmp_path / "o", scene=[mesh], scene_scale_mm_per_unit=1.0, kappa_range=(0.0, 0.05))
    with pytest.raises(UserError, match="no such file"):
        export_lut(source, tmp_path / "o", scene=[tmp_path / "missing.obj"], scene_scale_mm_per_unit=1.0)
