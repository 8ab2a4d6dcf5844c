"""The material fit (calibrate.material) and the LUT above the spheres (lut.extend): error and time side by side.

    .venv/bin/python bench/bench_material.py [--media wax,wax_forward,skin1] [--no-generate]

1. Same-model truth: rows of the fit's own dipole (8 spheres 15-50 mm, 1 % noise, 10 draws), fit
   time, each parameter's error against truth and in its stated standard errors, and how often
   truth lies within 2 of them (the fit and its uncertainties, not the dipole's physics).
2. Monte Carlo truth (independent transport, acquire/sim/mc_tables + small spheres): per medium,
   (a) fit on the 20-50 mm rows, predict 15 and 12 mm; (b) fit on the rig's 15-50 mm rows, predict
   12, 10, 8 and 5 mm. Printed per predicted radius, relative RMS of the worst channel (bins >= 1 %
   of the channel's maximum) for: the fitted dipole's own row (``raw``), the LUT's extension
   (``anchored``: the top sphere's row plus the fitted dipole's change from it, lut.extend), and
   today's LUT above the spheres (``clamp``: the top sphere's row held), and lut.extend's stated
   model error (``stated``). ``anchored``: with the fit of mode "global" (one scale); ``LUT``: mode
   "curvature" (one scale per theta bin), what calibrate --material's LUT uses.
3. Coverage: the fraction of strong cells from the material whose MC truth lies within 2 (and 1)
   lut_sigma, beside today's held row against its own lut_sigma. The 10, 8 and 5 mm tables are not committed: they are made once into
   ``bench/out/mc_small/`` by tools/make_mc_tables.py (100 000 photons; ~1 min), or left out with
   --no-generate. The fitted parameters against the medium's are printed too (the dipole's
   parameters are effective ones: on MC rows they need not be the simulated ones).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_common as bc  # noqa: E402
import numpy as np  # noqa: E402

SMALL_RADII = (10.0, 8.0, 5.0)


def rel_rms(pred, truth) -> np.ndarray:
    sel = truth >= 0.01 * truth.max(axis=0)
    return np.array([np.sqrt(np.mean((pred[:, c] - truth[:, c])[sel[:, c]] ** 2) / np.mean(truth[sel[:, c], c] ** 2))
                     for c in range(truth.shape[1])])


def same_model(draws: int = 10, mode: str = "global") -> dict:
    from acquire.sim.media import medium
    from calibrate.material import SphereRowModel, fit_material

    m = medium("wax")
    ssp, sa = np.array(m.sigma_s_prime_per_mm), np.array(m.sigma_a_per_mm)
    theta = np.linspace(1.0, 179.0, 90)
    models = {r: SphereRowModel(r, theta, eta=1.44, g=0.5) for r in (15, 20, 25, 30, 35, 40, 45, 50)}
    clean = {r: 3.7 * np.stack([mod.row(ssp[c], sa[c]) for c in range(3)], axis=1) for r, mod in models.items()}
    z, errs, times = [], [], []
    for seed in range(draws):
        rng = np.random.default_rng(seed)
        rows = []
        for r, v in clean.items():
            se = 0.01 * v + 1e-4 * v.max()
            rows.append(SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=v + rng.normal(size=v.shape) * se,
                                        stderr=se, measured=theta <= 150.0, model_stderr=None))
        t0 = time.perf_counter()
        f = fit_material(rows, eta=1.44, g=0.5, mode=mode)
        times.append(time.perf_counter() - t0)
        fs, fa = np.array(f.sigma_s_prime_per_mm), np.array(f.sigma_a_per_mm)
        errs.append(np.concatenate([np.abs(fs / ssp - 1), np.abs(fa / sa - 1)]))
        z.append(np.concatenate([(fs - ssp) / np.array(f.sigma_s_prime_stderr), (fa - sa) / np.array(f.sigma_a_stderr)]))
    z, errs = np.abs(np.array(z)), np.array(errs)
    return {"draws": draws, "fit_s_median": float(np.median(times)), "err_rel_median": float(np.median(errs)),
            "err_rel_max": float(errs.max()), "within_2_sigma": float(np.mean(z < 2)), "z_max": float(z.max())}


def mc_rows(medium: str, folders) -> dict:
    from acquire.sim.mctable import radius_key, read_tables, table_path
    out, header = {}, None
    for folder in folders:
        path = table_path(medium, folder)
        if not path.exists():
            continue
        h, arrays = read_tables(path)
        header = header or h
        n = h["bins"]["n_theta"]
        theta = (np.arange(n) + 0.5) * 180.0 / n
        for r in h["radii_mm"]:
            k = radius_key(r)
            v = np.stack([arrays[f"{k}_c{c}_phi0"] for c in range(3)], axis=1).astype(np.float64)
            se = np.stack([arrays[f"{k}_c{c}_phi0_se"] for c in range(3)], axis=1).astype(np.float64)
            out[float(r)] = SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=v, stderr=se,
                                            measured=np.ones(n, bool), model_stderr=None)
    return header, out


def mc_case(medium: str, header, rows: dict, fit_radii, predict_radii) -> dict:
    from calibrate.material import fit_material
    from lut.extend import model_error_rel

    fit = [rows[r] for r in fit_radii]
    t0 = time.perf_counter()
    f = fit_material(fit, eta=header["eta"], g=header["g"])
    seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    fc = fit_material(fit, eta=header["eta"], g=header["g"], mode="curvature")
    seconds_c = time.perf_counter() - t0
    r_top = min(fit_radii)
    top = rows[r_top].values
    theta = rows[r_top].theta_deg
    preds = {}
    for r in predict_radii:
        if r not in rows:
            continue
        truth = rows[r].values
        d, _ = f.delta_rows([1.0 / r], 1.0 / r_top, theta)
        dc, _ = fc.delta_rows([1.0 / r], 1.0 / r_top, theta)
        preds[r] = {"raw": float(rel_rms(f.predict(r, theta), truth).max()),
                    "anchored": float(rel_rms(np.maximum(top + d[0], 0.0), truth).max()),
                    "curvature": float(rel_rms(np.maximum(top + dc[0], 0.0), truth).max()),
                    "clamp": float(rel_rms(top, truth).max()),
                    "stated": float(model_error_rel(1.0 / r - 1.0 / r_top))}
    return {"fit_s": seconds, "fit_curvature_s": seconds_c, "chi2_curvature": fc.chi2_reduced,
            "ld_curvature_mm": list(fc.diffusion_length_mm), "mfp_curvature_mm": list(fc.transport_mfp_mm),
            "chi2": f.chi2_reduced, "worst_row_rel": max(x.rel_rms for x in f.rows),
            "ld_mm": list(f.diffusion_length_mm), "mfp_mm": list(f.transport_mfp_mm),
            "ssp": list(f.sigma_s_prime_per_mm), "sa": list(f.sigma_a_per_mm),
            "truth_ssp": header["sigma_s_prime_per_mm"], "truth_sa": header["sigma_a_per_mm"], "predicted": preds}


def coverage(header, rows: dict, fit_radii, radii) -> dict:
    """lut_sigma against truth in the cells from the material: the LUT built from the MC rows of ``fit_radii``
    (as calibrate's rows: theta bins, MC stderr), one row at kappa = 1 / r extended by lut.extend with the
    curvature fit; per r the fraction of strong cells (truth >= 5 % of its channel's maximum) within 2 and 1
    sigma, and the same for today's held row with its own sigma."""
    from calibrate.material import fit_material
    from lut.build import ProfileRow, build_lut
    from lut.extend import extend_with_material

    prow = [ProfileRow(1.0 / r, rows[r].theta_deg, rows[r].values, rows[r].stderr, np.ones(rows[r].theta_deg.size, bool),
                       (0.0, 180.0)) for r in fit_radii]
    f = fit_material([rows[r] for r in fit_radii], eta=header["eta"], g=header["g"], mode="curvature")
    out = {}
    for r in radii:
        if r not in rows:
            continue
        k = 1.0 / r
        b = build_lut(prow, width=90, height=1, kappa_min_per_mm=k - 1e-5, kappa_max_per_mm=k + 1e-5, gray=False,
                      anchor_eta=header["eta"])
        e = extend_with_material(b, f.delta_rows)
        th = np.degrees(e.lut.theta_centres_rad())
        truth = np.stack([np.interp(th, rows[r].theta_deg, rows[r].values[:, c]) for c in range(3)], axis=1) \
            / e.anchor_amplitude
        strong = truth >= 0.05 * truth.max(axis=0)
        z = (np.abs(e.lut.values[0] - truth) / e.sigma[0])[strong]
        zh = (np.abs(b.lut.values[0] - truth) / b.sigma[0])[strong]
        out[r] = {"within_2": float(np.mean(z < 2)), "within_1": float(np.mean(z < 1)),
                  "held_within_2": float(np.mean(zh < 2)),
                  "sigma_rel_median": float(np.median((e.sigma[0] / np.maximum(e.lut.values[0], 1e-12))[strong])),
                  "held_sigma_rel_median": float(np.median((b.sigma[0] / np.maximum(b.lut.values[0], 1e-12))[strong]))}
    return out


def make_small_tables(media, folder: Path) -> None:
    from acquire.sim.mctable import read_tables, table_path
    for m in media:
        path = table_path(m, folder)
        if path.exists() and all(r in read_tables(path)[0]["radii_mm"] for r in SMALL_RADII):
            continue
        print(f"  making the {m} tables at {', '.join(f'{r:g}' for r in SMALL_RADII)} mm into {folder} ...", flush=True)
        subprocess.run([sys.executable, str(bc.ROOT / "tools" / "make_mc_tables.py"), "--medium", m, "--radii",
                        *[f"{r:g}" for r in SMALL_RADII], "--photons", "100000", "--slab-photons", "2000",
                        "--out", str(folder)], check=True, stdout=subprocess.DEVNULL)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--media", default="wax,wax_forward,skin1")
    ap.add_argument("--no-generate", action="store_true", help="leave out the 10, 8, 5 mm spheres unless already made")
    args = ap.parse_args(argv)
    media = [m for m in args.media.split(",") if m]
    bc.print_header("bench_material: the material fit and the LUT above the spheres")
    print("\n1. same-model truth (the dipole's own rows, 1 % noise, 8 spheres 15-50 mm, 10 draws)")
    sm = {}
    for mode in ("global", "curvature"):
        sm[mode] = r = same_model(mode=mode)
        print(f"  mode {mode:<10} fit {r['fit_s_median']:.2f} s (median); sigma_s', sigma_a error median "
              f"{100 * r['err_rel_median']:.2f} %, max {100 * r['err_rel_max']:.2f} %; truth within 2 stated sigma in "
              f"{100 * r['within_2_sigma']:.0f} % of {6 * r['draws']} cases (max |z| {r['z_max']:.2f})")
    small = bc.out_dir() / "mc_small"
    if not args.no_generate:
        make_small_tables(media, small)
    out = {"same_model": sm, "mc": {}}
    print("\n2. Monte Carlo truth: relative RMS of the worst channel at radii outside the fit")
    print(f"  {'medium':<12}{'fit on':<10}{'fit s':>12}{'chi2':>12}{'worst row':>10}   {'r mm':>5}"
          f"{'raw':>8}{'anchored':>10}{'LUT':>8}{'clamp':>8}{'stated':>8}")
    print(f"  {'':<22}{'glob/curv':>12}{'glob/curv':>12}{'(glob)':>10}   {'':>5}{'(glob)':>8}{'(glob)':>10}"
          f"{'(curv)':>8}{'(today)':>8}{'(LUT)':>8}")
    for m in media:
        header, rows = mc_rows(m, [None, small])
        if header is None:
            print(f"  {m}: no tables")
            continue
        for label, fit_radii, pred in (("20-50", (20, 25, 27, 30, 35, 40, 45, 50), (15, 12)),
                                       ("15-50", (15, 20, 25, 30, 35, 40, 45, 50), (12,) + SMALL_RADII)):
            res = mc_case(m, header, rows, [float(r) for r in fit_radii], [float(r) for r in pred])
            out["mc"][f"{m}/{label}"] = res
            first = True
            for r, p in res["predicted"].items():
                times = f"{res['fit_s']:.2f}/{res['fit_curvature_s']:.2f}"
                chis = f"{res['chi2']:.0f}/{res['chi2_curvature']:.0f}"
                lead = (f"  {m:<12}{label:<10}{times:>12}{chis:>12}{100 * res['worst_row_rel']:>9.1f}%"
                        if first else " " * 57)
                print(f"{lead}   {r:>5g}{100 * p['raw']:>7.1f}%{100 * p['anchored']:>9.1f}%{100 * p['curvature']:>7.1f}%"
                      f"{100 * p['clamp']:>7.1f}%{100 * p['stated']:>7.1f}%")
                first = False
            print(" " * 14 + f"curvature fit: ld {np.round(res['ld_curvature_mm'], 2).tolist()} mm, mfp "
                  f"{np.round(res['mfp_curvature_mm'], 2).tolist()} mm")
            print(" " * 14 + f"global fit: ld {np.round(res['ld_mm'], 2).tolist()} mm, mfp {np.round(res['mfp_mm'], 2).tolist()} mm; "
                  f"sigma_s' {np.round(res['ssp'], 3).tolist()} (simulated {np.round(res['truth_ssp'], 3).tolist()}), "
                  f"sigma_a {np.round(res['sa'], 4).tolist()} (simulated {np.round(res['truth_sa'], 4).tolist()}) /mm")
    print("\n3. lut_sigma against MC truth in the cells from the material (fit 15-50 mm; strong cells within 2 / 1"
          " sigma, and the median sigma / value), beside the held row with its own sigma")
    out["coverage"] = {}
    for m in media:
        header, rows = mc_rows(m, [None, small])
        if header is None:
            continue
        cov = coverage(header, rows, [float(r) for r in (15, 20, 25, 30, 35, 40, 45, 50)], (12.0,) + SMALL_RADII)
        out["coverage"][m] = cov
        print(f"  {m:<12}" + "   ".join(f"{r:g} mm {100 * c['within_2']:.0f}/{100 * c['within_1']:.0f} % "
                                         f"(held {100 * c['held_within_2']:.0f} %)" for r, c in cov.items()))
        print(f"  {'':<12}" + "   ".join(f"sigma/value {100 * c['sigma_rel_median']:.0f} % (held "
                                         f"{100 * c['held_sigma_rel_median']:.0f} %)" for r, c in cov.items()))
    path = bc.write_json("bench_material.json", out)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
