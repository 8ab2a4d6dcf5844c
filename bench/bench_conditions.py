"""Error and run time per condition of a real rig, side by side (benchmark, not a test).

    .venv/bin/python bench/bench_conditions.py [--quick] [--width PX] [--only a,b,...] [--regenerate]

Each condition is a simulated session (``acquire.sim``; radii 50 and 25 mm, one 0.25 s
exposure, one dark; 24 MP, 6000 px wide, or ``--quick``: 2000 px), generated once into
``bench/out/cond_<name>_<width>px/`` and reused while its settings match. Each is calibrated with
the default options; printed per condition: the worst 3D centre error (mm) against
``truth.json`` and that sphere's stated centre uncertainty (``SphereFit.centre_stderr_mm``), the
mean and worst profile row error (``acquire.sim.truth.row_errors``, relative RMS over the measured
theta range after one global scale), the rows' difference from the clean
session's (percentage points; the issue's tolerance is 1 point, and 0.3 mm for the centres), the
warnings, and the calibration's wall time; or, for a session calibrate refuses, its message.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_common import out_dir, print_header, print_table, write_json  # noqa: E402

#: name -> SimConfig fields of the condition (all off is the clean session)
CONDITIONS = {
    "clean": {},
    "defocus 4 px": {"defocus_px": 4.0},
    "defocus 8 px": {"defocus_px": 8.0},
    "defocus 12 px": {"defocus_px": 12.0},
    "defocus 16 px": {"defocus_px": 16.0},
    "motion blur 12 px at 30 deg": {"motion_px": 12.0, "motion_angle_deg": 30.0},
    "dust, 60 specks": {"dust_spots": 60},
    "vignetting 30 %": {"vignetting": 0.3},
    "hot pixels 0.1 %": {"hot_pixels_fraction": 0.001},
    "grey background 1.5 %": {"background_level": 0.002},
    "cup hides 15 %": {"support_cover": 0.15},
    "cup hides 30 %": {"support_cover": 0.3},
    "defocus 4 px + cup 15 %": {"defocus_px": 4.0, "support_cover": 0.15},
}


def _session(name: str, width: int, regenerate: bool) -> Path:
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    sim = {"width_px": width, "seed": 4, **CONDITIONS[name]}
    if "hot_pixels_fraction" in sim:             # a fraction of the frame's photosites
        sim["hot_pixels"] = int(sim.pop("hot_pixels_fraction") * width * width * 16.7 / 23.4)
    folder = out_dir() / f"cond_{name.replace(' ', '_')}_{width}px"
    stamp = folder / "bench_settings.json"
    if not regenerate and stamp.exists() and json.loads(stamp.read_text()) == sim:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    s = plan_session(folder, radii_mm=(50, 25), darks=1, exposures_s=(0.25,))
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(**sim)), s).status == "complete"
    stamp.write_text(json.dumps(sim))
    print(f"generated {folder.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return folder


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2000 px instead of 6000 px")
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--only", default=None, help="comma-separated condition names")
    ap.add_argument("--regenerate", action="store_true")
    args = ap.parse_args(argv)
    width = args.width or (2000 if args.quick else 6000)
    names = list(CONDITIONS) if not args.only else ["clean"] + [n for n in args.only.split(",") if n != "clean"]
    from core.errors import UserError
    from acquire.sim.truth import load_truth, row_errors
    from calibrate.pipeline import calibrate_session

    info = print_header(f"calibrate under a real rig's conditions, {width} px")
    rows, data, clean_rows = [], {}, None
    for name in names:
        folder = _session(name, width, args.regenerate)
        t0 = time.perf_counter()
        try:
            res = calibrate_session(folder)
        except UserError as exc:
            rows.append([name, "refused", "", "", "", "", "", f"{time.perf_counter() - t0:.1f}", exc.message()[:80]])
            data[name] = {"refused": exc.message()}
            continue
        wall = time.perf_counter() - t0
        truth = load_truth(folder)
        centres = {s["id"]: np.array(s["centre_mm"]) for s in truth["spheres"]}
        dcs = {s.spec.id: float(np.linalg.norm(s.fit.centre_mm - centres[s.spec.id])) for s in res.spheres}
        dc = max(dcs.values())
        worst = max(res.spheres, key=lambda s: dcs[s.spec.id])
        se = float(getattr(worst.fit, "centre_stderr_mm", float("nan")))      # the worst sphere's stated uncertainty
        err = row_errors(truth, res)
        if name == "clean":
            clean_rows = err
        diff = max(err[k] - clean_rows[k] for k in err) if clean_rows else float("nan")
        rows.append([name, f"{dc:.3f}", f"{se:.3f}", f"{100 * np.mean(list(err.values())):.2f}", f"{100 * max(err.values()):.2f}",
                     f"{100 * diff:+.2f}", str(len(res.warnings)), f"{wall:.1f}", "; ".join(map(str, res.warnings))[:80]])
        data[name] = {"centre_error_mm": dc, "centre_stderr_mm": se, "row_error": err, "rows_minus_clean": diff, "warnings": [str(w) for w in res.warnings],
                      "wall_s": wall}
    print_table(["condition", "centre mm", "stated mm", "rows mean %", "worst %", "vs clean pt", "warnings", "time s",
                 "note"], rows, right={1, 2, 3, 4, 5, 6, 7})
    write_json(f"bench_conditions_{width}px.json", {"info": info, "conditions": data})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
