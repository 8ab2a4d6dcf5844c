"""The lit pole's fill with one light: the line in cos(theta), the fitted medium's row, and their mean (benchmark).

    .venv/bin/python bench/bench_pole_fill.py [--regenerate]

One light at 90 deg never sees theta below ~20 deg near the normal; calibrate fills that gap
(calibrate.steps.material_pole_fills, ``--pole-fill``). Truth: the Monte Carlo truth rows of each
session's truth.json (independent transport, not the fill's model). Sessions: bench/bench_mc_accuracy.py's
one-light sessions (wax, wax_forward, skin1; 640 px, 8 radii) and bench/bench_geometry.py's held-out
ones (other seed; 640 px, 6 radii, and 1920 px, 3 radii), generated into bench/out/ when missing. Per
session: the RMS over its spheres of each fill's mean relative error in the gap (after the one global
scale of the measured bins), for the line through 10 bins (the fill before), through
``pole_fit_bins`` of the gap (today's), the medium's row scaled to the same bins, and their mean
(calibrate's default where the medium explains every row); and the material fit's seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import bench_common as bc  # noqa: E402

#: bench_geometry.COVERAGE names of the held-out Monte Carlo sessions with sharp edges and no rig conditions
HELD_OUT = ("wax_s7", "wax_forward_s7", "skin1_s7", "wax_1920_s7", "wax_forward_1920_s7", "skin1_1920_s7")


def sessions(regenerate: bool) -> list[Path]:
    import bench_geometry as bg
    import bench_mc_accuracy as mca
    out = []
    for medium in ("wax", "wax_forward", "skin1"):
        f = bc.out_dir() / f"mc_acc_{medium}_single"
        if regenerate or not (f / "truth.json").exists():
            mca.generate(f, medium, mca.SETUPS["single"], mca.exposures_for(medium, "single"))
        out.append(f)
    for c in bg.COVERAGE:
        if c[0] in HELD_OUT:
            f = bc.out_dir() / f"geomcov_{c[0]}"
            if regenerate or not (f / "truth.json").exists():
                import shutil
                shutil.rmtree(f, ignore_errors=True)
                bg.coverage_session(*c)
            out.append(f)
    return out


def evaluate(folder: Path) -> dict:
    from calibrate.options import CalibrationOptions
    from calibrate.pipeline import calibrate_session
    from calibrate.profiles import pole_fill_line
    from calibrate.steps import material_pole_fills

    truth = json.loads((folder / "truth.json").read_text())
    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    res = calibrate_session(folder, CalibrationOptions(pole_fill="line"))
    t0 = time.perf_counter()
    pf = material_pole_fills(res.spheres, dict(res.falloff.params))
    fit_s = time.perf_counter() - t0
    errs: dict[str, list[float]] = {"line 10": [], "line": [], "material": [], "mean": []}
    for s in res.spheres:
        p = s.profile
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        true = np.interp(p.theta_deg, tt, t["profile_phi0"]["gray"])
        m = p.measured & (true > 0.05 * true.max())
        g = np.sum(true[m] * p.corrected[m, 0]) / np.sum(p.corrected[m, 0] ** 2)
        line10 = pole_fill_line(p.theta_deg, p.corrected, p.stderr, p.measured, nfit=10)
        if line10 is None:
            continue
        lo = line10[0].shape[0]
        line = pole_fill_line(p.theta_deg, p.corrected, p.stderr, p.measured)[0]
        rel = lambda v: float(np.mean(g * v[:, 0] / true[:lo] - 1.0))        # noqa: E731
        errs["line 10"].append(rel(line10[0]))
        errs["line"].append(rel(line))
        if s.spec.id in pf.fills:
            mean = pf.fills[s.spec.id][0]
            errs["mean"].append(rel(mean))
            errs["material"].append(rel(2.0 * mean - line))          # the mean's other half: the medium's row
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan") for k, v in errs.items()}
    return {"rms": rms, "errors": errs, "fit_s": fit_s, "note": pf.note, "spheres": len(errs["line"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--regenerate", action="store_true")
    args = ap.parse_args(argv)
    bc.print_header("bench_pole_fill: the lit pole's fill with one light, against Monte Carlo truth")
    print("RMS over the spheres of the gap's mean relative error (%); fit s: the material fit")
    rows, out = [], {}
    for folder in sessions(args.regenerate):
        r = evaluate(folder)
        out[folder.name] = r
        rows.append([folder.name, r["spheres"]] + [f"{100 * r['rms'][k]:.1f}" for k in ("line 10", "line", "material", "mean")]
                    + [f"{r['fit_s']:.1f}"])
    worst = {k: max(v["rms"][k] for v in out.values()) for k in ("line 10", "line", "material", "mean")}
    rows.append(["worst", ""] + [f"{100 * worst[k]:.1f}" for k in ("line 10", "line", "material", "mean")] + [""])
    bc.print_table(["session", "spheres", "line 10 bins", "line (pole_fit_bins)", "medium", "mean (default)", "fit s"],
                   rows, right=set(range(1, 7)))
    bc.write_json("bench_pole_fill.json", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
