"""lut/io.py: real EXR files through OpenEXR and a second reader (OpenCV), and bad inputs.

OpenCV only decodes EXR when OPENCV_IO_ENABLE_OPENEXR is set before it first loads, so the
second reader runs in its own interpreter (one subprocess for all files).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import OpenEXR
import pytest

from core.errors import UserError
from lut.io import FORMAT, REQUIRED_KEYS, Lut, read_lut, write_lut

CASES = [("theta", False), ("theta", True), ("ndotl", False), ("ndotl", True)]


def _example(u_axis: str) -> Lut:
    rng = np.random.default_rng(7)
    values = rng.uniform(0.0, 2.0, (6, 11, 3)).astype(np.float32)
    values[0, 0] = 1.0
    values[5, 10] = [1e-5, 3.0, 1000.0]
    kw = dict(theta_min_deg=10.0, theta_max_deg=170.0) if u_axis == "theta" else {}
    return Lut(values=values, u_axis=u_axis, kappa_min_per_mm=0.0, kappa_max_per_mm=0.08,
               view_falloff={"model": "gaussian", "c_deg": 93.32, "a": 0.0},
               measured_kappa_per_mm=(0.02, 0.04, 0.0667), scene_scale_mm_per_unit=0.1,
               source={"session": "paraffin-test"}, extra={"notes": "kept as is"}, **kw)


def _stored(lut: Lut, half: bool) -> np.ndarray:
    return lut.values.astype(np.float16).astype(np.float32) if half else lut.values


def _write(tmp_path, u_axis="theta", half=False, name="lut.exr"):
    lut = _example(u_axis)
    return lut, write_lut(lut, tmp_path / name, half=half)


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("u_axis, half", CASES)
def test_round_trip_read_lut(tmp_path, u_axis, half):
    lut, path = _write(tmp_path, u_axis, half)
    back = read_lut(path)
    np.testing.assert_array_equal(back.values, _stored(lut, half))
    for key in ("u_axis", "kappa_min_per_mm", "kappa_max_per_mm", "view_falloff", "measured_kappa_per_mm",
                "scene_scale_mm_per_unit", "source", "extra"):
        assert getattr(back, key) == getattr(lut, key), key
    if u_axis == "theta":
        assert (back.theta_min_deg, back.theta_max_deg) == (10.0, 170.0)
    np.testing.assert_allclose(back.theta_centres_rad(), lut.theta_centres_rad(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("u_axis, half", CASES)
def test_round_trip_openexr_bindings(tmp_path, u_axis, half):
    lut, path = _write(tmp_path, u_axis, half)
    with OpenEXR.File(str(path)) as f:
        header = dict(f.header())   # the bindings empty their header dict on close
        pixels = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    assert header["cdrf.format"] == FORMAT and header["cdrf.u_axis"] == u_axis
    assert header["cdrf.v_axis"] == "kappa" and header["cdrf.row0"] == "kappa_min"
    assert header["cdrf.sampling"] == "texel-centres"
    assert header["cdrf.kappa_max_per_mm"] == pytest.approx(0.08)
    assert header["type"] == OpenEXR.scanlineimage
    rgb = pixels["RGB"] if "RGB" in pixels else np.stack([pixels[c] for c in "RGB"], axis=-1)
    assert rgb.dtype == (np.float16 if half else np.float32)
    np.testing.assert_array_equal(rgb.astype(np.float32), _stored(lut, half))
    meta = json.loads((tmp_path / "lut.json").read_text())
    assert json.loads(header["cdrf.json"]) == meta


def test_lut_json_follows_formats(tmp_path):
    _write(tmp_path, "theta")
    meta = json.loads((tmp_path / "lut.json").read_text())
    assert set(REQUIRED_KEYS) <= set(meta)
    assert meta["format"] == "cdrf-lut/1" and meta["channels"] == ["R", "G", "B"]
    assert (meta["width"], meta["height"]) == (11, 6)
    assert (meta["theta_min_deg"], meta["theta_max_deg"]) == (10.0, 170.0)
    assert meta["sampling"] == "texel-centres" and meta["row0"] == "kappa_min"
    assert meta["measured_kappa_per_mm"] == [0.02, 0.04, 0.0667]
    assert meta["source"]["session"] == "paraffin-test" and "software" in meta["source"]
    assert meta["pixel_type"] == "float"
    _write(tmp_path, "ndotl", name="n.exr")
    assert "theta_min_deg" not in json.loads((tmp_path / "n.json").read_text())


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
        arrays[f"img{i}"] = img[:, :, ::-1]          # BGR -> RGB
    np.savez(out, **arrays)
""")


