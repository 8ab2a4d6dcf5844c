"""The material fit (calibrate.material) and the LUT above the spheres from it (lut.extend).

Two truths: rows made by the fit's own forward model from known parameters (same-model truth: it
shows the fit and its uncertainties are right, not that the dipole is), and the committed Monte
Carlo tables (acquire/sim/mc_tables: independent transport), against which the dipole's error is
measured and bounded as found (docs/METHOD.md, "The material behind the LUT").
"""
from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from calibrate.material import CHI2_LIMIT, ROW_RESIDUAL_LIMIT, SphereRowModel, fit_material

WAX = dict(ld=(12.0, 9.0, 7.0), mfp=2.0)       # docs/METHOD.md's wax: acquire.sim.media "wax"


def _wax_coefficients():
    from acquire.sim.media import medium
    m = medium("wax")
    return np.array(m.sigma_s_prime_per_mm), np.array(m.sigma_a_per_mm)


def _model_rows(radii, *, noise_rel=0.01, seed=0, scale=3.7, theta=np.linspace(1.0, 179.0, 90)):
    ssp, sa = _wax_coefficients()
    rng = np.random.default_rng(seed)
    rows = []
    for r in radii:
        m = SphereRowModel(r, theta, eta=1.44, g=0.5)
        v = scale * np.stack([m.row(ssp[c], sa[c]) for c in range(3)], axis=1)
        se = noise_rel * v + 1e-4 * v.max()
        rows.append(SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=v + rng.normal(size=v.shape) * se,
                                    stderr=se, measured=theta <= 150.0, model_stderr=None))
    return rows


def _mc_rows(medium: str, radii):
    from acquire.sim.mctable import truth_rows
    return truth_rows(medium, radii)


def _rel_rms(pred, truth):
    """Per channel sqrt(mean((p - t)^2) / mean(t^2)) over the bins >= 1 % of the channel's maximum."""
    sel = truth >= 0.01 * truth.max(axis=0)
    return np.array([np.sqrt(np.mean((pred[:, c] - truth[:, c])[sel[:, c]] ** 2) / np.mean(truth[sel[:, c], c] ** 2))
                     for c in range(truth.shape[1])])


def test_forward_model_is_the_simulators_dipole():
    """The fit's dipole (its own node grid, tabulated entry law) is the simulator's: within 1e-4 of the row's peak."""
    from acquire.sim.media import medium
    from core.dipole import exitance_profile
    from core.radiance import SphereRadiance

    m = medium("wax").scatter_medium()
    theta = np.linspace(1.0, 179.0, 90)
    for r in (15.0, 50.0):
        t, ex = exitance_profile(r, m)
        ref = SphereRadiance(t, ex, m.eta, medium=m, g=0.5).profile_phi0(np.radians(theta))
        mine = SphereRowModel(r, theta, eta=m.eta, g=0.5)
        out = np.stack([mine.row(m.sigma_s_prime_per_mm[c], m.sigma_a_per_mm[c]) for c in range(3)], axis=1)
        assert np.max(np.abs(out - ref) / ref.max(axis=0)) < 1e-4


def test_same_model_truth_is_recovered_within_its_uncertainty():
    """Same-model truth (the dipole's own rows, 1 % noise, 8 spheres 15-50 mm, an unknown scale): over 5 noise
    draws, sigma_s' and sigma_a per channel lie within 2 stated sigma in >= 90 % of the 30 cases and within 4
    in all; the reduced chi^2 is 0.6-1.4 and nothing is flagged."""
    ssp, sa = _wax_coefficients()
    z = []
    for seed in range(5):
        f = fit_material(_model_rows((15, 20, 25, 30, 35, 40, 45, 50), seed=seed), eta=1.44, g=0.5)
        assert 0.6 < f.chi2_reduced < 1.4 and not f.warnings
        z += list((np.array(f.sigma_s_prime_per_mm) - ssp) / np.array(f.sigma_s_prime_stderr))
        z += list((np.array(f.sigma_a_per_mm) - sa) / np.array(f.sigma_a_stderr))
        assert np.all(np.array(f.sigma_s_prime_stderr) / ssp < 0.05)       # informative: < 5 % at 1 % noise
    z = np.abs(np.array(z))
    assert np.mean(z < 2.0) >= 0.9 and np.all(z < 4.0), z


