"""Where the engine profiles show (calibrate --material): summary.json ``material.engine_profiles`` (every key
documented), the report's "Engine profiles" section (rendered from hand-made data and from the sample), and
nothing of it without --material."""
from __future__ import annotations

import json
import math

import pytest

from calibrate.report import engine_data, render_section
from tests.calibrate.test_report_templates import _parse, _words


@pytest.fixture(scope="module")
def material_summary(sample_calibration, tmp_path_factory):
    from app.calibrate_job import build_products, write_products

    _, result = sample_calibration
    out = tmp_path_factory.mktemp("engine")
    write_products(result, build_products(result, material=True), out)
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def material_calib(material_summary, sample_calib_folder, tmp_path_factory):
    """The sample's calib folder with the --material summary.json beside its LUT."""
    import shutil

    out = tmp_path_factory.mktemp("engine_calib") / "calib"
    shutil.copytree(sample_calib_folder, out)
    (out / "summary.json").write_text(json.dumps(material_summary))
    return out


def _keys(doc) -> set:
    if isinstance(doc, dict):
        return set(doc) | {k for v in doc.values() for k in _keys(v)}
    if isinstance(doc, list):
        return {k for v in doc for k in _keys(v)}
    return set()


def test_engine_profile_keys_are_documented_and_finite(material_summary):
    from tests.test_formats_spec import named, section

    ep = material_summary["material"]["engine_profiles"]
    keys = _keys(ep) - {"gray", "value", "stderr"}
    assert "engine_profiles" in named(section(5))
    assert not sorted(keys - named(section(5)))
    nums = [v for v in json.dumps(ep).replace("[", ",").replace("]", ",").replace("}", ",").split(",")]
    assert "NaN" not in json.dumps(ep) and "Infinity" not in json.dumps(ep) and nums
    med = ep["medium"]
    d, d_lut = med["d_mm"]["gray"], ep["lut_fit"]["d_mm"]["gray"]
    assert d["value"] > 0 and d["stderr"] > 0 and d_lut > 0
    assert ep["d_relative_difference"]["gray"] == pytest.approx(d["value"] / d_lut - 1.0, rel=1e-12)
    assert med["hdrp"]["multiplier_mm"] == pytest.approx(d["value"], rel=1e-12)


def test_engine_section_from_hand_made_data():
    """Three channels made by hand: the bleed's order and reach in words, the table's rows, the engines' fields."""
    def pv(v, e):
        return {"value": v, "stderr": e}
    hdrp = {"scattering_color": [1.0, 0.5, 0.25], "multiplier_mm": 2.0, "multiplier_stderr_mm": 0.1,
            "world_scale_m_per_unit": 1.0, "max_radius_mm": 33.3, "scattering_distance_mm": [2.0, 1.0, 0.5]}
    material = {"model": "dipole", "chi2_reduced": 0.8, "diffusion_length_mm": {c: pv(v, 0.1) for c, v in zip("RGB", (12, 9, 7))},
                "engine_profiles": {
                    "medium": {"eta": 1.44, "surface_albedo": {c: pv(0.5, 0.01) for c in "RGB"},
                               "mfp_mm": {c: pv(2.0, 0.05) for c in "RGB"},
                               "d_mm": {"R": pv(2.0, 0.1), "G": pv(1.0, 0.05), "B": pv(0.5, 0.02)}, "hdrp": hdrp,
                               "unreal": {"surface_albedo": [0.5] * 3, "mean_free_path_color": [1.0] * 3,
                                          "mean_free_path_distance": 2.0, "mean_free_path_distance_stderr": 0.05,
                                          "world_unit_scale": 0.1, "diffuse_mean_free_path_color": [1.0] * 3,
                                          "diffuse_mean_free_path_distance": 7.0}},
                    "lut_fit": {"d_mm": {"R": 4.0, "G": 2.0, "B": 1.0}, "rms_error": {c: 2 / 255 for c in "RGB"},
                                "max_error": {c: 0.05 for c in "RGB"}, "kappa_top_per_mm": 0.0667, "hdrp": hdrp},
                    "d_relative_difference": {"R": -0.5, "G": -0.5, "B": -0.5}}}
    html = render_section("engine", engine=engine_data(material))
    words = _words(_parse(html))
    assert html.startswith('<h2 id="engine">')
    assert "R bleeds furthest (d 2.00 ± 0.10 mm, diffusion length 12 mm), B least" in words
    assert "order R > G > B" in words and "50 % from the LUT fit's at worst" in words
    tables = _parse(html).tables
    assert tables[0][1] == ["R", "0.500 ± 0.010", "2.000 ± 0.050", "12.00 ± 0.10", "2.00 ± 0.10", "4", "2.00",
                            "-50 %", "-20.0"]
    assert ["", "Multiplier (mm)", "2.00 ± 0.10", "2"] in tables[1]


def test_report_engine_section_only_with_material(material_summary, sample_calibration):
    """The sample's numbers in the page's words; without a material (the default) no trace of the section."""
    from app.calibrate_job import build_products
    from calibrate.report import render_page, report_context

    _, result = sample_calibration
    built = build_products(result).built
    figs = {k: b"" for k in ("profiles_overview", "profiles_spheres", "falloff", "coverage", "lut", "beta", "trust")}
    figs.update({f"sphere_{s.spec.id}": b"" for s in result.spheres})
    plain = render_page(report_context(result, built, figs))
    assert 'id="engine"' not in plain and "#engine" not in plain
    page = render_page(report_context(result, built, figs, material=material_summary["material"]))
    assert page.count('id="engine"') == 1 and '<a href="#engine">' in page
    d = material_summary["material"]["engine_profiles"]["medium"]["d_mm"]["gray"]
    assert "One channel (gray): d" in _words(_parse(page)) and math.isfinite(d["value"])


