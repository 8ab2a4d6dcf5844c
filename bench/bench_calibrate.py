"""Calibration error against run time, per speed setting, with the rawpy decode floor (benchmark, not a test).

    .venv/bin/python bench/bench_calibrate.py [--quick] [--width PX] [--settings a,b,...] [--regenerate]
                                              [--profile]

1. A simulated 8-sphere session (radii 50..15 mm) with an exposure bracket (0.05, 0.25, 1 s) and
   one dark frame, full resolution (6000 px wide, 24 MP; ``--quick``: 2000 px) is generated once
   into ``bench/out/calib_session_<width>px/`` and reused while its parameters match (the
   generation time is printed either way).
2. The floor: the time to decode the same RAW files with rawpy alone (``rawpy.imread`` +
   a copy of ``raw_image_visible``), in a child process, before and after the settings (best kept);
   one file after another (the issue's floor, the one the target is judged on), and also in as many
   threads as calibrate's default uses (calibrate works on spheres in parallel; so can a decode).
3. Each speed setting runs ``calibrate_session`` + ``build_products`` in its own child process,
   ``--repeat`` times (default 3, interleaved with the other settings; the median run is reported
   with the range)
   (with the allocator setting of the ``calibrate`` command, ``app.calibrate_cli.keep_freed_memory``):
   wall time (inside the child, imports excluded), its peak RSS (``ru_maxrss`` of that child via
   ``os.wait4``), a stage breakdown from the progress callback, and the error against the
   simulator's truth (``truth.json``):

   - profile: ``acquire.sim.truth.row_errors``, the relative RMS of each sphere's phi = 0 row over
     its measured theta range after one global scale for all rows; mean and worst row;
   - LUT: the exported 181 x 64 table against the same table built (``lut.build.build_lut``, same
     method and size) from the true profiles, after one least-squares scale over the measured
     cells (the flat anchor's normalisation is a convention, not a measurement): RMS and max over
     all cells on the LUT's scale (kappa = 0, theta = 0 is 1; one 8-bit step is 0.39 %), where
     the filled lit pole (theta below about 20 deg) dominates; and over the cells the mask calls
     measured, the RMS relative to the true cells' RMS (the profile metric's normalisation).

Targets (issue 7): calibrate within 2x the floor; peak memory under 2 GB. The table, the verdicts,
a JSON file and an error-versus-time plot go to stdout and ``bench/out/``.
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

RADII_MM = (50, 45, 40, 35, 30, 25, 20, 15)
EXPOSURES_S = (0.05, 0.25, 1.0)
DARKS = 1
SEED = 2027
LUT_SIZE = (181, 64)

#: name -> (CalibrationOptions keyword arguments, one line saying what it changes)
SETTINGS: dict[str, tuple[dict, str]] = {
    "default": ({}, "full-res green silhouette + limb model, theta 1 deg, phi 2 deg, view model auto, every quad "
                    "up to ~300k per sphere (a stride beyond), one thread per core (at most 4)"),
    "1thread": ({"workers": 1}, "the default on one thread (spheres one at a time)"),
    "stride1": ({"pixel_stride": 1}, "every quad of every sphere"),
    "stride2": ({"pixel_stride": 2}, "every 2nd quad along each axis (a quarter)"),
    "stride4": ({"pixel_stride": 4}, "every 4th quad along each axis (1/16)"),
    "fast": ({"fast": True}, "--fast: silhouette on the half-size green plane"),
    "theta0.5": ({"theta_bin_deg": 0.5}, "theta bins 0.5 deg"),
    "theta2": ({"theta_bin_deg": 2.0}, "theta bins 2 deg"),
    "phi1": ({"phi_bin_deg": 1.0}, "phi bins 1 deg"),
    "phi4": ({"phi_bin_deg": 4.0}, "phi bins 4 deg"),
    "fresnel": ({"view_model": "fresnel"}, "one view model (fresnel) instead of auto (both fitted)"),
    "nolimb": ({"limb_eta": None}, "no limb-bias model in the silhouette fit"),
    "fast+nolimb": ({"fast": True, "limb_eta": None}, "--fast and no limb-bias model"),
    "fast+stride4": ({"fast": True, "pixel_stride": 4}, "--fast and every 4th quad"),
}
TARGET_RATIO = 2.0
TARGET_PEAK_BYTES = 2e9                     # 2 GB, decimal (the stricter reading)


# --------------------------------------------------------------------------- child: generate
def child_generate(folder: Path, width: int) -> int:
    """Plan and capture the simulated session (the parent times this process and its peak memory)."""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    tmp = folder.with_name(folder.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    s = plan_session(tmp, name=folder.name, radii_mm=RADII_MM, exposures_s=EXPOSURES_S, darks=DARKS)
    write_session(s)
    s = read_session(tmp)
    rig = make_sim_rig(s, SimConfig(width_px=width, seed=SEED))
    res = run_capture(rig, s)
    if res.status != "complete":
        print(f"capture ended {res.status}: {res}", file=sys.stderr)
        return 1
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    return 0


def session_params(width: int) -> dict:
    return {"width_px": width, "radii_mm": list(RADII_MM), "exposures_s": list(EXPOSURES_S), "darks": DARKS,
            "seed": SEED}


def ensure_session(width: int, *, regenerate: bool) -> tuple[Path, dict]:
    """The session folder for ``width``, generated in a child process unless a matching one exists."""
    folder = bc.out_dir() / f"calib_session_{width}px"
    stamp = folder / "bench_generation.json"
    params = session_params(width)
    if not regenerate and stamp.is_file():
        try:
            gen = json.loads(stamp.read_text())
        except json.JSONDecodeError:
            gen = {}
        if gen.get("params") == params and (folder / "session.toml").is_file():
            gen["reused"] = True
            return folder, gen
    print(f"generating the simulated session ({width} px, {len(RADII_MM)} spheres x {len(EXPOSURES_S)} "
          f"exposures + {DARKS} dark) into {folder} ...", flush=True)
    run = bc.run_child(bc.python_argv(__file__, "--child-generate", folder, width))
    if run.returncode != 0:
        raise SystemExit(f"session generation failed (exit {run.returncode}):\n{run.stderr[-3000:]}")
    files = sorted((folder / "raw").glob("*.dng"))
    gen = {"params": params, "generate_s": run.wall_s, "generate_peak_bytes": run.maxrss_bytes,
           "files": len(files), "bytes": sum(p.stat().st_size for p in files),
           "date": bc.machine_info()["date"], "commit": bc.git_revision(), "reused": False}
    stamp.write_text(json.dumps(gen, indent=1) + "\n")
    return folder, gen


# --------------------------------------------------------------------------- child: floor
def default_workers() -> int:
    """The threads calibrate's default (workers 0) uses here."""
    from calibrate.pipeline import default_workers as workers
    return workers()