def test_same_model_truth_curvature_mode():
    """Mode "curvature" (a free scale per theta bin) on the same same-model rows: less informative, still
    honest: truth within 2 stated sigma in >= 85 % of the 30 cases (bench: 95 % of 60), within 4 in all."""
    ssp, sa = _wax_coefficients()
    z = []
    for seed in range(5):
        f = fit_material(_model_rows((15, 20, 25, 30, 35, 40, 45, 50), seed=seed), eta=1.44, g=0.5, mode="curvature")
        z += list((np.array(f.sigma_s_prime_per_mm) - ssp) / np.array(f.sigma_s_prime_stderr))
        z += list((np.array(f.sigma_a_per_mm) - sa) / np.array(f.sigma_a_stderr))
    z = np.abs(np.array(z))
    assert np.mean(z < 2.0) >= 0.85 and np.all(z < 4.0), z


def test_rows_errors_coherent_along_theta_are_covered():
    """Same-model truth whose rows carry an error coherent along theta (each row tilted by (1 + e cos theta),
    e ~ N(0, 3 %) per sphere, stated as its model_stderr; 0.5 % white noise; 10 draws, 60 cases): with the
    bins' errors taken as independent ((J^T J)^-1 x chi^2) the truth lies within 2 stated sigma in 70 % of the
    cases (asserted < 80 %: the case is one that needs the terms); with the rows' covariance
    (calibrate.material._rows_covariance: the spheres' scatter and each row's model term as one shift) in all
    of them (asserted >= 90 %), at a median |z| of 0.47 (asserted > 0.3: not inflated past use). Without
    calibrate.material.CALIBRATED_ROWS_FLOOR, which stands for a calibration's own error, not these rows'."""
    import calibrate.material as cm

    ssp, sa = _wax_coefficients()
    theta = np.linspace(1.0, 179.0, 90)
    tilt = np.cos(np.radians(theta))[:, None]
    clean = {}
    for r in (15, 20, 25, 30, 35, 40, 45, 50):
        m = SphereRowModel(r, theta, eta=1.44, g=0.5)
        clean[r] = 3.7 * np.stack([m.row(ssp[c], sa[c]) for c in range(3)], axis=1)

    def rows(seed):
        rng = np.random.default_rng(seed)
        out = []
        for r, v in clean.items():
            se = 0.005 * v + 1e-4 * v.max()
            vv = v * (1.0 + rng.normal() * 0.03 * tilt) + rng.normal(size=v.shape) * se
            out.append(SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=vv, stderr=se,
                                       measured=theta <= 150.0, model_stderr=0.03 * np.abs(tilt) * v))
        return out

    def z_of(fit):
        z = []
        for seed in range(10):
            f = fit(rows(seed))
            z += list((np.array(f.sigma_s_prime_per_mm) - ssp) / np.array(f.sigma_s_prime_stderr))
            z += list((np.array(f.sigma_a_per_mm) - sa) / np.array(f.sigma_a_stderr))
        return np.abs(np.array(z))

    full, floor = cm._rows_covariance, cm.CALIBRATED_ROWS_FLOOR
    try:
        cm.CALIBRATED_ROWS_FLOOR = 0.0          # the rows' covariance alone (the floor is the calibration's)
        z = z_of(lambda rr: fit_material(rr, eta=1.44, g=0.5))
        cm._rows_covariance = lambda a_inv, chi2, *_: a_inv * max(chi2, 1.0)
        z_bins = z_of(lambda rr: fit_material(rr, eta=1.44, g=0.5))
    finally:
        cm._rows_covariance, cm.CALIBRATED_ROWS_FLOOR = full, floor
    assert np.mean(z < 2.0) >= 0.9 and np.median(z) > 0.3, z
    assert np.mean(z_bins < 2.0) < 0.8, z_bins


