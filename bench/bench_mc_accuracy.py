"""Today's calibrate on Monte Carlo physics: error against the MC truth, per medium (benchmark, not a test).

    .venv/bin/python bench/bench_mc_accuracy.py [--media wax,wax_forward] [--setups single,sweep] [--regenerate]

For each medium with tables in ``acquire/sim/mc_tables/`` (made by ``tools/make_mc_tables.py``):
a simulated session (640 px, the 8 radii 15-50 mm, one dark frame, exposure 0.25 s, physics
"mc") with a single light at 90 deg (``single``) and with a 5-angle sweep 30-150 deg (``sweep``; skin1's at 0.25 + 1 s, ``BRACKETS_S``),
generated once into ``bench/out/mc_acc_<medium>_<setup>/``; then ``calibrate_session`` with its
defaults and ``build_products``. Printed per medium and setup, with the run time:

- measured rows: ``acquire.sim.truth.row_errors`` (relative RMS where the truth is >= 5 % of the
  row's maximum, ``region="significant"``; one global scale), worst and mean, and worst over each
  row's measured theta range (``region="measured"``);
- interpolated rows (18, 27 mm) and flat-limit rows (60, 500 mm): the calibrated continuous LUT
  (``lut.build.lut_function`` on the calibrated rows, the same anchor) at kappa = 1 / r against
  the MC truth (independent runs of 1.2M photons, ``PRECISE_ROWS``, not the rig tables' rows in truth.json),
  with the global scale of the measured rows;
- coverage (``cover %``): the fraction of strong LUT cells (truth >= 5 % of its row maximum; 181 x 64,
  kappa 0-0.07 / mm) where |LUT - truth| <= 2 sqrt(lut_sigma^2 + SE_truth^2), after one least-squares
  scale: the truth carries its own Monte Carlo standard error (the tables' SE, propagated by the same
  builder on all 13 MC truth rows, measured everywhere); ``(px)`` the same with lut_sigma's pixel term
  alone; ``med sig %`` the median lut_sigma / value over the strong cells (and the pixel term's): a
  coverage is worth only as much as the sigma is small;
- geometry: worst sphere-centre error (mm) and beta error (deg) against truth.json;
- ``MC SE``: the truth's own noise, the worst row's RMS relative standard error (gray, where the
  truth is >= 5 % of its maximum), from the table file: row errors near it are not the calibration's.

The MC truth rows carry their own Monte Carlo standard error (tools/make_mc_tables.py prints it);
errors of the order of that SE are not the calibration's.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_common as bc  # noqa: E402
import numpy as np  # noqa: E402

RADII_MM = (50, 45, 40, 35, 30, 25, 20, 15)
SETUPS = {"single": (90.0,), "sweep": (30.0, 60.0, 90.0, 120.0, 150.0)}
#: exposures per setup, and per (medium, setup) where one exposure is not enough. skin1's sweep at 0.25 s alone was
#: refused ("the 35 mm sphere lit from 150 deg is too dark ... lengthen the exposure": its rough outline had taken
#: the crescent's inner side, fixed in calibrate.silhouette._ransac_circle); it now calibrates at 0.25 s (coverage
#: 86.8 %, median sigma 3.7 %, centre 0.41 mm) and better at 0.25 + 1 s (89.5 %, 3.7 %, 0.44 mm), where a group
#: whose pick shows too few edge points is fitted on its other exposure (calibrate.steps.silhouette_frames).
#: A second exposure changed nothing on wax and wax_forward (coverage 95.4 / 92.9 % against 95.7 / 92.7 % with
#: one), so their sweeps keep one.
EXPOSURES_S = {"single": (0.25,), "sweep": (0.25,)}
BRACKETS_S = {("skin1", "sweep"): (0.25, 1.0)}


#: independent Monte Carlo runs of the rows no sphere photographs (18, 27, 60, 500 mm; 1.2M photons a channel, other
#: seeds: tools/make_mc_truth_rows.py --radii 18 27 60 500 --seed 29 --out tests/data/mc_extra_rows.npz). The rig
#: tables' own rows there hold 200-300k photons, whose 0.5-1.3 % RMS noise had been read as the calibration's error
#: (the g = 0.8 wax's 18 mm sweep row: 2.17 % against the table's row, 1.44 % against these; its 500 mm row 3.20 %
#: and 2.40 %; the wax's 500 mm row 2.30 % and 2.46 %).
PRECISE_ROWS = bc.ROOT / "tests" / "data" / "mc_extra_rows.npz"


def truth_row(truth: dict, radius_mm: float) -> tuple[np.ndarray, str]:
    """The gray truth row L(theta, phi = 0) of ``radius_mm`` on truth.json's theta grid and in its units, and where
    it came from: :data:`PRECISE_ROWS` where that file holds the medium and radius (the channels' mean, scaled by
    the constant that takes the rig table's row to truth.json's), else truth.json's own row (the rig table's)."""
    from acquire.sim.mctable import truth_rows
    from core.mcsurrogate import read

    row = next(x for x in list(truth["rows"]) + list(truth["spheres"]) if abs(x["radius_mm"] - radius_mm) < 1e-9)
    own = np.asarray(row["profile_phi0"]["gray"], dtype=np.float64)
    medium = truth.get("medium")
    if not medium or not PRECISE_ROWS.exists():
        return own, "rig table"
    _, arrays = read(PRECISE_ROWS, format="cdrf-mc-rows/1")
    keys = [f"{medium}_r{radius_mm:g}_c{c}_phi0" for c in range(3)]
    if not all(k in arrays for k in keys):
        return own, "rig table"
    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    _, (table,) = truth_rows(medium, [radius_mm])
    tab = np.interp(tt, table.theta_deg, table.values.mean(axis=1))
    scale = float(np.sum(own * tab) / np.sum(tab * tab))
    return scale * np.interp(tt, table.theta_deg, np.mean([arrays[k] for k in keys], axis=0)), "1.2M-photon runs"


def exposures_for(medium: str, setup: str) -> tuple:
    """The exposures (s) a medium's setup is generated with."""
    return BRACKETS_S.get((medium, setup), EXPOSURES_S[setup])