def child_floor(folder: Path, out_json: Path, threads: int = 1) -> int:
    """Decode every RAW file calibrate reads with rawpy alone: open + copy of raw_image_visible,
    one file after another or in ``threads`` threads."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np
    import rawpy

    from acquire.session import read_session

    s = read_session(folder)
    paths = [s.shot_path(shot) for shot in s.shots if shot.polarization == "cross" or shot.kind != "light"]

    def decode(p) -> int:
        with rawpy.imread(str(p)) as raw:
            return np.array(raw.raw_image_visible).size

    t0 = time.perf_counter()
    if threads > 1:
        with ThreadPoolExecutor(threads) as ex:
            total = sum(ex.map(decode, paths))
    else:
        total = sum(decode(p) for p in paths)
    dt = time.perf_counter() - t0
    out_json.write_text(json.dumps({"floor_s": dt, "files": len(paths), "pixels": total, "threads": threads,
                                    "peak_bytes": bc.self_maxrss_bytes()}))
    return 0


# --------------------------------------------------------------------------- child: calibrate
def truth_rows(truth: dict):
    """ProfileRow per true sphere profile (gray, phi = 0, measured everywhere)."""
    import numpy as np

    from lut.build import ProfileRow

    th = np.asarray(truth["theta_deg"], dtype=np.float64)
    rows = []
    for s in truth["spheres"]:
        v = np.asarray(s["profile_phi0"]["gray"], dtype=np.float64)[:, None]
        rows.append(ProfileRow(1.0 / s["radius_mm"], th, v, np.zeros_like(v), np.ones(th.size, bool), (0.0, 180.0)))
    return rows


def child_calibrate(folder: Path, setting: str, out_json: Path, *, profile: bool) -> int:
    import numpy as np

    from acquire.sim.truth import row_errors
    from calibrate.pipeline import CalibrationOptions, calibrate_session
    from lut.build import MASK_MEASURED, build_lut
    from app.calibrate_job import build_products

    from app.calibrate_cli import keep_freed_memory

    keep_freed_memory()                 # as the calibrate command does
    kwargs, _ = SETTINGS[setting]
    opts = CalibrationOptions(**kwargs)
    events: list[tuple[float, str]] = []
    prof = None
    if profile:
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    events.append((t0, "start"))
    result = calibrate_session(folder, opts, progress=lambda msg: events.append((time.perf_counter(), msg)))
    t1 = time.perf_counter()
    products = build_products(result, width=LUT_SIZE[0], height=LUT_SIZE[1])
    t2 = time.perf_counter()
    if prof is not None:
        prof.disable()
    # stage breakdown from the progress messages: an interval is charged to the message that ends it
    stages = {"session, darks, 1st shot": 0.0, "decode (rawpy + dark)": 0.0, "fit + sample per sphere": 0.0,
              "falloff + profiles": 0.0}
    first_decode = True
    for (ta, _), (tb, msg) in zip(events[:-1], events[1:]):
        if msg.startswith("decoded"):
            key = "session, darks, 1st shot" if first_decode else "decode (rawpy + dark)"
            stages[key] += tb - ta
            first_decode = False
        elif msg.startswith("sphere"):
            stages["fit + sample per sphere"] += tb - ta
        else:
            stages["falloff + profiles"] += tb - ta
    stages["falloff + profiles"] += t1 - events[-1][0]
    truth = json.loads((folder / "truth.json").read_text())
    perr = row_errors(truth, result)
    ref = build_lut(truth_rows(truth), width=LUT_SIZE[0], height=LUT_SIZE[1]).lut.values.astype(np.float64)
    got = products.built.lut.values.astype(np.float64)
    meas = products.built.mask == MASK_MEASURED
    # one least-squares scale over the measured cells: the flat anchor's normalisation is a convention
    # (truth.json has no flat profile), not a measurement
    k = float(np.sum(ref[meas] * got[meas]) / np.sum(got[meas] ** 2)) if meas.any() else 1.0
    d = np.abs(k * got - ref).max(axis=2)
    finite = bool(np.all(np.isfinite(got)))
    out = {
        "setting": setting, "calibrate_s": t1 - t0, "lut_s": t2 - t1, "stages_s": stages,
        "profile_rms_rel": perr, "profile_rms_mean": float(np.mean(list(perr.values()))),
        "profile_rms_worst": float(max(perr.values())),
        "lut_rms": float(np.sqrt(np.mean(d ** 2))), "lut_max": float(d.max()),
        "lut_rms_measured": float(np.sqrt(np.mean(d[meas] ** 2) / np.mean(ref.max(axis=2)[meas] ** 2)))
        if meas.any() else None,
        "lut_scale": k, "lut_finite": finite, "warnings": [str(w) for w in result.warnings],
        "falloff": result.falloff.params, "peak_bytes_self": bc.self_maxrss_bytes(),
        "commit": bc.git_revision(),
    }
    if prof is not None:
        import io
        import pstats
        buf = io.StringIO()
        st = pstats.Stats(prof, stream=buf)
        st.sort_stats("cumulative").print_stats(r"/(acquire|calibrate|lut)/", 18)
        out["profile_text"] = buf.getvalue()
    out_json.write_text(json.dumps(out, default=float))
    return 0


# --------------------------------------------------------------------------- parent
def run_setting(folder: Path, setting: str, *, profile: bool = False) -> dict:
    out_json = bc.out_dir() / f".child_{setting}.json"
    out_json.unlink(missing_ok=True)
    argv = bc.python_argv(__file__, "--child-calibrate", folder, setting, out_json) + (["--profile"] if profile else [])
    run = bc.run_child(argv)
    if run.returncode != 0 or not out_json.is_file():
        tail = (run.stderr or run.stdout)[-2000:]
        return {"setting": setting, "failed": f"exit {run.returncode}: {tail.strip()}", "peak_bytes": run.maxrss_bytes,
                "wall_s": run.wall_s}
    data = json.loads(out_json.read_text())
    out_json.unlink()
    data["peak_bytes"] = run.maxrss_bytes
    data["wall_s"] = run.wall_s
    return data


def median_run(runs: list[dict]) -> dict:
    """The run of median calibrate time, with every run's time and peak beside it (a failure wins)."""
    failed = [r for r in runs if "failed" in r]
    if failed:
        return failed[0]
    ordered = sorted(runs, key=lambda r: r["calibrate_s"])
    out = dict(ordered[(len(ordered) - 1) // 2])
    out["calibrate_s_runs"] = [r["calibrate_s"] for r in runs]
    out["peak_bytes_runs"] = [r["peak_bytes"] for r in runs]
    return out


def measure_floor(folder: Path, threads: int = 1) -> dict:
    out_json = bc.out_dir() / ".child_floor.json"
    run = bc.run_child(bc.python_argv(__file__, "--child-floor", folder, out_json, threads))
    if run.returncode != 0:
        raise SystemExit(f"rawpy floor failed (exit {run.returncode}):\n{run.stderr[-2000:]}")
    data = json.loads(out_json.read_text())
    out_json.unlink()
    data["peak_bytes"] = run.maxrss_bytes
    return data


def report(data: dict) -> Path | None:
    """Print the table, the stage breakdown and the verdicts of a run, and draw its plot; returns the plot path."""
    results, floor = data["results"], data["floor"]["best_s"]
    par, threads = data["floor"].get("parallel_best_s", floor), data["floor"].get("threads", 1)
    size, info = data["session"]["image_size_px"], data["machine"]
    n_files = data["floor"]["before"]["files"]
    headers = ["setting", "calib s", "range s", "x floor", f"x {threads}-thr floor", "LUT s", "peak MB", "prof rms % mean", "worst",
               "LUT rms % all", "LUT max % all", "LUT rel rms % measured", "warnings"]
    rows = []
    for r in results:
        if "failed" in r:
            rows.append([r["setting"], "FAILED", "", "", "", "", f"{r['peak_bytes'] / bc.MB:.0f}", "", "", "", "", "", ""])
            continue
        ts = r.get("calibrate_s_runs", [r["calibrate_s"]])
        rows.append([r["setting"], f"{r['calibrate_s']:.2f}", f"{min(ts):.2f}-{max(ts):.2f}",
                     f"{r['calibrate_s'] / floor:.1f}", f"{r['calibrate_s'] / par:.1f}",
                     f"{r['lut_s']:.3f}", f"{r['peak_bytes'] / bc.MB:.0f}",
                     f"{100 * r['profile_rms_mean']:.2f}", f"{100 * r['profile_rms_worst']:.2f}",
                     f"{100 * r['lut_rms']:.2f}", f"{100 * r['lut_max']:.2f}",
                     "" if r["lut_rms_measured"] is None else f"{100 * r['lut_rms_measured']:.2f}",
                     str(len(r["warnings"]))])
    bc.print_table(headers, rows, right=set(range(1, len(headers))))
    print(f"(floor {floor:.3f} s = rawpy decode of the same {n_files} files one after another, {par:.3f} s in "
          f"{threads} threads; prof rms: relative RMS per sphere row "
          "over its measured theta range, one global scale; LUT: 181x64 against the table built from the true "
          "profiles after one scale; 'all': on the LUT scale, 1 = kappa 0 theta 0, one 8-bit step = 0.39 %; "
          "'measured': relative to the true cells' RMS)")
    print()
    for r in results:
        if r["setting"] in SETTINGS:
            print(f"  {r['setting']:12s} {SETTINGS[r['setting']][1]}")
    print()
    ok = [r for r in results if "failed" not in r]
    if not ok:
        return None
    commits = {r.get("commit") for r in ok}
    if len(commits) > 1:
        print("NOTE: the code changed during this run; the settings ran on different trees:")
        for r in ok:
            print(f"  {r['setting']:12s} {r.get('commit')}")
        print()
    stage_names = list(dict.fromkeys(k for r in ok for k in r["stages_s"]))
    print("where the time goes (s, from the progress callback):")
    bc.print_table(["setting"] + stage_names,
                   [[r["setting"]] + [f"{r['stages_s'].get(k, 0.0):.2f}" for k in stage_names] for r in ok],
                   right=set(range(1, len(stage_names) + 1)))
    print()
    print("targets (issue 7):")
    for r in ok:
        ratio = r["calibrate_s"] / floor
        gb = max(r.get("peak_bytes_runs", [r["peak_bytes"]])) / 1e9        # the worst run, decimal GB
        ts = r.get("calibrate_s_runs", [r["calibrate_s"]])
        print(f"  {r['setting']:12s} time {ratio:5.1f}x the floor, median of {len(ts)} (runs "
              f"{min(ts) / floor:.1f}-{max(ts) / floor:.1f}x; {bc.verdict(ratio, TARGET_RATIO, unit='x')}; "
              f"{r['calibrate_s'] / par:.1f}x the {threads}-thread floor); "
              f"peak {gb:.2f} GB ({bc.verdict(gb, TARGET_PEAK_BYTES / 1e9, unit='GB')})")
    best = min(ok, key=lambda r: r["calibrate_s"])
    print(f"  fastest setting {best['setting']}: {best['calibrate_s']:.2f} s = {best['calibrate_s'] / floor:.1f}x "
          f"the floor; 2x the floor would be {TARGET_RATIO * floor:.2f} s")
    bad = [r["setting"] for r in ok if not r["lut_finite"]]
    if bad:
        print(f"  NON-FINITE LUT values in: {', '.join(bad)}")
    prof_text = next((r["profile_text"] for r in ok if r.get("profile_text")), None)
    if prof_text:
        print()
        print("cProfile of the default setting (cumulative, project functions):")
        print(prof_text)
    series = {"LUT RMS, all cells (LUT scale)": [], "LUT relative RMS, measured cells": [],
              "profile row relative RMS, mean": []}
    for r in ok:
        series["LUT RMS, all cells (LUT scale)"].append({"x": r["calibrate_s"], "y": 100 * r["lut_rms"],
                                                          "label": r["setting"]})
        if r["lut_rms_measured"] is not None:
            series["LUT relative RMS, measured cells"].append({"x": r["calibrate_s"], "y": 100 * r["lut_rms_measured"]})
        series["profile row relative RMS, mean"].append({"x": r["calibrate_s"], "y": 100 * r["profile_rms_mean"]})
    return bc.scatter_plot(f"bench_calibrate_{size[0]}px_error_vs_time.png", series, xlabel="calibrate wall time (s)",
                           ylabel="error against the simulator's truth (%)", logx=True, logy=True,
                           title=f"calibrate, {size[0]}x{size[1]} px, {len(RADII_MM)} spheres x {len(EXPOSURES_S)} "
                                 "exposures: error vs time per setting",
                           info=info, vlines=[(floor, "rawpy floor"), (TARGET_RATIO * floor, "2x floor (target)")])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a 2000 px session instead of 6000 px (about two minutes)")
    p.add_argument("--width", type=int, help="session width in pixels (overrides --quick)")
    p.add_argument("--settings", help=f"comma-separated subset of: {', '.join(SETTINGS)}")
    p.add_argument("--regenerate", action="store_true", help="generate the session again even if one matches")
    p.add_argument("--profile", action="store_true", help="also print a cProfile of the default setting")
    p.add_argument("--repeat", type=int, default=3, metavar="N",
                   help="runs of each setting, interleaved; the table shows the median run and the range (default 3)")
    p.add_argument("--report-only", type=Path, metavar="JSON",
                   help="print the table and redraw the plot of an earlier run's bench/out/bench_calibrate_*.json")
    p.add_argument("--child-generate", nargs=2, metavar=("FOLDER", "WIDTH"), help=argparse.SUPPRESS)
    p.add_argument("--child-floor", nargs=3, metavar=("FOLDER", "JSON", "THREADS"), help=argparse.SUPPRESS)
    p.add_argument("--child-calibrate", nargs=3, metavar=("FOLDER", "SETTING", "JSON"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.child_generate:
        return child_generate(Path(args.child_generate[0]), int(args.child_generate[1]))
    if args.child_floor:
        return child_floor(Path(args.child_floor[0]), Path(args.child_floor[1]), int(args.child_floor[2]))
    if args.child_calibrate:
        f, setting, out = args.child_calibrate
        return child_calibrate(Path(f), setting, Path(out), profile=args.profile)
    if args.report_only:
        data = json.loads(args.report_only.read_text())
        bc.print_header("bench_calibrate (report of an earlier run)", data["machine"])
        plot = report(data)
        print(f"wrote {plot.relative_to(bc.ROOT)}" if plot else "no successful setting to plot")
        return 0

    width = args.width or (2000 if args.quick else 6000)
    names = list(SETTINGS)
    if args.settings:
        names = [n.strip() for n in args.settings.split(",") if n.strip()]
        unknown = [n for n in names if n not in SETTINGS]
        if unknown:
            p.error(f"--settings: unknown {', '.join(unknown)} (choose from {', '.join(SETTINGS)})")

    info = bc.print_header("bench_calibrate: calibration error against run time, rawpy decode floor, peak memory")
    folder, gen = ensure_session(width, regenerate=args.regenerate)
    with open(folder / "truth.json") as fh:
        size = json.load(fh)["image_size_px"]
    how = "reused, generated" if gen.get("reused") else "generated"
    print(f"session   {folder.relative_to(bc.ROOT)}: {size[0]}x{size[1]} px ({size[0] * size[1] / 1e6:.1f} MP), "
          f"{len(RADII_MM)} spheres x {len(EXPOSURES_S)} exposures {list(EXPOSURES_S)} s + {DARKS} dark, "
          f"{gen['files']} DNG files, {gen['bytes'] / 1e9:.2f} GB")
    print(f"          {how} in {gen['generate_s']:.1f} s (peak {gen['generate_peak_bytes'] / bc.MB:.0f} MB) "
          f"on {gen['date']}" + (f", commit {gen['commit']}" if gen.get("commit") else ""))

    threads = default_workers()
    floor_a = measure_floor(folder)
    print(f"floor     rawpy open + raw_image_visible copy of {floor_a['files']} files: {floor_a['floor_s']:.3f} s "
          f"({1e3 * floor_a['floor_s'] / floor_a['files']:.0f} ms/file), peak {floor_a['peak_bytes'] / bc.MB:.0f} MB",
          flush=True)
    par_a = measure_floor(folder, threads) if threads > 1 else floor_a
    if threads > 1:
        print(f"          the same in {threads} threads (as calibrate's default): {par_a['floor_s']:.3f} s", flush=True)
    runs: dict[str, list[dict]] = {n: [] for n in names}
    for rep in range(args.repeat):          # interleaved, so a noisy minute does not fall on one setting
        for n in names:
            t0 = time.perf_counter()
            r = run_setting(folder, n, profile=args.profile and n == "default" and rep == 0)
            runs[n].append(r)
            state = r.get("failed") or f"calibrate {r['calibrate_s']:.2f} s, peak {r['peak_bytes'] / bc.MB:.0f} MB"
            print(f"  {n:12s} {state}  ({time.perf_counter() - t0:.1f} s with start-up)", flush=True)
    results = [median_run(runs[n]) for n in names]
    floor_b = measure_floor(folder)
    par_b = measure_floor(folder, threads) if threads > 1 else floor_b
    floor = min(floor_a["floor_s"], floor_b["floor_s"])
    par = min(par_a["floor_s"], par_b["floor_s"])
    print(f"floor     again after the settings: {floor_b['floor_s']:.3f} s ({par_b['floor_s']:.3f} s in {threads} "
          f"threads); using the best, {floor:.3f} s ({par:.3f} s)")
    info["load_1min_end"] = bc.machine_info()["load_1min"]
    print(f"load      {info['load_1min']} at the start, {info['load_1min_end']} at the end (1-minute average)")
    print()
    data = {"machine": info, "session": {"folder": str(folder), **gen, "image_size_px": size},
            "floor": {"before": floor_a, "after": floor_b, "best_s": floor, "threads": threads,
                      "parallel_before": par_a, "parallel_after": par_b, "parallel_best_s": par},
            "results": results, "settings": {k: v[0] for k, v in SETTINGS.items()}}
    json_path = bc.write_json(f"bench_calibrate_{width}px.json", data)
    plot = report(data)
    print(f"wrote {json_path.relative_to(bc.ROOT)}" + (f", {plot.relative_to(bc.ROOT)}" if plot else ""))
    return 0 if all("failed" not in r for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