def test_a_non_homogeneous_set_is_flagged_with_its_size():
    """Small spheres of one medium, large of a much less absorbing one: the fit says it cannot explain them
    (typed warnings with the residual and the limit)."""
    a = _model_rows((15, 20, 25))
    ssp, sa = _wax_coefficients()
    theta = a[0].theta_deg
    for r in (35, 40, 45, 50):
        m = SphereRowModel(r, theta, eta=1.44, g=0.5)
        v = 3.7 * np.stack([m.row(ssp[c], sa[c] / 6.0) for c in range(3)], axis=1)
        a.append(SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=v, stderr=0.01 * v + 1e-4 * v.max(),
                                 measured=theta <= 150.0, model_stderr=None))
    f = fit_material(a, eta=1.44, g=0.5)
    codes = {w.code for w in f.warnings}
    assert "material_chi2" in codes and "material_row_residual" in codes
    w = next(w for w in f.warnings if w.code == "material_row_residual")
    assert w.value > ROW_RESIDUAL_LIMIT and w.limit == ROW_RESIDUAL_LIMIT and "mm sphere" in str(w)


@pytest.mark.parametrize("medium", ["wax", "skin1"])
def test_monte_carlo_rows_outside_the_fit_global(medium):
    """Independent physics: the dipole fitted (one global scale) to the Monte Carlo rows of 20-50 mm spheres.

    Measured and bounded here as found (not the issue's 5 % target): it cannot explain Monte Carlo rows
    to their errors (reduced chi^2 > CHI2_LIMIT, flagged), and its own rows at 15 / 12 mm are up to
    15 / 22 % RMS off (worst channel; wax 14.2 / 20.9 %, skin1 8.6 / 12.8 %).
    """
    header, rows = _mc_rows(medium, (20, 25, 27, 30, 35, 40, 45, 50))
    f = fit_material(rows, eta=header["eta"], g=header["g"])
    assert f.chi2_reduced > CHI2_LIMIT and any(w.code == "material_chi2" for w in f.warnings)
    _, held = _mc_rows(medium, (15, 12))
    theta = rows[0].theta_deg
    for (r, limit), truth in zip(((15, 0.15), (12, 0.22)), held):
        raw = _rel_rms(f.predict(r, theta), truth.values)
        assert np.all(raw < limit), (r, raw)


def test_monte_carlo_rows_outside_the_fit_curvature():
    """Independent physics, the LUT's way: the wax's MC rows of 20-50 mm, fitted in mode "curvature" (one scale
    per theta bin), the 20 mm row plus the fitted change predicts 15 / 12 mm within 5 / 9 % RMS (worst channel;
    measured 3.5 / 7.2 %), better than holding the 20 mm row (7.4 / 15.9 %), and within the LUT's stated model
    error (lut.extend.MODEL_ERROR_TABLE)."""
    from lut.extend import model_error_rel

    header, rows = _mc_rows("wax", (20, 25, 27, 30, 35, 40, 45, 50))
    f = fit_material(rows, eta=header["eta"], g=header["g"], mode="curvature")
    _, held = _mc_rows("wax", (15, 12))
    top, theta = rows[0].values, rows[0].theta_deg
    d, _ = f.delta_rows([1 / 15, 1 / 12], 1 / 20, theta)
    for (r, limit), truth, delta in zip(((15, 0.05), (12, 0.09)), held, d):
        anchored = _rel_rms(np.maximum(top + delta, 0.0), truth.values)
        clamp = _rel_rms(top, truth.values)
        assert np.all(anchored < limit) and np.all(anchored < clamp), (r, anchored, clamp)
        assert np.all(anchored <= model_error_rel(1.0 / r - 1.0 / 20)), (r, anchored)