SEED = 2031
WIDTH_PX = 640
LUT_SIZE = (181, 64)


def generate(folder: Path, medium: str, angles_deg, exposures_s=(0.25,)) -> float:
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    t0 = time.perf_counter()
    tmp = folder.with_name(folder.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    s = plan_session(tmp, name=folder.name, radii_mm=RADII_MM, darks=1, exposures_s=tuple(exposures_s),
                     light_angles_deg=None if tuple(angles_deg) == (90.0,) else list(angles_deg))
    write_session(s)
    s = read_session(tmp)
    res = run_capture(make_sim_rig(s, SimConfig(width_px=WIDTH_PX, seed=SEED, physics="mc", mc_medium=medium)), s)
    if res.status != "complete":
        raise RuntimeError(f"capture ended {res.status}")
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    return time.perf_counter() - t0


def _rel_rms(got, true):
    m = true >= 0.05 * true.max()
    return float(np.sqrt(np.mean((got[m] - true[m]) ** 2) / np.mean(true[m] ** 2)))


def truth_lut(truth: dict, width: int, height: int):
    """The truth LUT (values, standard error) on the LUT's cells: the same builder on all 13 MC truth rows,
    measured everywhere, each row's stderr its Monte Carlo SE (the table's relative SE of the channel mean,
    on the truth's theta grid), propagated by the builder's pixel term."""
    from acquire.sim.mctable import radius_key, read_tables, table_path
    from lut.build import ProfileRow, build_lut

    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    _, arrays = read_tables(table_path(truth["medium"]))
    rows = []
    for sp in list(truth["spheres"]) + list(truth.get("rows", [])):
        v = np.asarray(sp["profile_phi0"]["gray"], dtype=np.float64)
        key = radius_key(sp["radius_mm"])
        mean = np.mean([arrays[f"{key}_c{c}_phi0"] for c in range(3)], axis=0)
        se = np.sqrt(np.sum([arrays[f"{key}_c{c}_phi0_se"] ** 2 for c in range(3)], axis=0)) / 3
        tb = (np.arange(mean.size) + 0.5) * 180.0 / mean.size
        se_t = np.interp(tt, tb, se / np.maximum(mean, 1e-300)) * v
        rows.append(ProfileRow(1.0 / sp["radius_mm"], tt, v[:, None], se_t[:, None], np.ones(tt.size, bool),
                               (0.0, 180.0)))
    b = build_lut(rows, width=width, height=height)
    return b.lut.values[..., 0].astype(np.float64), b.sigma_terms["pixel"][..., 0].astype(np.float64)


def coverage(truth: dict, built) -> dict:
    """The share of strong cells (truth >= 5 % of its row's maximum) where |k LUT - truth| <= 2 sqrt((k sigma)^2
    + SE_truth^2), k the one least-squares scale; also without the truth's SE, with the pixel term alone, and the
    median relative sigma (sigma / value over the strong cells), total and pixel-only."""
    h, w = built.lut.values.shape[:2]
    ref, se = truth_lut(truth, w, h)
    got = built.lut.values[..., 0].astype(np.float64)
    strong = ref >= 0.05 * ref.max(axis=1, keepdims=True)
    k = float(np.sum(ref[strong] * got[strong]) / np.sum(got[strong] ** 2))
    err = np.abs(k * got - ref)[strong]
    out = {}
    for name, sig in (("total", built.sigma[..., 0]), ("pixel", built.sigma_terms["pixel"][..., 0])):
        sig = k * np.asarray(sig, dtype=np.float64)[strong]
        out[name] = float(np.mean(err <= 2.0 * np.sqrt(sig ** 2 + se[strong] ** 2)))
        if name == "total":
            out["total_no_truth_se"] = float(np.mean(err <= 2.0 * sig))
        rel = sig / np.maximum(k * got[strong], 1e-300)
        out["median_sigma_rel" if name == "total" else "median_pixel_rel"] = float(np.median(rel))
    return out


def evaluate(folder: Path) -> dict:
    from acquire.sim.truth import row_errors
    from calibrate.pipeline import calibrate_session
    from lut.build import anchor_eta_from, lut_function
    from app.calibrate_job import build_products, flat_shape_of, profile_rows

    truth = json.loads((folder / "truth.json").read_text())
    t0 = time.perf_counter()
    result = calibrate_session(folder)
    t1 = time.perf_counter()
    products = build_products(result, width=LUT_SIZE[0], height=LUT_SIZE[1])
    t2 = time.perf_counter()
    sig_rows = row_errors(truth, result, region="significant")
    meas_rows = row_errors(truth, result, region="measured")
    # the global scale of the measured rows (as row_errors computes it), to judge the other rows
    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    num = den = 0.0
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        true = np.interp(s.profile.theta_deg, tt, t["profile_phi0"]["gray"])
        m = true >= 0.05 * true.max()
        e = s.profile.corrected[m, 0]
        num += float(np.dot(true[m], e))
        den += float(np.dot(e, e))
    k = num / den
    vf = dict(result.falloff.params)
    f = lut_function(profile_rows(result), anchor_eta=anchor_eta_from(vf), flat_shape=flat_shape_of(result))
    amp = float(np.ravel(f.amplitude)[0])
    extra = {}
    for row in truth.get("rows", []):
        r = row["radius_mm"]
        got = f.raw(tt, [1.0 / r])[0, :, 0] * amp * k
        extra[r] = _rel_rms(got, truth_row(truth, r)[0])
    # coverage of lut_sigma on the truth LUT, the truth's own Monte Carlo SE included
    cov = coverage(truth, products.built)
    # geometry
    centre_err, beta_err = [], []
    for s in result.spheres:
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        centre_err.append(float(np.linalg.norm(np.asarray(s.fit.centre_mm) - np.asarray(t["centre_mm"]))))
        beta_err.append(abs(float(np.degrees(s.fit.beta_rad)) - t["beta_deg"]))
    # the truth's own Monte Carlo noise: RMS relative standard error of each gray row (where >= 5 % of max)
    from acquire.sim.mctable import radius_key, read_tables, table_path
    _, arrays = read_tables(table_path(truth["medium"]))
    noise = {}
    for sp in truth["spheres"]:
        key = radius_key(sp["radius_mm"])
        row = np.mean([arrays[f"{key}_c{c}_phi0"] for c in range(3)], axis=0)
        se = np.sqrt(np.sum([arrays[f"{key}_c{c}_phi0_se"] ** 2 for c in range(3)], axis=0)) / 3
        m = row >= 0.05 * row.max()
        noise[sp["id"]] = float(np.sqrt(np.mean(se[m] ** 2) / np.mean(row[m] ** 2)))
    return {"rows_significant": sig_rows, "truth_noise": noise, "rows_measured": meas_rows, "extra_rows": extra, "coverage_2sigma": cov["total"], "coverage_2sigma_no_truth_se": cov["total_no_truth_se"],
            "coverage_2sigma_pixel_only": cov["pixel"], "median_sigma_rel": cov["median_sigma_rel"],
            "median_sigma_rel_pixel_only": cov["median_pixel_rel"],
            "centre_err_mm_max": max(centre_err), "beta_err_deg_max": max(beta_err),
            "calibrate_s": t1 - t0, "lut_s": t2 - t1}


def _exposures(folder: Path) -> set:
    """The light shots' exposures (s) of a generated session (a folder made with other exposures is made again)."""
    from acquire.session import read_session

    return {sh.exposure_s for sh in read_session(folder).shots if sh.kind == "light"}


def main(argv=None) -> int:
    from core.errors import UserError
    from acquire.sim.mctable import TABLE_DIR

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--media", default=None, help="comma-separated (default: every medium with a table)")
    ap.add_argument("--setups", default="single,sweep")
    ap.add_argument("--regenerate", action="store_true")
    args = ap.parse_args(argv)
    media = args.media.split(",") if args.media else sorted(p.stem for p in TABLE_DIR.glob("*.npz"))
    print(f"# bench_mc_accuracy  {bc.cpu_name()}  commit {bc.git_revision()}  {WIDTH_PX} px, radii {RADII_MM}")
    print("# rows: relative RMS where truth >= 5 % of the row max, one global scale; cover: strong LUT cells "
          "with |LUT - truth| <= 2 sqrt(lut_sigma^2 + SE_truth^2) (px: the pixel term alone); med sig: median "
          "lut_sigma / value")
    hdr = (f"{'medium':<12}{'setup':<8}{'MC SE %':>8}{'worst %':>8}{'mean %':>8}{'meas. worst %':>14}{'18/27 mm %':>12}"
           f"{'60/500 mm %':>13}{'cover %':>9}{'(px)':>6}{'med sig %':>10}{'(px)':>6}{'centre mm':>10}{'beta deg':>9}{'gen s':>7}{'calib s':>8}{'lut s':>6}")
    print(hdr)
    out = {}
    for med in media:
        for setup in args.setups.split(","):
            folder = bc.out_dir() / f"mc_acc_{med}_{setup}"
            gen_s = 0.0
            if args.regenerate or not (folder / "truth.json").exists() or _exposures(folder) != set(exposures_for(med, setup)):
                gen_s = generate(folder, med, SETUPS[setup], exposures_for(med, setup))
            try:
                r = evaluate(folder)
            except UserError as exc:                     # a finding, not a crash: print it in the table
                print(f"{med:<12}{setup:<8}calibrate failed: {exc.message().splitlines()[0]}", flush=True)
                out[f"{med}/{setup}"] = {"error": exc.message()}
                continue
            out[f"{med}/{setup}"] = r
            sig = list(r["rows_significant"].values())
            ex = r["extra_rows"]
            print(f"{med:<12}{setup:<8}{100 * max(r['truth_noise'].values()):>8.2f}{100 * max(sig):>8.2f}{100 * np.mean(sig):>8.2f}"
                  f"{100 * max(r['rows_measured'].values()):>14.2f}"
                  f"{100 * ex.get(18.0, np.nan):>6.2f}/{100 * ex.get(27.0, np.nan):<5.2f}"
                  f"{100 * ex.get(60.0, np.nan):>7.2f}/{100 * ex.get(500.0, np.nan):<5.2f}"
                  f"{100 * r['coverage_2sigma']:>9.1f}{100 * r['coverage_2sigma_pixel_only']:>6.1f}"
                  f"{100 * r['median_sigma_rel']:>10.2f}{100 * r['median_sigma_rel_pixel_only']:>6.2f}{r['centre_err_mm_max']:>10.2f}{r['beta_err_deg_max']:>9.3f}"
                  f"{gen_s:>7.1f}{r['calibrate_s']:>8.1f}{r['lut_s']:>6.1f}", flush=True)
            per_row = "  ".join(f"{sid} {100 * v:.1f}" for sid, v in r["rows_significant"].items())
            print(f"{'':<20}per row %: {per_row}")
    bc.write_json("bench_mc_accuracy.json", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