def test_second_reader_opencv(tmp_path):
    paths, expected = [], []
    for k, (u_axis, half) in enumerate(CASES):
        lut, path = _write(tmp_path, u_axis, half, name=f"lut{k}.exr")
        paths.append(str(path))
        expected.append(_stored(lut, half))
    out = tmp_path / "opencv.npz"
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1")
    proc = subprocess.run([sys.executable, "-c", _OPENCV_READER, str(out), *paths], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    with np.load(out) as arrays:
        for k, exp in enumerate(expected):
            img = arrays[f"img{k}"]
            assert img.dtype == np.float32 and img.shape == exp.shape
            np.testing.assert_array_equal(img, exp)   # row 0 is the top of the image for both readers


def test_metadata_from_exr_header_alone(tmp_path):
    lut, path = _write(tmp_path, "theta")
    (tmp_path / "lut.json").unlink()
    back = read_lut(path)
    np.testing.assert_array_equal(back.values, lut.values)
    assert back.measured_kappa_per_mm == lut.measured_kappa_per_mm and back.view_falloff == lut.view_falloff


def test_write_is_atomic_and_replaces(tmp_path):
    _write(tmp_path, "theta")
    lut2 = Lut(values=np.full((2, 3, 3), 0.5))
    write_lut(lut2, tmp_path / "lut.exr")
    assert read_lut(tmp_path / "lut.exr").values.shape == (2, 3, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lut.exr", "lut.json"]


def test_half_range_edge_is_written(tmp_path):
    back = read_lut(write_lut(Lut(values=np.full((2, 2, 3), 65504.0)), tmp_path / "edge.exr", half=True))
    assert np.all(back.values == 65504.0)


# --------------------------------------------------------------------------- bad inputs
def _edit_json(tmp_path, change):
    _write(tmp_path, "theta")
    jp = tmp_path / "lut.json"
    meta = json.loads(jp.read_text())
    change(meta)
    jp.write_text(json.dumps(meta))
    return tmp_path / "lut.exr", jp


def _raises(path, *fragments):
    with pytest.raises(UserError) as info:
        read_lut(path)
    message = info.value.message()
    for fragment in fragments:
        assert fragment in message, message
    assert "Traceback" not in message
    return info.value


def test_wrong_format_tag(tmp_path):
    exr, jp = _edit_json(tmp_path, lambda m: m.update(format="cdrf-lut/2"))
    err = _raises(exr, "key 'format'", 'expected "cdrf-lut/1"', "'cdrf-lut/2'")
    assert err.where == str(jp) and err.hint


@pytest.mark.parametrize("key", [k for k in REQUIRED_KEYS if k != "format"] + ["theta_min_deg", "theta_max_deg"])
def test_missing_key(tmp_path, key):
    exr, jp = _edit_json(tmp_path, lambda m: m.pop(key))
    err = _raises(exr, f"key '{key}'", "missing")
    assert err.where == str(jp)


def test_missing_format_key(tmp_path):
    exr, _ = _edit_json(tmp_path, lambda m: m.pop("format"))
    _raises(exr, "key 'format'", "got None")


@pytest.mark.parametrize("change, fragments", [
    (lambda m: m.update(u_axis="phi"), ("key 'u_axis'", "'phi'")),
    (lambda m: m.update(v_axis="radius"), ("key 'v_axis'", "'radius'")),
    (lambda m: m.update(sampling="corners"), ("key 'sampling'", "texel-centres")),
    (lambda m: m.update(kappa_max_per_mm=-1.0), ("key 'kappa_max_per_mm'",)),
    (lambda m: m.update(kappa_min_per_mm="0"), ("key 'kappa_min_per_mm'", "finite number")),
])
def test_bad_values(tmp_path, change, fragments):
    exr, _ = _edit_json(tmp_path, change)
    _raises(exr, *fragments)


@pytest.mark.parametrize("key, value", [("width", 12), ("height", 999)])
def test_size_mismatch(tmp_path, key, value):
    exr, jp = _edit_json(tmp_path, lambda m: m.update({key: value}))
    err = _raises(exr, "key 'width'/'height'", "but the image is 11x6")
    assert err.where == str(jp)


@pytest.mark.parametrize("damage", ["junk", "truncated", "empty", "magic-only"])
def test_corrupt_exr(tmp_path, damage):
    _, exr = _write(tmp_path, "theta")
    data = exr.read_bytes()
    exr.write_bytes({"junk": b"not an exr file " * 20, "truncated": data[: len(data) // 2], "empty": b"",
                     "magic-only": data[:8]}[damage])
    err = _raises(exr, "not a readable OpenEXR file")
    assert err.where == str(exr)


def test_missing_file(tmp_path):
    _raises(tmp_path / "nope.exr", "no such LUT file")


@pytest.mark.parametrize("text, fragment", [("{\"format\": ", "malformed JSON"), ("[1, 2]", "expected a JSON object")])
def test_malformed_json(tmp_path, text, fragment):
    _write(tmp_path, "theta")
    (tmp_path / "lut.json").write_text(text)
    _raises(tmp_path / "lut.exr", fragment)


def _raw_exr(path, channels: dict, meta: dict | None):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if meta is not None:
        header["cdrf.json"] = meta if isinstance(meta, str) else json.dumps(meta)
    OpenEXR.File(header, {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}).write(str(path))


def test_missing_channel(tmp_path):
    lut = _example("theta")
    v = lut.values
    _raw_exr(tmp_path / "rg.exr", {"R": v[..., 0], "G": v[..., 1]}, lut.metadata())
    _raises(tmp_path / "rg.exr", "missing channel(s) B")


def test_nan_texels(tmp_path):
    lut = _example("theta")
    v = lut.values.copy()
    v[2, 3, 1] = np.nan
    _raw_exr(tmp_path / "nan.exr", {c: v[..., k] for k, c in enumerate("RGB")}, lut.metadata())
    _raises(tmp_path / "nan.exr", "NaN or Inf texels")


def test_no_metadata_anywhere(tmp_path):
    v = _example("theta").values
    _raw_exr(tmp_path / "bare.exr", {c: v[..., k] for k, c in enumerate("RGB")}, None)
    _raises(tmp_path / "bare.exr", "no cdrf metadata")


# --------------------------------------------------------------------------- gaps found in review, now fixed
def test_rgba_exr_from_another_tool(tmp_path):
    lut = _example("theta")
    v = lut.values
    _raw_exr(tmp_path / "rgba.exr", {"R": v[..., 0], "G": v[..., 1], "B": v[..., 2], "A": np.ones(v.shape[:2])},
             lut.metadata())
    try:
        back = read_lut(tmp_path / "rgba.exr")
    except UserError as exc:
        raise AssertionError(exc.message()) from None
    np.testing.assert_array_equal(back.values, v)


def test_malformed_header_json(tmp_path):
    v = _example("theta").values
    _raw_exr(tmp_path / "h.exr", {c: v[..., k] for k, c in enumerate("RGB")}, "{not json")
    _raises(tmp_path / "h.exr", "cdrf.json")


@pytest.mark.parametrize("key, value", [("view_falloff", "none"), ("measured_kappa_per_mm", 0.02),
                                        ("theta_max_deg", "wide"), ("source", "lab")])
def test_wrongly_typed_optional_keys(tmp_path, key, value):
    exr, _ = _edit_json(tmp_path, lambda m: m.update({key: value}))
    _raises(exr, f"key '{key}'")


def test_half_refuses_values_beyond_half_range(tmp_path):
    with pytest.raises(UserError, match="half-float range"):
        write_lut(Lut(values=np.full((2, 2, 3), 1e5)), tmp_path / "big.exr", half=True)
    assert not (tmp_path / "big.exr").exists()


def test_degenerate_theta_range(tmp_path):
    exr, _ = _edit_json(tmp_path, lambda m: m.update(theta_min_deg=90.0, theta_max_deg=90.0))
    _raises(exr, "theta_max_deg")


PER_CHANNEL = {"model": "fresnel", "eta": 1.41, "per_channel": {"R": {"eta": 1.44}, "G": {"eta": 1.38},
                                                               "B": {"eta": 1.29}}}


def test_per_channel_falloff_round_trip(tmp_path):
    lut = replace(_example("theta"), view_falloff=PER_CHANNEL)
    write_lut(lut, tmp_path / "pc.exr")
    assert read_lut(tmp_path / "pc.exr").view_falloff == PER_CHANNEL


@pytest.mark.parametrize("per, fragments", [
    ({"R": {"eta": 1.44}, "G": {"eta": 1.38}}, ("key 'view_falloff.per_channel'", "R, G and B")),
    ({"R": {"eta": 1.44}, "G": {"eta": "high"}, "B": {"eta": 1.29}}, ("key 'view_falloff.per_channel.G.eta'",)),
    ({"R": {"eta": 1.44}, "G": {"eta": 1.38}, "B": {}}, ("key 'view_falloff.per_channel.B.eta'", "missing")),
    ({"R": {"eta": 0.9}, "G": {"eta": 1.38}, "B": {"eta": 1.29}}, ("per_channel.R.eta must be in (1, 4)",)),
])
def test_bad_per_channel_falloff_in_lut_json(tmp_path, per, fragments):
    exr, _ = _edit_json(tmp_path, lambda m: m.update(view_falloff={**PER_CHANNEL, "per_channel": per}))
    err = _raises(exr, "lut.json", *fragments)
    assert "\n" not in err.message().split("\n  hint")[0]