def test_mask_png_round_trips_the_material_state(tmp_path):
    import cv2

    from lut.build import MASK_EXTRAPOLATED, MASK_FILLED, MASK_MEASURED, MASK_VIEW_MODEL
    from lut.extend import MASK_MATERIAL
    from lut.writers import mask_states, write_mask_png

    mask = np.array([[MASK_MEASURED, MASK_FILLED, MASK_EXTRAPOLATED, MASK_VIEW_MODEL, MASK_MATERIAL]], np.uint8)
    write_mask_png(mask, tmp_path / "m.png")
    gray = cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED)
    assert gray.tolist() == [[0, 128, 255, 64, 192]]
    assert np.array_equal(mask_states(gray), mask)


@pytest.fixture(scope="module")
def material_products(sample_calibration):
    from app.calibrate_job import build_products
    _, result = sample_calibration
    return (result, build_products(result),
            build_products(result, kappa_max_per_mm=0.3, material=True, material_model="dipole"),
            build_products(result, kappa_max_per_mm=0.3, material=True))


def test_lut_above_the_spheres_from_the_dipole_material(material_products):
    """calibrate --material --material-model dipole on the sample session (dipole-simulated wax, transport mfp 2 mm): the LUT below the
    most curved sphere is the default one bit for bit; above, the rows are continuous with it (the first within
    2 % of the held row), marked 4, and carry more uncertainty than the held row, growing with kappa."""
    from lut.extend import MASK_MATERIAL

    _, plain, mat, _ = material_products
    b = mat.built
    k = b.lut.kappa_centres_per_mm()
    top = max(b.lut.measured_kappa_per_mm)
    above = k > top
    assert np.all(b.mask[above] == MASK_MATERIAL) and not np.any(b.mask[~above] == MASK_MATERIAL)
    ref = __import__("lut.build", fromlist=["build_lut"])
    again = ref.build_lut(mat.rows, kappa_max_per_mm=0.3, gray=True, view_falloff=plain.built.lut.view_falloff,
                          anchor_eta=ref.anchor_eta_from(plain.built.lut.view_falloff),
                          source=dict(plain.built.lut.source))
    assert np.array_equal(b.lut.values[~above], again.lut.values[~above])
    j = int(np.argmax(above))
    held = again.lut.values[j].astype(float)          # the top sphere's row, as the default LUT holds it
    strong = held > 0.05 * held.max()
    theta = np.degrees(b.lut.theta_centres_rad())
    d0, _ = mat.material.curvature.delta_rows([top + 1e-7], top, theta)
    assert np.max(np.abs(d0)) < 1e-5 * np.max(mat.rows[-1].values)          # continuous at the top sphere
    # and its slope in kappa there is the measured rows' own (the 20 -> 15 mm change per unit kappa), within 2x
    slope_ext = np.median(((b.lut.values[j] - held) / (k[j] - top))[strong])
    below = again.lut.values[k <= top]
    slope_meas = np.median(((below[-1] - below[-6]) / (k[k <= top][-1] - k[k <= top][-6]))[strong])
    assert 0.5 < slope_ext / slope_meas < 2.0, (slope_ext, slope_meas)
    # the held row's own terms are kept (but interpolation, there the error of holding the row) and two added
    held_terms = np.sqrt(sum(t.astype(float) ** 2 for n, t in again.sigma_terms.items() if n != "interpolation"))
    assert np.all(b.sigma[above] >= held_terms[above] - 1e-7)
    assert np.all(b.sigma_terms["interpolation"][above] == 0) and np.all(b.sigma_terms["material_model"][above] >= 0)
    rel = (b.sigma[above].mean(axis=2) / np.maximum(b.lut.values[above].mean(axis=2), 1e-12))
    assert np.median(rel[-1]) > np.median(rel[0])
    assert b.report["material_rows"] == int(above.sum()) and "material" in b.report["uncertainty"]["by_mask"]
    assert b.lut.extra["above_spheres"] == "material"
    # the sample is the dipole simulator's wax (gray): a same-physics check of the fit through the whole pipeline
    m = mat.material.medium
    assert abs(m.transport_mfp_mm[0] - WAX["mfp"]) < 3 * m.transport_mfp_stderr[0] + 0.1


