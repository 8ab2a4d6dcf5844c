"""``lut export``: every written file read back by a second reader, the resampling, the shaders compiled.

The second reader is OpenCV, which decodes EXR only when OPENCV_IO_ENABLE_OPENEXR is set before it
first loads: it runs in its own interpreter (one subprocess for all files of a test).
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lut.build import ProfileRow, build_lut
from app.lut_cli import main
from lut.export import export_lut, resample_lut
from lut.writers import unity_hlsl
from lut.io import read_lut, sample_lut, validate_lut_metadata
from lut.writers import write_lut_files
from lut.shaders import hlsl_snippet, shade_reference

THETA = np.arange(0.5, 180.0, 1.0)
FALLOFF = {"model": "fresnel", "eta": 1.44}

_OPENCV_READER = textwrap.dedent("""
    import sys
    import numpy as np
    import cv2   # OPENCV_IO_ENABLE_OPENEXR is set in this process's environment
    out, paths = sys.argv[1], sys.argv[2:]
    arrays = {}
    for i, p in enumerate(paths):
        img = cv2.imread(p, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SystemExit(f"cv2.imread could not read {p}")
        arrays[f"img{i}"] = img[:, :, ::-1] if img.ndim == 3 else img     # BGR -> RGB
    np.savez(out, **arrays)
""")


def opencv_read(tmp_path, paths):
    out = tmp_path / "opencv.npz"
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1")
    proc = subprocess.run([sys.executable, "-c", _OPENCV_READER, str(out), *map(str, paths)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    with np.load(out) as arrays:
        return [arrays[f"img{i}"] for i in range(len(paths))]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A measured-like LUT with its sigma and mask, as ``calibrate`` / ``lut build`` write them."""
    base = np.maximum(np.cos(np.radians(THETA)), 0.0)
    rows = []
    for r in (50, 45, 40, 35, 30, 25, 20, 15):
        glow = (1.5 / r) * np.exp(-((THETA - 100.0) / 30.0) ** 2)
        v = (base + glow)[:, None] * np.array([1.0, 0.9, 0.7]) * (1 - 0.002 * (50 - r))
        rows.append(ProfileRow(1.0 / r, THETA, v, 0.01 * v + 1e-4, (THETA > 20) & (THETA < 160), (20.0, 160.0)))
    built = build_lut(rows, gray=False, view_falloff=FALLOFF, source={"session": "test-wax"})
    folder = tmp_path_factory.mktemp("src")
    write_lut_files(built, folder)
    return folder / "lut.exr"


def test_every_file_read_back_by_a_second_reader(source, tmp_path):
    out = tmp_path / "out"
    res = export_lut(source, out, png16=True, csv=True, preset="raw")
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["IMPORT.md", "lut.csv", "lut.exr", "lut.glsl", "lut.hlsl", "lut.json", "lut.png",
                            "lut_fit.json", "lut_mask.png", "lut_sigma.exr", "lut_sigma.json", "FORMATS.md",
                            "METHOD.md", "manifest.json"])
    lut = read_lut(out / "lut.exr")
    src = read_lut(source)
    np.testing.assert_array_equal(lut.values, src.values)                 # same grid: copied exactly
    sigma = read_lut(out / "lut_sigma.exr")
    exr, sig, png, mask = opencv_read(tmp_path, [out / "lut.exr", out / "lut_sigma.exr", out / "lut.png",
                                                 out / "lut_mask.png"])
    np.testing.assert_array_equal(exr, lut.values)
    np.testing.assert_array_equal(sig, sigma.values)
    np.testing.assert_array_equal(sig, read_lut(source.with_name("lut_sigma.exr")).values)
    scale = json.loads((out / "lut.json").read_text())["companions"]["png16"]["full_scale"]
    assert png.dtype == np.uint16 and png.shape == lut.values.shape
    np.testing.assert_allclose(png / 65535.0 * scale, lut.values, atol=0.5 * scale / 65535 + 1e-7)
    src_mask = opencv_read(tmp_path, [source.with_name("lut_mask.png")])[0]
    np.testing.assert_array_equal(mask, src_mask)
    assert set(np.unique(mask)) <= {0, 64, 128, 255}
    with open(out / "lut.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == lut.width * lut.height
    vals = np.array([[float(r[c]) for c in "RGB"] for r in table]).reshape(lut.values.shape)
    np.testing.assert_allclose(vals, lut.values, rtol=1e-7, atol=0)
    row = table[lut.width * 3 + 5]
    assert float(row["kappa_per_mm"]) == pytest.approx(lut.kappa_centres_per_mm()[3])
    assert float(row["theta_deg"]) == pytest.approx(np.degrees(lut.theta_centres_rad()[5]))
    meta = json.loads((out / "lut.json").read_text())
    assert validate_lut_metadata(meta, out / "lut.json") == [f"{out / 'lut.json'}: unknown key '{k}' kept"
                                                              for k in meta if k in ("interpolation",
                                                                                     "channels_meaning",
                                                                                     "companions", "export")]
    assert json.loads((out / "lut_fit.json").read_text())["format"] == "cdrf-lut-fit/1"
    assert not list(out.glob(".*part*"))
    assert res.analytic is not None and res.burley is None
    assert meta["export"]["from"] == "lut.exr" and meta["source"]["exported_from"] == "lut.exr"


def _png_chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """(type, data) of every chunk, each CRC checked: a reader written here, independent of the writer."""
    import zlib

    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, out = 8, []
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        assert int.from_bytes(data[pos + 8 + n:pos + 12 + n], "big") == zlib.crc32(kind + body) & 0xFFFFFFFF, kind
        out.append((kind, body))
        pos += 12 + n
    return out


def test_png16_is_tagged_linear(source, tmp_path):
    """gAMA 1.0 read back by Pillow (a second PNG reader), cICP (1, 8, 0, 1) before IDAT, no sRGB or iCCP;
    libpng (through OpenCV, in the reader test above) still decodes every pixel."""
    from PIL import Image

    export_lut(source, tmp_path / "o", png16=True, size=(31, 8))
    path = tmp_path / "o" / "lut.png"
    with Image.open(path) as im:
        assert im.info["gamma"] == pytest.approx(1.0)
        assert "srgb" not in im.info and "icc_profile" not in im.info
    chunks = _png_chunks(path.read_bytes())
    kinds = [k for k, _ in chunks]
    assert kinds[0] == b"IHDR" and b"sRGB" not in kinds and b"iCCP" not in kinds
    assert dict(chunks)[b"cICP"] == bytes([1, 8, 0, 1]) and kinds.index(b"cICP") < kinds.index(b"IDAT")
    assert int.from_bytes(dict(chunks)[b"gAMA"], "big") == 100000
    png = opencv_read(tmp_path, [path])[0]
    assert png.dtype == np.uint16 and png.shape == (8, 31, 3)


def test_half_and_ndotl_and_kappa_range_resample_through_the_shader_lookup(source, tmp_path):
    out = tmp_path / "out"
    export_lut(source, out, half=True, u_axis="ndotl", kappa_range=(0.02, 0.05), size=(64, 24))
    lut = read_lut(out / "lut.exr")
    assert (lut.width, lut.height, lut.u_axis) == (64, 24, "ndotl")
    assert (lut.kappa_min_per_mm, lut.kappa_max_per_mm) == (0.02, 0.05)
    src = read_lut(source)
    want = sample_lut(src, lut.kappa_centres_per_mm()[:, None], lut.theta_centres_rad()[None, :])
    np.testing.assert_array_equal(lut.values, want.astype(np.float32).astype(np.float16).astype(np.float32))
    exr = opencv_read(tmp_path, [out / "lut.exr"])[0]
    assert exr.dtype == np.float32                         # OpenCV widens HALF to float32
    np.testing.assert_array_equal(exr, lut.values)
    assert json.loads((out / "lut.json").read_text())["pixel_type"] == "half"
    # the ndotl axis: column i holds N.L = -1 + 2 (i + 0.5) / W
    np.testing.assert_allclose(np.cos(lut.theta_centres_rad()), -1 + 2 * (np.arange(64) + 0.5) / 64, atol=1e-12)


def test_max_error_export_keeps_its_promise(source, tmp_path):
    limit = 0.01
    res = export_lut(source, tmp_path / "o", max_error=limit, u_axis="ndotl")
    small = read_lut(tmp_path / "o" / "lut.exr")
    src = read_lut(source)
    fine = resample_lut(src, u_axis="ndotl", width=724, height=280)
    got = sample_lut(small, fine.kappa_centres_per_mm()[:, None], fine.theta_centres_rad()[None, :])
    assert np.abs(got - fine.values).max() <= limit + 1e-6
    assert res.size_choice.width * res.size_choice.height < 724 * 280 / 4
    same = export_lut(source, tmp_path / "s", max_error=1e-4)       # same axes: the input itself is exact,
    assert same.lut.width * same.lut.height <= src.width * src.height  # so never more texels than it


SIDE = 32
VERTEX = """
#version 330
in vec2 in_pixel;
in vec3 in_n;
in vec3 in_l;
in vec3 in_v;
in float in_kappa;
uniform vec2 size;
flat out vec3 n; flat out vec3 l; flat out vec3 v; flat out float kappa;
void main() {
    n = in_n; l = in_l; v = in_v; kappa = in_kappa;
    gl_Position = vec4((in_pixel + 0.5) / size * 2.0 - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
}
"""
FRAGMENT = """
uniform sampler2D lut;
uniform int which;
flat in vec3 n; flat in vec3 l; flat in vec3 v; flat in float kappa;
out vec4 colour;
void main() {
    colour = which == 0 ? vec4(cdrf_shade(lut, n, l, v, kappa), 1.0)
           : (which == 1 ? vec4(cdrf_fit_rgb(dot(n, l), kappa / CDRF_SCALE_MM_PER_UNIT), 1.0)
                         : vec4(cdrf_fit_shade(n, l, v, kappa), 1.0));
}
"""


def test_exported_glsl_compiles_and_matches_the_python_sampler(source, tmp_path):
    import moderngl

    res = export_lut(source, tmp_path / "o", preset="godot")       # N.L axis, 1000 mm per unit (metres)
    lut = read_lut(tmp_path / "o" / "lut.exr")
    assert lut.u_axis == "ndotl" and lut.scene_scale_mm_per_unit == 1000.0
    glsl = (tmp_path / "o" / "lut.glsl").read_text()
    rng = np.random.default_rng(11)
    count = SIDE * SIDE
    theta = rng.uniform(0, np.pi, count)
    phi = rng.uniform(0, np.radians(85), count)
    n = np.tile([0.0, 0.0, 1.0], (count, 1))
    l = np.stack([np.sin(theta), np.zeros(count), np.cos(theta)], -1)
    v = np.stack([np.zeros(count), np.sin(phi), np.cos(phi)], -1)
    kappa = rng.uniform(0.0, 0.075, count) * lut.scene_scale_mm_per_unit
    ctx = moderngl.create_standalone_context(backend="egl")
    try:
        prog = ctx.program(vertex_shader=VERTEX, fragment_shader="#version 330\n" + glsl + FRAGMENT)
        tex = ctx.texture((lut.width, lut.height), 3, np.ascontiguousarray(lut.values).tobytes(), dtype="f4")
        tex.filter = (ctx.LINEAR, ctx.LINEAR)
        tex.repeat_x = tex.repeat_y = False
        idx = np.arange(count)
        pix = np.stack([idx % SIDE, idx // SIDE], -1)
        data = np.concatenate([pix, n, l, v, kappa[:, None]], axis=1).astype(np.float32)
        vbo = ctx.buffer(data.tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "2f 3f 3f 3f 1f", "in_pixel", "in_n", "in_l", "in_v", "in_kappa")],
                               skip_errors=True)
        fbo = ctx.framebuffer(color_attachments=[ctx.texture((SIDE, SIDE), 4, dtype="f4")])
        fbo.use()
        tex.use(0)
        prog["lut"].value = 0
        prog["size"].value = (SIDE, SIDE)
        outs = []
        for which in (0, 1, 2):
            fbo.clear(-1.0, -1.0, -1.0, -1.0)
            prog["which"].value = which
            vao.render(mode=ctx.POINTS, vertices=count)
            outs.append(np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(-1, 4)[:, :3])
    finally:
        ctx.release()
    cpu = shade_reference(lut, n, l, v, kappa)
    assert np.abs(outs[0] - cpu).max() < 2e-4
    fit = res.analytic(np.cos(theta), kappa / lut.scene_scale_mm_per_unit)
    assert np.abs(outs[1] - fit).max() < 1e-4
    # cdrf_fit_shade: the fit called like cdrf_shade (1/scene unit, the unit applied once), times V
    from lut.shaders import view_falloff_reference
    falloff = view_falloff_reference(lut.view_falloff, np.cos(phi))
    assert np.abs(outs[2] - fit * falloff[:, None]).max() < 1e-4


def test_unity_hlsl_flips_v_where_it_samples(source, tmp_path):
    export_lut(source, tmp_path / "u", preset="unity")
    text = (tmp_path / "u" / "lut.hlsl").read_text()
    assert "cdrf_unity_uv(cdrf_lut_uv(kappa_per_mm, cos_theta))" in text
    assert "return float2(uv.x, 1.0 - uv.y);" in text
    # Unity puts image row r (from the top) at v = 1 - (r + 0.5) / H: reading at 1 - v is the file's row v
    h = 7
    rows = np.arange(h)
    v_unity = 1.0 - (rows + 0.5) / h
    v_file = (rows + 0.5) / h
    np.testing.assert_allclose(1.0 - v_unity, v_file)
    with pytest.raises(ValueError, match="texture read changed"):
        unity_hlsl(hlsl_snippet(read_lut(source)).replace("SampleLevel", "Sample"))


@pytest.mark.parametrize("preset, words", [
    ("unreal", ("HDR (RGBA16F, no sRGB)", "sRGB: **off**", "NoMipmaps", "Clamp", "u = 0.5 * N.L + 0.5")),
    ("unity", ("sRGB (Color Texture): **off**", "Generate Mip Maps: **off**", "Wrap Mode: **Clamp**", "RGBA Half",
               "Scattering Distance d", "Multiplier", "World Scale", "Fit error against the LUT")),
    ("godot", ("VRAM Uncompressed", "Mipmaps > Generate: **off**", "repeat_disable", "filter_linear")),
    ("raw", ("linear (not sRGB)", "clamp to edge", "theta = acos(N.L)")),
])
def test_presets_write_their_import_settings(source, tmp_path, preset, words, capsys):
    out = tmp_path / preset
    assert main(["export", str(source), "--out", str(out), "--preset", preset]) == 0
    text = (out / "IMPORT.md").read_text()
    for w in words:
        assert w in text, w
    assert "Analytic fit" in text and "max error" in text
    lut = read_lut(out / "lut.exr")
    assert lut.u_axis == ("theta" if preset == "raw" else "ndotl")
    printed = capsys.readouterr().out
    assert "analytic fit" in printed and (("HDRP Burley fit" in printed) == (preset == "unity"))


def test_export_bad_input(source, tmp_path, capsys):
    def fails(argv, *expected):
        rc = main([str(a) for a in argv])
        err = capsys.readouterr().err
        assert rc == 1 and "Traceback" not in err, err
        for e in expected:
            assert e in err.splitlines()[0], err
    fails(["export", tmp_path / "none.exr", "--out", tmp_path / "o"], "none.exr", "no such LUT file")
    fails(["export", source, "--out", tmp_path / "o", "--kappa-range", "0.05", "0.02"], "--kappa-range", "A < B")
    fails(["export", source, "--out", tmp_path / "o", "--scene", tmp_path / "x.obj"], "--scene",
          "--scene-scale-mm-per-unit")
    fails(["export", source, "--out", tmp_path / "o", "--max-error", "1e-7", "--half"], "--max-error", "float16")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "lut.exr").write_bytes(source.read_bytes())
    meta = json.loads(source.with_suffix(".json").read_text())
    meta["format"] = "cdrf-lut/2"
    (bad / "lut.json").write_text(json.dumps(meta))
    fails(["export", bad / "lut.exr", "--out", tmp_path / "o"], "lut.json", "key 'format'", "cdrf-lut/1")
    assert not (tmp_path / "o").exists()


