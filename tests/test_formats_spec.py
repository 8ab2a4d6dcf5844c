"""docs/FORMATS.md matches what the code writes: every key of the files the commands write is named
in the spec (as `key` somewhere in its section), and every format version key is the one the spec names."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = (ROOT / "docs" / "FORMATS.md").read_text(encoding="utf-8")


def section(number: int) -> str:
    m = re.search(rf"^## {number}\. .*?(?=^## |\Z)", SPEC, flags=re.S | re.M)
    assert m, f"no section {number}"
    return m.group(0)


def named(text: str) -> set[str]:
    """Every word in backticks (and every part of a dotted or bracketed key) in ``text``."""
    words = set()
    for w in re.findall(r"`([^`]+)`", text):
        words.add(w)
        words.update(p for p in re.split(r"[.\[\]{}=,\s\"()]+", w) if p)
    return words


@pytest.fixture
def calib(sample_calib_folder):
    return sample_calib_folder


def test_summary_json_keys_are_in_the_spec(calib):
    doc = json.loads((calib / "summary.json").read_text())
    words = named(section(5))
    assert doc["format"] == "cdrf-calibration/1" and "`cdrf-calibration/1`" in SPEC
    keys = set(doc) | set(doc["options"]) | set(doc["lut"]) | set(doc["view_falloff"]) \
        | {k for s in doc["spheres"] for k in s} | set(doc["spheres"][0]["silhouette"])
    keys = {k for k in keys if not (k.endswith("_stderr") and "*_stderr" in words)}   # "each parameter's *_stderr"
    assert not sorted(keys - words)


def test_profiles_csv_columns_are_in_the_spec(calib):
    header = (calib / "profiles.csv").read_text().splitlines()[0].split(",")
    assert not sorted(set(header) - named(section(6)))


def test_lut_json_and_export_keys_are_in_the_spec(calib, tmp_path):
    from lut.export import export_lut
    from lut.mesh import icosphere
    import trimesh

    m = icosphere(20.0, 2)
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(str(tmp_path / "s.obj"))
    export_lut(calib / "lut.exr", tmp_path / "o", preset="unity", png16=True, csv=True, scene=[tmp_path / "s.obj"],
               scene_scale_mm_per_unit=1.0)
    meta = json.loads((tmp_path / "o" / "lut.json").read_text())
    words = named(section(7))
    keys = set(meta) | set(meta["source"]) | set(meta["companions"]) | set(meta["export"]) \
        | set(meta["export"]["scene"]) | set(meta["export"]["scene"]["per_mesh"][0])
    assert not sorted(keys - words)
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    fit = json.loads((tmp_path / "o" / "lut_fit.json").read_text())
    words10 = named(section(10))
    assert manifest["format"] == "cdrf-export/1" and fit["format"] == "cdrf-lut-fit/1"
    assert not sorted((set(manifest) | set(manifest["files"][0]) | set(fit) | set(fit["analytic"])
                       | set(fit["burley"])) - words10)
    listed = {f["name"] for f in manifest["files"]} | {"manifest.json"}
    assert listed == {p.name for p in (tmp_path / "o").iterdir()}
    assert not sorted(listed - words10)
    exr_header_keys = {"cdrf.format", "cdrf.u_axis", "cdrf.v_axis", "cdrf.sampling", "cdrf.row0", "cdrf.json",
                       "cdrf.kappa_min_per_mm", "cdrf.kappa_max_per_mm", "cdrf.scene_scale_mm_per_unit"}
    import OpenEXR
    with OpenEXR.File(str(tmp_path / "o" / "lut.exr")) as f:
        assert {k for k in f.header() if k.startswith("cdrf.")} == exr_header_keys
    assert exr_header_keys <= words


def test_session_and_truth_keys_are_in_the_spec():
    import tomllib

    sample = ROOT / "fixtures" / "sample_session"
    doc = tomllib.loads((sample / "session.toml").read_text())
    keys = set(doc) | {k for t in ("session", "camera", "light", "polarization") for k in doc.get(t, {})} \
        | {k for s in doc["spheres"] for k in s} | {k for s in doc["shots"] for k in s}
    assert doc["format"] == "cdrf-session/1" and not sorted(keys - named(section(1)))
    truth = json.loads((sample / "truth.json").read_text())
    sim = json.loads((sample / "simulation.json").read_text())
    words = named(section(4))
    assert truth["format"] == "cdrf-sim-truth/1"
    assert not sorted((set(truth) | set(truth["spheres"][0]) | set(truth["spheres"][0]["ellipse"]) | set(sim)
                       | set(sim["sensor"]) | set(sim["specular"])) - words)