@pytest.mark.parametrize("preset, has, lacks", [("unity", "Unity HDRP 14+: Scattering Color", "Unreal Engine 5"),
                                                ("unreal", "Unreal Engine 5 Subsurface Profile", "Unity HDRP 14+: Scattering Color"),
                                                ("godot", None, "Subsurface profile from the fitted material")])
def test_import_notes_carry_the_medium_profile(material_calib, sample_calib_folder, tmp_path, preset, has, lacks):
    """lut export of a calib folder written with --material: IMPORT.md has the engine's profile from the medium
    (HDRP beside the curve fit for unity); godot has no such profile; a folder without --material has none."""
    from lut.export import export_lut

    export_lut(material_calib / "lut.exr", tmp_path / "m", preset=preset)
    text = (tmp_path / "m" / "IMPORT.md").read_text()
    if has:
        assert has in text and "How far each channel bleeds, furthest first: gray d = " in text
    assert lacks not in text
    if preset == "unity":
        assert "Against the curve fit above (d fitted to this LUT on spheres): gray " in text
    export_lut(sample_calib_folder / "lut.exr", tmp_path / "p", preset=preset)
    assert "Subsurface profile from the fitted material" not in (tmp_path / "p" / "IMPORT.md").read_text()


def test_import_notes_with_a_broken_engine_profile_warn(material_calib, tmp_path):
    """A summary.json whose engine profile lost a key: the export goes on, with one warning naming the file."""
    import shutil

    from lut.export import export_lut

    calib = tmp_path / "calib"
    shutil.copytree(material_calib, calib)
    doc = json.loads((calib / "summary.json").read_text())
    del doc["material"]["engine_profiles"]["medium"]["mfp_mm"]
    (calib / "summary.json").write_text(json.dumps(doc))
    res = export_lut(calib / "lut.exr", tmp_path / "out", preset="unreal")
    assert any(str(calib / "summary.json") in w and "engine_profiles not read" in w for w in res.warnings)
    assert "Subsurface profile from the fitted material" not in (tmp_path / "out" / "IMPORT.md").read_text()


def test_medium_profile_through_the_pipeline_gives_the_simulated_mediums(chromatic_calibration):
    """Known truth through the whole pipeline: simulated RGB DNGs of the dipole simulator's wax (diffusion
    lengths 30, 9, 3 mm, transport mfp 2 mm, eta 1.44; calibrate --channels rgb --material --material-model
    dipole: the simulator's physics is the dipole's, so this checks the pipeline and the profile, not the
    physics; the Monte Carlo model is checked on Monte Carlo rows, bench/bench_engine_profiles.py). The d derived from
    the fitted medium lies within 5 % of the simulated medium's d (measured 0.0-1.7 % low). Its stated standard
    error is the fit's noise alone and does not cover the fit's own mfp bias (docs/METHOD.md): the error is
    bounded as found, within 6 stated sigma (measured 0.0-0.3; 1.1-4.6 with the fixed lit profile). A lies within 0.025 and within its stated sigma
    (measured -0.020 / -0.012 / -0.001 against 0.059 / 0.043 / 0.026 stated; it was -0.011 / -0.005 / +0.004,
    bounded at 0.015, with the limb model's fixed lit profile, whose centres were 0.06-0.33 mm off where the
    image's are 0.15-0.18 mm: the rows, and A with them, follow the geometry).
    The LUT's curve fit is 1.6-2.7 times the medium's d (measured 5.1 / 2.4 / 0.99 mm; 5.5 / 2.8 / 1.6 mm when the
    lit pole's line was fitted to 10 bins instead of calibrate.profiles.pole_fit_bins: that curve fit leans on
    the lit pole, the medium's d does not)."""
    from app.calibrate_job import build_products
    from core.engine_profiles import engine_profile
    from core.radiance import Medium

    mat = build_products(chromatic_calibration, material=True, material_model="dipole").material
    ep = mat.engine_profiles
    truth = Medium.from_lengths(transport_mfp_mm=2.0, diffusion_length_mm=(30.0, 9.0, 3.0), eta=1.44)
    t = engine_profile(truth.sigma_s_prime_per_mm, truth.sigma_a_per_mm, 1.44)
    for k, ch in enumerate("RGB"):
        d = ep["medium"]["d_mm"][ch]
        assert abs(d["value"] / t.d_mm[k] - 1.0) < 0.05, ch
        assert abs(d["value"] - t.d_mm[k]) < 6 * d["stderr"], ch
        a = ep["medium"]["surface_albedo"][ch]
        assert abs(a["value"] - t.surface_albedo[k]) < min(0.025, a["stderr"]), ch
        assert 1.4 < ep["lut_fit"]["d_mm"][ch] / d["value"] < 3.5, ch
    assert t.d_mm[0] > t.d_mm[1] > t.d_mm[2] and ep["medium"]["hdrp"]["scattering_color"][0] == 1.0
