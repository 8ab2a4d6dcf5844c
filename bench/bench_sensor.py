"""Error and run time per sensor layout, and vignetting with and without a flat field (benchmark, not a test).

    .venv/bin/python bench/bench_sensor.py [--width PX] [--only a,b,...] [--regenerate]

Each case is a simulated session (``acquire.sim``; radii 50 and 25 mm, one 0.25 s exposure, one
dark; 2000 px wide by default, as ``bench/bench_conditions.py --quick``, whose clean session it
repeats), generated once into ``bench/out/sensor_<name>_<width>px/`` and reused while its settings
match. Each is calibrated with the default options; printed per case: the worst 3D centre error
(mm) against ``truth.json``, the mean and worst profile row error (``acquire.sim.truth.row_errors``,
relative RMS over the measured theta range after one global scale), the rows' difference from the
clean session's (percentage points, the worse of the two spheres in absolute value), the warnings,
the capture's and the calibration's wall times. The layouts: every CFA tile with 8 masked rows and
16 masked columns, a 12-bit square-law LinearizationTable and four black levels; the presets
``like-canon-eos60d`` and ``like-blackmagic-pocket4k`` (docs/FORMATS.md section 4).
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

_LAYOUT = {"masked_px": [8, 16], "linearization": "square-law-12bit", "black_levels_dn": [512, 516, 508, 514]}

#: name -> (SimConfig fields, flat-field shots); sensor layouts are the default sensor's with these changes
CASES = {
    "clean": ({}, 0),
    "vignetting 30 %, no flat": ({"vignetting": 0.3}, 0),
    "vignetting 30 %, one flat": ({"vignetting": 0.3}, 1),
    "vignetting 30 % + dust 60, one flat": ({"vignetting": 0.3, "dust_spots": 60}, 1),
    "RGGB masked + table + 4 blacks": ({"sensor": {"cfa": "RGGB", **_LAYOUT}}, 0),
    "BGGR masked + table + 4 blacks": ({"sensor": {"cfa": "BGGR", **_LAYOUT}}, 0),
    "GRBG masked + table + 4 blacks": ({"sensor": {"cfa": "GRBG", **_LAYOUT}}, 0),
    "GBRG masked + table + 4 blacks": ({"sensor": {"cfa": "GBRG", **_LAYOUT}}, 0),
    "like-canon-eos60d": ({"sensor": "like-canon-eos60d"}, 0),
    "like-blackmagic-pocket4k": ({"sensor": "like-blackmagic-pocket4k"}, 0),
}


def _session(name: str, width: int, regenerate: bool) -> tuple[Path, float | None]:
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, _default_sensor, make_sim_rig

    fields, flats = CASES[name]
    sim = {"width_px": width, "seed": 4, **fields}
    if isinstance(sim.get("sensor"), dict):
        sim["sensor"] = {**_default_sensor(), **sim["sensor"]}
    folder = out_dir() / f"sensor_{''.join(c if c.isalnum() else '_' for c in name)}_{width}px"
    stamp = folder / "bench_settings.json"
    if not regenerate and stamp.exists() and json.loads(stamp.read_text()) == {**sim, "flats": flats}:
        return folder, None
    shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    s = plan_session(folder, radii_mm=(50, 25), darks=1, exposures_s=(0.25,), flats=flats)
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(**sim)), s).status == "complete"
    stamp.write_text(json.dumps({**sim, "flats": flats}))
    return folder, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--width", type=int, default=2000)
    ap.add_argument("--only", default=None, help="comma-separated case names (the clean one is always run)")
    ap.add_argument("--regenerate", action="store_true")
    args = ap.parse_args(argv)
    names = list(CASES) if not args.only else ["clean"] + [n for n in args.only.split(",") if n != "clean"]
    from core.errors import UserError
    from acquire.sim.truth import load_truth, row_errors
    from calibrate.pipeline import calibrate_session

    info = print_header(f"calibrate with real sensor layouts and flat fields, {args.width} px")
    rows, data, clean_rows = [], {}, None
    for name in names:
        folder, gen_s = _session(name, args.width, args.regenerate)
        gen = "reused" if gen_s is None else f"{gen_s:.1f}"
        t0 = time.perf_counter()
        try:
            res = calibrate_session(folder)
        except UserError as exc:
            rows.append([name, "refused", "", "", "", "", gen, f"{time.perf_counter() - t0:.1f}", exc.message()[:70]])
            data[name] = {"refused": exc.message()}
            continue
        wall = time.perf_counter() - t0
        truth = load_truth(folder)
        centres = {s["id"]: np.array(s["centre_mm"]) for s in truth["spheres"]}
        dc = max(float(np.linalg.norm(s.fit.centre_mm - centres[s.spec.id])) for s in res.spheres)
        err = row_errors(truth, res)
        if name == "clean":
            clean_rows = err
        diffs = {k: err[k] - clean_rows[k] for k in err} if clean_rows else {}
        worst = max(diffs.values(), key=abs) if diffs else float("nan")
        rows.append([name, f"{dc:.3f}", f"{100 * np.mean(list(err.values())):.2f}", f"{100 * max(err.values()):.2f}",
                     " / ".join(f"{100 * diffs[k]:+.2f}" for k in err) if diffs else "", str(len(res.warnings)),
                     gen, f"{wall:.1f}", "; ".join(map(str, res.warnings))[:70]])
        data[name] = {"centre_error_mm": dc, "row_error": err, "rows_minus_clean": diffs, "worst_minus_clean": worst,
                      "warnings": [str(w) for w in res.warnings], "calibrate_wall_s": wall, "capture_wall_s": gen_s}
    print_table(["case", "centre mm", "rows mean %", "worst %", "vs clean pt (r50 / r25)", "warnings", "capture s",
                 "calibrate s", "note"], rows, right={1, 2, 3, 4, 5, 6, 7})
    write_json(f"bench_sensor_{args.width}px.json", {"info": info, "cases": data})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