def test_lut_above_the_spheres_from_the_monte_carlo_material(material_products):
    """calibrate --material (default forward model: the Monte Carlo surrogate) on the sample session: rows
    below the most curved sphere bit for bit the default LUT's; above, marked 4, continuous with the held row
    (the first row above within 2 % of it where strong: the blend starts from it), finite and non-negative,
    with the material terms finite and the model's own term (the linear interpolation's difference) positive
    somewhere; the fit names the Monte Carlo model and its surrogate's (g, eta) alternatives."""
    from lut.extend import MASK_MATERIAL

    _, plain, _, mat = material_products
    b = mat.built
    k = b.lut.kappa_centres_per_mm()
    top = max(b.lut.measured_kappa_per_mm)
    above = k > top
    assert np.all(b.mask[above] == MASK_MATERIAL) and not np.any(b.mask[~above] == MASK_MATERIAL)
    assert np.all(np.isfinite(b.lut.values)) and np.all(b.lut.values >= 0) and np.all(np.isfinite(b.sigma))
    theta = np.degrees(b.lut.theta_centres_rad())
    row = max(mat.rows, key=lambda r: r.kappa_per_mm)
    tv = np.stack([np.interp(theta, row.theta_deg, row.values[:, c]) for c in range(row.values.shape[1])], axis=1)
    d0, s0, m0 = mat.material.medium.extension([top + 1e-7], top, theta, tv, blend_dkappa_per_mm=1 / 15 - 1 / 20)
    assert np.max(np.abs(d0)) < 1e-4 * np.max(tv)                      # continuous at the top sphere
    assert np.all(np.isfinite(s0)) and np.all(np.isfinite(m0))
    for name in ("material_fit", "material_model"):
        assert np.all(np.isfinite(b.sigma_terms[name])) and np.all(b.sigma_terms[name][~above] == 0)
    assert np.any(b.sigma_terms["material_model"][above] > 0)
    m = mat.material.medium
    assert m.forward == "mc" and m.model.startswith("Monte Carlo") and m.alternatives and m.inside_model
    assert mat.material.curvature is None and b.lut.extra["above_spheres"] == "material"


def test_default_products_are_unchanged(material_products):
    """Without --material nothing is fitted and no cell is marked from the material."""
    from lut.extend import MASK_MATERIAL

    _, plain, _, _ = material_products
    assert plain.material is None and not np.any(plain.built.mask == MASK_MATERIAL)
    assert "above_spheres" not in plain.built.lut.extra and "material_rows" not in plain.built.report


def test_summary_material_keys_are_documented(material_products, tmp_path):
    from app.calibrate_job import write_products
    from tests.test_formats_spec import named, section

    result, _, dip, mc = material_products
    for mat in (dip, mc):
        write_products(result, mat, tmp_path)
        doc = json.loads((tmp_path / "summary.json").read_text())
        m = doc["material"]
        keys = set(m) | set(m.get("curvature", {})) | {k for r in m["rows"] for k in r}
        keys |= set(m["sigma_s_prime_per_mm"]["gray"]) | {k for a in m.get("alternatives", []) for k in a}
        keys |= set(doc["lut"]) | set(doc["lut"]["uncertainty"]["terms"]) | set(doc["lut"]["uncertainty"]["by_mask"])
        assert not sorted(keys - named(section(5)))
        meta = json.loads((tmp_path / "lut.json").read_text())
        assert meta["above_spheres"] == "material" and "above_spheres" in named(section(7))
    assert "curvature" in json.loads(json.dumps(dip.material.to_summary())) and "curvature" not in mc.material.to_summary()


