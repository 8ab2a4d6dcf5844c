"""``viewer`` end to end: PNGs from the command line, and a clear exit 1 for every bad input."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from core.errors import run_cli
from lut.io import write_lut
from tests.viewer.helpers import measured_like_lut
from app.viewer_cli import main

SMALL = ["--size", "40x32", "--ssaa", "1"]


def write_obj(path, vertices, faces, *, normals=None):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    if normals is not None:
        lines += [f"vn {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in normals]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def sphere_obj(tmp_path):
    from lut.mesh import icosphere

    m = icosphere(20.0, 2)
    return write_obj(tmp_path / "sphere.obj", m.vertices, m.faces)  # no normals: the loader computes them


@pytest.fixture
def lut_file(tmp_path):
    return write_lut(measured_like_lut(width=37, height=8), tmp_path / "lut.exr")


def fails(capsys, argv, *expected):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 1, err
    assert "Traceback" not in err
    first = err.splitlines()[0]
    for text in expected:
        assert text in err, err
    assert len(err.strip().splitlines()) <= 2  # "where: what" and at most one hint line
    return first


def test_help_is_instant_and_imports_nothing_heavy():
    code = ("import sys\nfrom app.viewer_cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('moderngl', 'trimesh', 'OpenEXR', 'PIL', 'glfw', 'numpy') if m in sys.modules]\n"
            "print('HEAVY', heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True).stdout
    assert "HEAVY []" in out
    assert "--lut" in out and "--turntable" in out and "--scale-mm-per-unit" in out


def test_mesh_file_renders_and_caches_curvature(sphere_obj, lut_file, tmp_path, capsys):
    out = tmp_path / "preview.png"
    assert main([str(sphere_obj), "--lut", str(lut_file), "--out", str(out), *SMALL]) == 0
    with Image.open(out) as im:
        assert im.size == (40, 32) and im.mode == "RGB"
        img = np.asarray(im)
    assert img.max() > 100  # something lit
    assert (sphere_obj.parent / "sphere.obj.curvature.npz").is_file()
    assert "wrote" in capsys.readouterr().out


def test_grid_and_turntable(lut_file, tmp_path):
    out = tmp_path / "spin" / "grid.png"
    argv = ["--demo", "torus", "--lut", str(lut_file), "--mode", "grid", "--grid-modes",
            "curvature,lambert,measured-nofalloff,measured,lambert", "--up", "y", "--turntable", "3",
            "--out", str(out), *SMALL]
    assert main(argv) == 0
    frames = sorted((tmp_path / "spin").glob("grid_*.png"))
    assert [f.name for f in frames] == ["grid_000.png", "grid_001.png", "grid_002.png"]
    images = [np.asarray(Image.open(f)) for f in frames]
    assert images[0].shape == (2 * (32 + 22), 3 * 40, 3)  # 5 tiles: 3 + 2, captions under each
    assert not np.array_equal(images[0], images[1])  # the camera turned


def test_scale_defaults_to_the_luts(tmp_path):
    from viewer.preview import View, render_preview

    lut = measured_like_lut(width=19, height=4)
    from dataclasses import replace

    path = write_lut(replace(lut, scene_scale_mm_per_unit=2.0), tmp_path / "lut.exr")
    view = View(width=32, height=32, ssaa=1)
    a, = render_preview("builtin:sphere", out=tmp_path / "a.png", lut_path=path, modes=("curvature",), view=view)
    b, = render_preview("builtin:sphere", out=tmp_path / "b.png", lut_path=path, modes=("curvature",), view=view,
                        scene_scale_mm_per_unit=1.0)
    centre = lambda p: int(np.asarray(Image.open(p))[16, 16, 0])  # noqa: E731
    # sphere r = 20 units: 0.05 /unit is 0.025 /mm at 2 mm per unit, 0.05 /mm at 1 mm per unit; the curvature
    # view shows |kappa| / 0.07 as the displayed gray
    assert abs(centre(a) - 255 * 0.025 / 0.07) <= 2
    assert abs(centre(b) - 255 * 0.05 / 0.07) <= 2


# --------------------------------------------------------------------------- bad input
def test_missing_mesh(tmp_path, capsys):
    fails(capsys, [str(tmp_path / "nope.obj"), "--mode", "lambert", "--out", str(tmp_path / "x.png")],
          "nope.obj", "no such file")
    assert not (tmp_path / "x.png").exists()


def test_empty_mesh(tmp_path, capsys):
    (tmp_path / "empty.stl").write_bytes(b"")
    fails(capsys, [str(tmp_path / "empty.stl"), "--mode", "lambert", "--out", str(tmp_path / "x.png")], "empty")


@pytest.mark.parametrize("name,content", [("words.obj", b"this is not a mesh\n"),
                                          ("noise.ply", bytes(range(256)) * 8),
                                          ("picture.stl", b"\x89PNG\r\n\x1a\n" + b"\0" * 100)])
def test_not_a_mesh(tmp_path, capsys, name, content):
    (tmp_path / name).write_bytes(content)
    fails(capsys, [str(tmp_path / name), "--mode", "lambert", "--out", str(tmp_path / "x.png")], name)
    assert not (tmp_path / "x.png").exists()


def test_nan_vertices(tmp_path, capsys):
    path = write_obj(tmp_path / "nan.obj", [[0, 0, 0], [1, 0, 0], [float("nan"), 1, 0]], [[0, 1, 2]])
    fails(capsys, [str(path), "--mode", "lambert", "--out", str(tmp_path / "x.png")], "nan.obj", "NaN")


def test_huge_mesh_is_refused_before_reading(tmp_path, capsys):
    from viewer.scene import MAX_MESH_FILE_BYTES

    path = tmp_path / "huge.stl"
    with open(path, "wb") as fh:
        fh.truncate(MAX_MESH_FILE_BYTES + 1)  # sparse: no disk used
    fails(capsys, [str(path), "--mode", "lambert", "--out", str(tmp_path / "x.png")], "huge.stl", "limit",
          "decimate")


def test_mesh_without_normals_gets_them(tmp_path):
    from lut.mesh import icosphere
    from viewer.scene import load_scene

    m = icosphere(5.0, 1)
    scene = load_scene(str(write_obj(tmp_path / "bare.obj", m.vertices, m.faces)))
    radial = scene.vertices / np.linalg.norm(scene.vertices, axis=1, keepdims=True)
    assert np.all(np.sum(scene.normals * radial, axis=1) > 0.95)  # outward, unit


def test_unknown_builtin(tmp_path, capsys):
    fails(capsys, ["builtin:blobbi", "--mode", "lambert", "--out", str(tmp_path / "x.png")], "blobby")


@pytest.mark.parametrize("edit,expected", [(lambda m: m.update(format="cdrf-lut/2"), "format"),
                                           (lambda m: m.pop("view_falloff"), "view_falloff"),
                                           (lambda m: m.pop("kappa_max_per_mm"), "kappa_max_per_mm"),
                                           (lambda m: m.update(view_falloff={"model": "cauchy"}), "cauchy"),
                                           (lambda m: m.update(view_falloff={
                                               "model": "fresnel", "eta": 1.4,
                                               "per_channel": {"R": {"eta": 1.4}, "G": {"eta": 1.3}}}),
                                            "view_falloff.per_channel")])
def test_bad_lut_metadata(lut_file, tmp_path, capsys, edit, expected):
    meta_path = lut_file.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    edit(meta)
    meta_path.write_text(json.dumps(meta))
    first = fails(capsys, ["--demo", "sphere", "--lut", str(lut_file), "--out", str(tmp_path / "x.png"), *SMALL],
                  expected)
    assert "lut" in first


def test_measured_mode_without_lut(tmp_path, capsys):
    fails(capsys, ["--demo", "sphere", "--mode", "measured", "--out", str(tmp_path / "x.png")], "--lut")


def test_egl_missing_names_the_debian_packages(tmp_path, capsys):
    from viewer.preview import render_preview

    code = run_cli(lambda: render_preview("builtin:sphere", out=tmp_path / "x.png", modes=("lambert",),
                                          libegl="libEGL-not-installed.so.1"))
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert "EGL" in err and "apt-get install libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri" in err
    assert not (tmp_path / "x.png").exists()


def test_no_display_says_so(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    fails(capsys, ["--demo", "sphere", "--mode", "lambert"], "no display", "--out")


def test_display_without_glfw_says_what_to_install(monkeypatch, capsys):
    import importlib.util

    if importlib.util.find_spec("glfw") is not None:
        pytest.skip("glfw is installed: this would open a window")
    monkeypatch.setenv("DISPLAY", ":404")
    fails(capsys, ["--demo", "sphere", "--mode", "lambert"], "glfw", "--out")


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".glb", ".gltf"])
def test_other_mesh_formats_render(tmp_path, suffix):
    import trimesh

    from lut.mesh import icosphere
    from viewer.preview import View, render_preview

    m = icosphere(10.0, 2)
    path = tmp_path / f"ball{suffix}"
    data = trimesh.Trimesh(m.vertices, m.faces, process=False).export(file_type=suffix[1:])
    if isinstance(data, dict):  # .gltf: the JSON plus its buffers, by file name
        for name, blob in data.items():
            (tmp_path / (path.name if name.endswith(".gltf") else name)).write_bytes(blob)
    else:
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
    out, = render_preview(str(path), out=tmp_path / "x.png", modes=("curvature",), view=View(width=24, height=24,
                                                                                              ssaa=1))
    centre = int(np.asarray(Image.open(out))[12, 12, 0])
    assert abs(centre - 255 * 0.07 / 0.07) <= 2  # kappa 0.1 /mm: clamped white, whatever the format


def test_range_mode_reports_area_outside_the_measured_range(tmp_path, capsys):
    """builtin:sphere is r = 20 mm (kappa 0.05 /mm): inside 0.02..0.0667, so 0 % above and below; at
    0.5 mm per unit it reads 0.1 /mm: 100 % above. A formula LUT (no measured spheres) is refused."""
    from dataclasses import replace

    lut = replace(measured_like_lut(width=37, height=8), measured_kappa_per_mm=(0.02, 0.04, 1 / 15))
    path = write_lut(lut, tmp_path / "lut.exr")
    assert main(["builtin:sphere", "--lut", str(path), "--mode", "range", "--out", str(tmp_path / "a.png"), *SMALL]) == 0
    assert "0.00% of the area above the measured range 0.02..0.06667 /mm" in capsys.readouterr().out
    assert main(["builtin:sphere", "--lut", str(path), "--mode", "range", "--scale-mm-per-unit", "0.5",
                 "--out", str(tmp_path / "b.png"), *SMALL]) == 0
    assert "100.00% of the area above" in capsys.readouterr().out
    img = np.asarray(Image.open(tmp_path / "b.png"))[..., :3].reshape(-1, 3).astype(int)
    lit = img[img.sum(axis=1) > 100]                                    # background: 25, 25, 25
    assert len(lit) > 100 and (lit[:, 0] > lit[:, 2] + 40).all()       # red wherever the sphere is
    formula = write_lut(measured_like_lut(width=37, height=8), tmp_path / "f.exr")
    fails(capsys, ["builtin:sphere", "--lut", str(formula), "--mode", "range", "--out", str(tmp_path / "c.png"),
                   *SMALL], "--mode range", "measured_kappa_per_mm")