def test_per_channel_falloff_is_exported_and_described(source, tmp_path):
    import shutil
    from dataclasses import replace

    from lut.io import write_lut

    per = {**FALLOFF, "per_channel": {"R": {"eta": 1.46}, "G": {"eta": 1.4}, "B": {"eta": 1.3}}}
    src = tmp_path / "src"
    shutil.copytree(source.parent, src)
    write_lut(replace(read_lut(source), view_falloff=per), src / "lut.exr")
    for preset in ("raw", "unity"):
        export_lut(src / "lut.exr", tmp_path / preset, preset=preset)
        hlsl = (tmp_path / preset / "lut.hlsl").read_text()
        assert "float3 cdrf_view_falloff(float3 n" in hlsl and "vec3" not in hlsl
        md = (tmp_path / preset / "IMPORT.md").read_text()
        assert "View falloff: fresnel per channel, R: eta = 1.46; G: eta = 1.4; B: eta = 1.3: one V per channel" in md
        assert "channel-averaged fit, eta = 1.44" in md
        assert read_lut(tmp_path / preset / "lut.exr").view_falloff == per
    assert "vec3 cdrf_view_falloff(vec3 n" in (tmp_path / "raw" / "lut.glsl").read_text()


def test_reexport_removes_only_the_previous_exports_stale_files(source, tmp_path, capsys):
    """181x64 with PNG and CSV copies, then 91x32 without them into the same folder: lut.png and lut.csv
    (listed by the first manifest) are gone, a file of the user's is kept, and the new manifest lists
    exactly what is there, each size and sha256 right."""
    import hashlib

    out = tmp_path / "game"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    outside = tmp_path / "outside.txt"
    outside.write_text("not the export's")
    assert main(["export", str(source), "--out", str(out), "--size", "181x64", "--png16", "--csv"]) == 0
    first = json.loads((out / "manifest.json").read_text())
    assert {"lut.png", "lut.csv"} <= {f["name"] for f in first["files"]}
    # a manifest edited to name the user's file through a path, or a folder, is not followed
    first["files"] += [{"name": "../outside.txt", "bytes": 0, "sha256": ""}, {"name": "sub", "bytes": 0, "sha256": ""}]
    (out / "sub").mkdir()
    (out / "manifest.json").write_text(json.dumps(first))
    capsys.readouterr()
    assert main(["export", str(source), "--out", str(out), "--size", "91x32"]) == 0
    printed = capsys.readouterr().out
    assert f"removed (listed by the previous export's manifest, not written by this one): {out / 'lut.png'}" in printed
    names = {p.name for p in out.iterdir()}
    assert "lut.png" not in names and "lut.csv" not in names
    assert (out / "notes.txt").read_text() == "mine" and outside.read_text() == "not the export's" and (out / "sub").is_dir()
    assert read_lut(out / "lut.exr").width == 91
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "cdrf-export/1" and manifest["preset"] == "raw"
    listed = {f["name"]: f for f in manifest["files"]}
    assert set(listed) == names - {"notes.txt", "sub", "manifest.json"}
    for name, f in listed.items():
        data = (out / name).read_bytes()
        assert f["bytes"] == len(data) and f["sha256"] == hashlib.sha256(data).hexdigest(), name
    # a folder exported before manifests existed: its leftovers are named, not deleted
    assert main(["export", str(source), "--out", str(out), "--size", "91x32", "--png16"]) == 0
    (out / "manifest.json").unlink()
    capsys.readouterr()
    assert main(["export", str(source), "--out", str(out), "--size", "91x32"]) == 0
    err = capsys.readouterr().err
    assert (out / "lut.png").is_file() and "lut.png left as they are: no manifest.json says an export wrote them" in err


def test_export_carries_its_spec_and_every_link_resolves(source, tmp_path):
    """IMPORT.md links to its copy of docs/FORMATS.md, which lies in the folder, byte for byte;
    every relative link of the folder's .md files resolves inside it."""
    from pathlib import Path

    from tests.test_docs import heading_slugs, relative_links

    out = tmp_path / "o"
    export_lut(source, out, preset="unity", size=(31, 8))
    docs = Path(__file__).resolve().parents[2] / "docs"
    assert (out / "FORMATS.md").read_text() == (docs / "FORMATS.md").read_text()
    assert "[FORMATS.md](FORMATS.md)" in (out / "IMPORT.md").read_text()
    for md in out.glob("*.md"):
        for target in relative_links(md.read_text()):
            name, _, fragment = target.partition("#")
            assert (out / name).is_file(), (md.name, target)
            assert not fragment or fragment in heading_slugs((out / name).read_text()), (md.name, target)