def test_lut_build_material_from_a_calib_folder(sample_calib_folder, tmp_path, capsys):
    """``lut build --material`` on a calib folder written without it: the rows above the spheres from the medium
    fitted to profiles.csv (mask 192, lut.json above_spheres), the rows below as ``lut build`` makes them."""
    import cv2

    from app.lut_cli import main
    from lut.io import read_lut

    assert main(["build", str(sample_calib_folder), "--out", str(tmp_path / "m"), "--material", "--kappa-max", "0.2"]) == 0
    assert "from the fitted material" in capsys.readouterr().out
    assert main(["build", str(sample_calib_folder), "--out", str(tmp_path / "p"), "--kappa-max", "0.2"]) == 0
    mask = cv2.imread(str(tmp_path / "m" / "lut_mask.png"), cv2.IMREAD_UNCHANGED)
    plain = cv2.imread(str(tmp_path / "p" / "lut_mask.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(mask == 192, plain == 255) and (mask == 192).any()
    m, p = read_lut(tmp_path / "m" / "lut.exr"), read_lut(tmp_path / "p" / "lut.exr")
    assert np.array_equal(m.values[plain != 255], p.values[plain != 255])
    # no --size: 64 rows per 0.07 /mm of the range, so the rows keep the default's spacing (0.2 /mm: 183 rows)
    assert (m.width, m.height) == (p.width, p.height) == (181, 183)
    assert json.loads((tmp_path / "m" / "lut.json").read_text())["above_spheres"] == "material"
    # the fit itself, as calibrate --material writes it into summary.json, and lut export finds its engine profile there
    rep = json.loads((tmp_path / "m" / "build_report.json").read_text())
    assert rep["material"]["forward"] == "mc" and "engine_profiles" in rep["material"]
    prof = rep["material"]["engine_profiles"]["medium"]
    assert all(math.isfinite(v["value"]) and v["value"] > 0 for v in prof["d_mm"].values())
    assert "material" not in json.loads((tmp_path / "p" / "build_report.json").read_text())
    from lut.export import export_lut
    export_lut(tmp_path / "m" / "lut.exr", tmp_path / "mx", preset="unreal")
    assert "Unreal Engine 5 Subsurface Profile" in (tmp_path / "mx" / "IMPORT.md").read_text()
    export_lut(tmp_path / "p" / "lut.exr", tmp_path / "px", preset="unreal")
    assert "Subsurface profile from the fitted material" not in (tmp_path / "px" / "IMPORT.md").read_text()


def test_rgb_calibration_of_the_dipole_simulator_gives_its_medium(chromatic_calibration):
    """The dipole forward model (``--material-model dipole``) through the whole pipeline (simulated RGB DNGs of a dipole + single-scattering wax with diffusion lengths
    30, 9, 3 mm and transport mfp 2 mm; calibrate --channels rgb): the global fit gives each diffusion length within
    3 stated sigma (measured <= 0.3), G and B at a stated sigma below 8 % (measured 6.3 / 6.5 %, of which the
    calibrated rows' floor calibrate.material.CALIBRATED_ROWS_FLOOR is 5 %) and within 3 % (measured 1.7, 0.8 %),
    and the transport mfp within 5 % (measured -2.3..+1.4 %). R's 30 mm barely changes the rows over 15-50 mm, so
    it is the weakest: 5.4 % low, at a stated sigma of 21 % (below 25 %): since each row's stated model
    uncertainty is carried as one shift of the whole row (calibrate.material._rows_covariance), the rows allow
    that much; with the bins' errors taken as independent and no floor it read 4.8 % (1.1 sigma), and on Monte
    Carlo sessions that covariance left the truth up to 10 sigma away (docs/METHOD.md). Same physics as the fit's model:
    this checks the pipeline and the fit together, not the dipole."""
    from app.calibrate_job import fit_rows_material, profile_rows

    rows = profile_rows(chromatic_calibration)
    m = fit_rows_material(rows, dict(chromatic_calibration.falloff.params), forward="dipole")
    truth = np.array([30.0, 9.0, 3.0])
    ld, ld_se = np.array(m.diffusion_length_mm), np.array(m.diffusion_length_stderr)
    assert np.all(np.abs(ld - truth) < 3 * ld_se) and np.all(ld_se[1:] / ld[1:] < 0.08) and ld_se[0] / ld[0] < 0.25, \
        (ld, ld_se)
    assert np.all(np.abs(ld[1:] / truth[1:] - 1) < 0.03), (ld, ld_se)
    assert np.all(np.abs(np.array(m.transport_mfp_mm) / 2.0 - 1) < 0.05), m.transport_mfp_mm
    assert not m.warnings


@pytest.mark.parametrize("medium", ["wax", "skin1"])
def test_lut_sigma_covers_monte_carlo_truth_above_the_spheres(medium):
    """Uncertainty checked against independent truth: a LUT built from the MC rows of 15-50 mm, its row at 12 mm
    from the material (curvature fit): the MC truth lies within 2 lut_sigma in >= 90 % of the strong cells
    (measured: wax 99.6 %, skin1 100 %; the held row within 2 of its own sigma: 96 %, 86 %)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    from bench_material import coverage, mc_rows

    header, rows = mc_rows(medium, [None])
    cov = coverage(header, rows, [float(r) for r in (15, 20, 25, 30, 35, 40, 45, 50)], (12.0,))[12.0]
    assert cov["within_2"] >= 0.9 and cov["held_within_2"] < cov["within_2"], cov


def test_material_on_one_sphere_is_one_line(tmp_path, capsys):
    """calibrate --material on a session of one sphere: exit 1, one line naming --material, nothing written."""
    from app.calibrate_cli import main
    from tests.conftest import make_sim_session, user_error_line

    s = make_sim_session(tmp_path / "s", radii=(30,), width_px=320)
    line = user_error_line(main([str(s), "--material", "-q"]), capsys, "--material", "at least 2 spheres")
    assert str(s) in line and not (s / "calib").exists()


def test_fit_refuses_rows_it_cannot_use():
    rows = _model_rows((20, 30))
    for r in rows:
        r.measured[:] = False
    with pytest.raises(ValueError, match="too few"):
        fit_material(rows)
    with pytest.raises(ValueError, match="at least 2 spheres"):
        fit_material(_model_rows((20,)))
    # a row with NaN in a measured bin is refused by name; one with nothing usable is left out and named
    bad = _model_rows((20, 30, 40))
    bad[0].values[bad[0].measured.nonzero()[0][0]] = np.nan
    with pytest.raises(ValueError, match="20 mm row has NaN"):
        fit_material(bad)
    dark = _model_rows((20, 30, 40))
    dark[0].measured[:] = False
    fit = fit_material(dark)
    assert [w.code for w in fit.warnings if w.code == "material_row_unused"] == ["material_row_unused"]
    assert "20 mm" in str(next(w for w in fit.warnings if w.code == "material_row_unused"))


def test_the_report_says_a_sweep_tightens_the_rows_above_the_spheres(material_products):
    """One light and the LUT above the spheres from the fitted medium: the report's advice "a light-angle sweep"
    adds that those rows follow the calibrated rows' error, with the Monte Carlo figures it rests on
    (calibrate.report.MATERIAL_3MM_ONE_LIGHT / _SWEEP, bench/bench_material_mc.py --pipeline); without
    --material it does not."""
    from calibrate.report import MATERIAL_3MM_ONE_LIGHT, MATERIAL_3MM_SWEEP, render_section, trust_data

    result, plain, _, mc = material_products
    with_mat = trust_data(result, mc.built)
    sweep = next(a for a in with_mat["advice"] if a["kind"] == "sweep")
    assert sweep["material_rows"] == int(np.sum(mc.built.lut.kappa_centres_per_mm() > max(mc.built.lut.measured_kappa_per_mm)))
    html = render_section("trust", trust=with_mat, figs={"trust": ""})
    assert "rows above the most curved sphere come from the medium fitted" in html
    assert (f"a 3 mm row read up to {100 * MATERIAL_3MM_ONE_LIGHT:.0f} % off from one light and "
            f"{100 * MATERIAL_3MM_SWEEP:.0f} % from a sweep") in html
    without = trust_data(result, plain.built)
    assert next(a for a in without["advice"] if a["kind"] == "sweep")["material_rows"] == 0
    assert "rows above the most curved sphere" not in render_section("trust", trust=without, figs={"trust": ""})
