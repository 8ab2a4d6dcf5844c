"""The material fit with the Monte Carlo forward model (calibrate.material, forward "mc"): error and time side by side.

    .venv/bin/python bench/bench_material_mc.py [--media wax,wax_forward,skin1] [--draws 0,4,8,16] [--pipeline]

Truth: independent Monte Carlo runs. The fit reads the committed rig tables' phi = 0 rows of the 15-50 mm
spheres (acquire/sim/mc_tables); its rows at 3, 5, 8, 10 mm are checked against tests/data/mc_small_rows.npz
(tools/make_mc_truth_rows.py, other seeds) and at 12 mm against the tables' own 12 mm row; its parameters
against the medium's (acquire/sim/media.py). Per medium and number of bootstrap draws of the surrogate's
node noise (the setting that trades time for an honest uncertainty), told the truth's g and eta: fit seconds,
the parameters' largest |z| and worst relative error, the worst channel's relative RMS at each radius (bins
>= 1 % of the channel's maximum) beside the truth's own noise, and how often the truth lies within 2 stated
sigma (the row's sigma_fit and sigma_model with the truth's SE, bins >= 5 % of the maximum). Then the same
with g chosen by the rows (eta given; the candidates they do not tell apart kept together,
calibrate.material.CANDIDATES_TOLD_APART), and the dipole forward model on the same rows (the LUT's old
way, anchored on the 15 mm row). ``--pipeline``: the same for the rows calibrate made of the Monte Carlo
sessions of bench/bench_mc_accuracy.py (640 px, one light and a 5-angle sweep) and bench/bench_geometry.py
--coverage (held out: another seed, 640 and 1920 px, one light), when they are in bench/out/ (calibrated with
--channels rgb into bench/out/mat_mc_cal_*), with g and eta as calibrate --material chooses them.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_common as bc  # noqa: E402
import numpy as np  # noqa: E402

SMALL = (3.0, 5.0, 8.0, 10.0)
TARGET = {3.0: 0.05, 5.0: 0.04, 8.0: 0.03, 10.0: 0.03}
FIT_RADII = (15, 20, 25, 30, 35, 40, 45, 50)


def rel_rms(pred, truth, floor=0.01):
    sel = truth >= floor * truth.max(axis=0)
    return np.array([math.sqrt(np.mean((pred[:, c] - truth[:, c])[sel[:, c]] ** 2) / np.mean(truth[sel[:, c], c] ** 2))
                     for c in range(truth.shape[1])])


def truth_rows(medium: str):
    from acquire.sim.mctable import radius_key, read_tables, table_path
    from core.mcsurrogate import read
    header, arrays = read_tables(table_path(medium))
    out = {}
    for r in (12.0,) + tuple(float(x) for x in FIT_RADII):
        k = radius_key(r)
        out[r] = (np.stack([arrays[f"{k}_c{c}_phi0"] for c in range(3)], axis=1),
                  np.stack([arrays[f"{k}_c{c}_phi0_se"] for c in range(3)], axis=1))
    _, small = read(bc.ROOT / "tests" / "data" / "mc_small_rows.npz", format="cdrf-mc-rows/1")
    for r in SMALL:
        out[r] = (np.stack([small[f"{medium}_r{r:g}_c{c}_phi0"] for c in range(3)], axis=1),
                  np.stack([small[f"{medium}_r{r:g}_c{c}_phi0_se"] for c in range(3)], axis=1))
    return header, out


def as_rows(truth, radii):
    from types import SimpleNamespace
    theta = (np.arange(45) + 0.5) * 4.0
    return [SimpleNamespace(kappa_per_mm=1.0 / r, theta_deg=theta, values=truth[float(r)][0], stderr=truth[float(r)][1],
                            measured=np.ones(45, bool), model_stderr=None) for r in radii]


def case(header, truth, rows, *, draws: int, scale: float = 1.0, given: str = "g, eta", view_falloff=None) -> dict:
    """One fit and its figures. ``given``: what the fit is told of the medium, "g, eta" (the truth's: the
    fit's accuracy when both are known), "eta" (g chosen by the rows, the candidates they do not tell apart
    kept together) or "calibrate" (what calibrate --material does: eta from the calibration's Fresnel view
    fit ``view_falloff``, app.calibrate_job.fit_rows_material)."""
    from app.calibrate_job import fit_rows_material
    from calibrate.material import fit_material
    s, a = np.array(header["sigma_s_prime_per_mm"]), np.array(header["sigma_a_per_mm"])
    ld_t, mfp_t = 1.0 / np.sqrt(3.0 * a * (s + a)), 1.0 / (s + a)
    t0 = time.perf_counter()
    if given == "calibrate":
        f = fit_rows_material(rows, view_falloff)
    else:
        f = fit_material(rows, forward="mc", g=header["g"] if given == "g, eta" else None, eta=header["eta"], draws=draws)
    sec = time.perf_counter() - t0
    z = np.concatenate([(np.array(f.diffusion_length_mm) - ld_t) / np.array(f.diffusion_length_stderr),
                        (np.array(f.transport_mfp_mm) - mfp_t) / np.array(f.transport_mfp_stderr)])
    rel = np.concatenate([np.array(f.diffusion_length_mm) / ld_t - 1, np.array(f.transport_mfp_mm) / mfp_t - 1])
    theta = rows[0].theta_deg
    per = {}
    for r in (12.0,) + SMALL:
        tv, tse = truth[r]
        tv_i = np.stack([np.interp(theta, (np.arange(45) + 0.5) * 4.0, tv[:, c]) for c in range(3)], axis=1)
        tse_i = np.stack([np.interp(theta, (np.arange(45) + 0.5) * 4.0, tse[:, c]) for c in range(3)], axis=1)
        p, sf, sm = f.row_uncertainty(r, theta)
        p, sf, sm = p * scale, sf * scale, sm * scale
        sig = np.sqrt(sf ** 2 + sm ** 2 + tse_i ** 2)
        strong = tv_i >= 0.05 * tv_i.max(axis=0)
        per[r] = {"err": float(rel_rms(p, tv_i).max()), "noise": float(rel_rms(tv_i + tse_i, tv_i).max()),
                  "within_2": float(np.mean((np.abs(p - tv_i) / sig)[strong] <= 2.0))}
    return {"seconds": sec, "z_max": float(np.abs(z).max()), "z_within_2": float(np.mean(np.abs(z) <= 2)),
            "rel_max": float(np.abs(rel).max()), "chi2": f.chi2_reduced, "rows": per, "g": f.g, "eta": f.eta,
            "equivalent": [(e.g, e.eta) for e in f.equivalent],
            "ld": list(f.diffusion_length_mm), "mfp": list(f.transport_mfp_mm)}


def dipole_case(header, truth, rows) -> dict:
    from calibrate.material import fit_material
    f = fit_material(rows, eta=header["eta"], g=header["g"], mode="curvature")
    theta = rows[0].theta_deg
    top = rows[0].values
    out = {}
    for r in (12.0,) + SMALL:
        d, _ = f.delta_rows([1.0 / r], 1.0 / 15.0, theta)
        out[r] = float(rel_rms(np.maximum(top + d[0], 0.0), truth[r][0]).max())
    return out


#: the one-light Monte Carlo sessions calibrate's rows come from: bench_mc_accuracy.py's (8 spheres, 640 px;
#: calibrate.material.CALIBRATED_ROWS_FLOOR is set on these) and, held out, bench_geometry.py --coverage's
#: (another seed, 6 spheres, 640 and 1920 px)
PIPELINE_SESSIONS = {"set": "mc_acc_{m}_single", "held out 640 px": "geomcov_{m}_s7",
                     "held out 1920 px": "geomcov_{m}_1920_s7", "sweep": "mc_acc_{m}_sweep"}


def pipeline_rows(medium: str, session: str | None = None):
    """Rows calibrate made of the MC session (rgb), and the calibration they came from."""
    from lut.calibration import read_calibration
    name = session or f"mc_acc_{medium}_single"
    sess = bc.out_dir() / name
    if not (sess / "session.toml").exists():
        return None, None
    cal_dir = bc.out_dir() / (f"mat_mc_cal_{medium}" if session is None or name == f"mc_acc_{medium}_single"
                              else f"mat_mc_cal_{name}")
    if not (cal_dir / "profiles.csv").exists():
        subprocess.run([sys.executable, "-m", "app.calibrate_cli", str(sess), "--channels", "rgb", "--out", str(cal_dir)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=bc.ROOT)
    cal = read_calibration(cal_dir, channels="rgb")
    return [r for r in cal.rows if r.kappa_per_mm > 0], cal


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--media", default="wax,wax_forward,skin1")
    ap.add_argument("--draws", default="0,4,8,16")
    ap.add_argument("--pipeline", action="store_true")
    args = ap.parse_args(argv)
    media = [m for m in args.media.split(",") if m]
    draws = [int(d) for d in args.draws.split(",")]
    bc.print_header("bench_material_mc: the Monte Carlo forward model of the material fit")
    out = {}
    print("\nfit on the 15-50 mm truth rows; worst channel relative RMS at each radius (truth's own noise in brackets;"
          " issue 17's targets 5/4/3/3 % at 3/5/8/10 mm); within 2 sigma: strong bins")
    for m in media:
        header, truth = truth_rows(m)
        rows = as_rows(truth, FIT_RADII)
        dip = dipole_case(header, truth, rows)
        for d in draws:
            res = case(header, truth, rows, draws=d)
            out[f"{m}/draws{d}"] = res
            cells = "  ".join(f"{r:g}mm {100 * v['err']:.1f}% ({100 * v['noise']:.1f}) {100 * v['within_2']:.0f}%"
                              for r, v in res["rows"].items())
            print(f"  {m:<12} draws {d:>2}: {res['seconds']:5.1f} s, chi2 {res['chi2']:.2f}, parameters |z| <= "
                  f"{res['z_max']:.2f} ({100 * res['z_within_2']:.0f} % within 2), worst {100 * res['rel_max']:.1f} %; {cells}")
        res = case(header, truth, rows, draws=8, given="eta")
        out[f"{m}/g_from_rows"] = res
        cells = "  ".join(f"{r:g}mm {100 * v['err']:.1f}% {100 * v['within_2']:.0f}%" for r, v in res["rows"].items())
        eq = "".join(f" + g {g:g}" for g, _ in res["equivalent"])
        print(f"  {m:<12} g from the rows (g {res['g']:g}{eq}): {res['seconds']:5.1f} s, parameters "
              f"{round(res['z_within_2'] * 6)}/6 within 2, worst {100 * res['rel_max']:.1f} %; {cells}")
        print(f"  {m:<12} dipole (curvature fit, anchored on 15 mm): "
              + "  ".join(f"{r:g}mm {100 * v:.1f}%" for r, v in dip.items()))
    if args.pipeline:
        print("\nthrough calibrate (--channels rgb; g and eta as calibrate --material chooses them: eta the surrogate's "
              "nearest the Fresnel view fit's, g from the rows; one global scale to the truth's units); sessions: "
              "bench_mc_accuracy's one light (set) and sweep, bench_geometry --coverage's one light (held out)")
        tally = {}
        for m in media:
            header, truth = truth_rows(m)
            for label, pattern in PIPELINE_SESSIONS.items():
                name = pattern.format(m=m)
                rows, cal = pipeline_rows(m, name)
                if rows is None:
                    print(f"  {m:<12} {label}: no session {name} in bench/out (run bench/bench_mc_accuracy.py, "
                          "bench/bench_geometry.py --coverage)")
                    continue
                theta = rows[0].theta_deg
                num = den = 0.0
                for r in rows:
                    tv = np.stack([np.interp(theta, (np.arange(45) + 0.5) * 4.0,
                                             truth[round(1 / r.kappa_per_mm)][0][:, c]) for c in range(3)], axis=1)
                    num += float(np.sum(tv[r.measured] * r.values[r.measured]))
                    den += float(np.sum(r.values[r.measured] ** 2))
                res = case(header, truth, rows, draws=8, scale=num / den, given="calibrate", view_falloff=cal.view_falloff)
                out[f"{m}/pipeline" if label == "set" else f"{m}/pipeline/{name}"] = res
                k = label if label in ("set", "sweep") else "held out"
                tally.setdefault(k, []).append((round(res["z_within_2"] * 6), 6))
                cells = "  ".join(f"{r:g}mm {100 * v['err']:.1f}% {100 * v['within_2']:.0f}%" for r, v in res["rows"].items())
                eq = "".join(f"+{g:g}" for g, _ in res["equivalent"])
                print(f"  {m:<12} {label:<16} g {res['g']:g}{eq:<4} eta {res['eta']:.2f} {res['seconds']:5.1f} s, chi2 "
                      f"{res['chi2']:.2f}, parameters |z| <= {res['z_max']:.1f} ({round(res['z_within_2'] * 6)}/6 within 2), "
                      f"worst {100 * res['rel_max']:.1f} %; {cells}")
        for k, v in tally.items():
            print(f"  parameters within 2 sigma, {k}: {sum(a for a, _ in v)} of {sum(b for _, b in v)}")
    path = bc.write_json("bench_material_mc.json", out)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
