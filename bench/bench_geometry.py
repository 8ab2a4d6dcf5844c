"""Sphere-centre error, its stated uncertainty and run time per case, side by side (benchmark, not a test;
issues 13 and 15).

    .venv/bin/python bench/bench_geometry.py [--only name,...] [--regenerate] [--radii 40,25,15]
                                             [--limb-profile fixed|image]
    .venv/bin/python bench/bench_geometry.py --coverage [--limb-profile fixed|image]

Each case is a simulated 640 px session (one light at 90 deg, one 0.25 s exposure, one dark),
generated once into ``bench/out/geom_<name>/`` and reused while its settings match:

- ``dipole``: the default simulator (dipole + single scattering), clean;
- ``defocus4+cup``: the same with 4 px of defocus and a dark turntable cup hiding 15 % of each outline;
- ``mc <medium>``: Monte Carlo physics (acquire/sim/mc_tables/<medium>.npz) -- light transport the
  calibration's limb model does not assume.

Printed per case and sphere, against truth.json (the simulator's placed centres): the 3D centre error
(mm), split along the line of sight (``depth``, signed: + too far) and across it (``lateral``), each
beside its stated standard uncertainty (``SphereFit.depth_stderr_mm`` / ``lateral_stderr_mm``, what
summary.json states: the outline's jackknife, the limb model's alternatives and the limb's own edge
term ``calibrate.silhouette.LIMB_EDGE_PX``) and their ratio, the beta error (deg), the geometry warnings
calibrate gave (code), and the calibration's wall time (of the whole session, all its spheres).

``--coverage``: the geometry alone (``calibrate.pipeline._fit_groups``, no profiles) on every session of
``COVERAGE`` -- the bundled sample (dipole), Monte Carlo wax, wax_forward and skin1 with one light and a
5-angle sweep (bench/bench_mc_accuracy.py's sessions, 8 radii), other seeds, 1920 px and 24 MP, and rig conditions
(defocus 2.5-8 px, a cup, a grey background) -- printing each sphere's depth and lateral z (error /
stated sigma) and, per session and for the sets that set the constants (``TRAIN``: the sample and the MC
accuracy sessions of wax, wax_forward and skin1 for ``LIMB_EDGE_PX``; ``TRAIN_SOFT``, the dipole defocus sessions, for ``SOFT_EDGE_POWER``) and those that
did not, the share within 2 sigma: depth (a normal error: 95 %) and lateral (both components: 98 %),
and the same for the stated uncertainty before the edge term (``SphereFit.centre_stderr_mm``).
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench.bench_common import out_dir, print_header, print_table, write_json  # noqa: E402

CASES = {
    "dipole": {},
    "defocus4+cup": {"defocus_px": 4.0, "support_cover": 0.15},
    "defocus4": {"defocus_px": 4.0},
    "mc wax": {"physics": "mc", "mc_medium": "wax"},
    "mc wax_forward": {"physics": "mc", "mc_medium": "wax_forward"},
    "mc skin1": {"physics": "mc", "mc_medium": "skin1"},
}


def _simulated(folder: Path, sim: dict, radii, regenerate: bool = False) -> Path:
    """A one-exposure session of ``radii`` simulated with ``sim`` into ``folder``, reused while its settings match."""
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    stamp, val = folder / "bench_settings.json", {"sim": sim, "radii": list(radii)}
    if not regenerate and stamp.exists() and json.loads(stamp.read_text()) == val:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    s = plan_session(folder, radii_mm=tuple(radii), darks=1, exposures_s=(0.25,))
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(**sim)), s).status == "complete"
    stamp.write_text(json.dumps(val))
    return folder


def session(name: str, radii, regenerate: bool = False, width: int = 640, seed: int = 4) -> Path:
    folder = out_dir() / f"geom_{name.replace(' ', '_').replace('+', '_')}_{width}px"
    return _simulated(folder, {"width_px": width, "seed": seed, **CASES[name]}, radii, regenerate)


#: --coverage: (name, SimConfig fields, radii, width px, seed); generated into bench/out/geomcov_<name>/
COVERAGE = [
    ("skin1_s7", {"physics": "mc", "mc_medium": "skin1"}, (50, 40, 30, 25, 20, 15), 640, 7),
    ("wax_forward_s7", {"physics": "mc", "mc_medium": "wax_forward"}, (50, 40, 30, 25, 20, 15), 640, 7),
    ("wax_s7", {"physics": "mc", "mc_medium": "wax"}, (50, 40, 30, 25, 20, 15), 640, 7),
    ("dipole_s7", {}, (50, 40, 30, 25, 20, 15), 640, 7),
    ("t_skin1_s7", {"physics": "mc", "mc_medium": "skin1"}, (40, 25, 15), 640, 7),
    ("skin1_1920_s7", {"physics": "mc", "mc_medium": "skin1"}, (40, 25, 15), 1920, 7),
    ("wax_forward_1920_s7", {"physics": "mc", "mc_medium": "wax_forward"}, (40, 25, 15), 1920, 7),
    ("wax_1920_s7", {"physics": "mc", "mc_medium": "wax"}, (40, 25, 15), 1920, 7),
    ("wax_forward_6000_s13", {"physics": "mc", "mc_medium": "wax_forward"}, (25, 15), 6000, 13),
    ("skin1_6000_s13", {"physics": "mc", "mc_medium": "skin1"}, (25, 15), 6000, 13),
    ("defocus4_s7", {"defocus_px": 4.0}, (40, 25, 15), 640, 7),
    ("defocus4cup_s7", {"defocus_px": 4.0, "support_cover": 0.15}, (40, 25, 15), 640, 7),
    ("mcwax_defocus4cup_s7", {"defocus_px": 4.0, "support_cover": 0.15, "physics": "mc", "mc_medium": "wax"},
     (40, 25, 15), 640, 7),
    ("defocus2_s9", {"defocus_px": 2.5}, (40, 25, 15), 640, 9),
    ("defocus8_s9", {"defocus_px": 8.0}, (40, 25, 15), 1280, 9),
    ("mcskin1_defocus4_s9", {"defocus_px": 4.0, "physics": "mc", "mc_medium": "skin1"}, (40, 25, 15), 640, 9),
    ("mcwaxf_defocus6_s9", {"defocus_px": 6.0, "physics": "mc", "mc_medium": "wax_forward"}, (40, 25, 15), 1280, 9),
    ("mcwax_cup_s9", {"support_cover": 0.15, "physics": "mc", "mc_medium": "wax"}, (40, 25, 15), 640, 9),
    ("mcskin1_bg_s9", {"background_level": 0.01, "physics": "mc", "mc_medium": "skin1"}, (40, 25, 15), 640, 9),
]
#: the sessions LIMB_EDGE_PX was set on, and those SOFT_EDGE_POWER was set on (calibrate.silhouette)
TRAIN = {"sample_session"} | {f"mc_acc_{m}_{s}" for m in ("wax", "wax_forward", "skin1") for s in ("single", "sweep")}
TRAIN_SOFT = {"geomcov_defocus4_s7", "geomcov_defocus4cup_s7"}


def coverage_session(name: str, sim: dict, radii, width: int, seed: int) -> Path:
    return _simulated(out_dir() / f"geomcov_{name}", {"width_px": width, "seed": seed, **sim}, radii)


def geometry_only(folder: Path) -> list[dict]:
    """Every sphere's silhouette fit (its groups' consensus, as calibrate takes it) against truth.json:
    depth (signed, along the true line of sight) and lateral error, the stated sigma, the time."""
    from acquire.session import read_session
    from acquire.sim.truth import load_truth
    from calibrate import pipeline
    from calibrate.options import CalibrationOptions

    session = read_session(folder)
    corr = pipeline.read_corrections(session)
    doc = load_truth(folder)
    truth = {s["id"]: np.asarray(s["centre_mm"], dtype=np.float64) for s in doc["spheres"]}
    focal = float(doc["focal_px"])
    out = []
    for spec in session.spheres:
        groups: dict = {}
        for shot in session.shots_of(spec.id):
            if shot.polarization == "cross":
                groups.setdefault((shot.turntable_deg, shot.light_direction), []).append(shot)
        t0 = time.perf_counter()
        fit = pipeline._fit_groups(session, spec, groups, corr, CalibrationOptions(), lambda m: None, [])[0].fit
        e = np.asarray(fit.centre_mm) - truth[spec.id]
        los = truth[spec.id] / np.linalg.norm(truth[spec.id])
        depth = float(e @ los)
        out.append({"session": folder.name, "sphere": spec.id, "depth_mm": depth,
                    "lateral_mm": float(np.linalg.norm(e - depth * los)), "depth_stderr_mm": fit.depth_stderr_mm,
                    "lateral_stderr_mm": fit.lateral_stderr_mm, "before_stderr_mm": fit.centre_stderr_mm,
                    "edge_width_px": fit.edge_width_px, "seconds": time.perf_counter() - t0,
                    # what LIMB_EDGE_PX is derived from: mm of depth per px of the outline's radius, and the
                    # jackknife's part of the stated depth sigma (the rest is the limb's)
                    "depth_per_px": spec.radius_mm * np.cos(fit.beta_rad) ** 3 / (focal * np.sin(fit.beta_rad) ** 2),
                    "jackknife_depth_mm": float(np.sqrt(max(fit.depth_stderr_mm ** 2 - fit.limb_depth_stderr_mm ** 2,
                                                            0.0)))})
    return out


def run_coverage(regenerate: bool) -> int:
    import bench_mc_accuracy as mca

    import calibrate.silhouette as sil
    info = print_header(f"sphere centre coverage, limb profile {sil.LIMB_PROFILE}, LIMB_EDGE_PX {sil.LIMB_EDGE_PX}, "
                        f"SOFT_EDGE_POWER {sil.SOFT_EDGE_POWER}")
    folders = [Path(__file__).resolve().parents[1] / "fixtures" / "sample_session"]
    for medium in ("wax", "wax_forward", "skin1"):
        for setup in ("single", "sweep"):
            f = out_dir() / f"mc_acc_{medium}_{setup}"
            if regenerate or not (f / "session.toml").exists():
                mca.generate(f, medium, mca.SETUPS[setup], mca.exposures_for(medium, setup))
            folders.append(f)
    folders += [coverage_session(*c) if not regenerate else (shutil.rmtree(out_dir() / f"geomcov_{c[0]}",
                ignore_errors=True), coverage_session(*c))[-1] for c in COVERAGE]
    rows, table = [], []
    for folder in folders:
        for r in geometry_only(folder):
            rows.append(r)
            table.append([r["session"], r["sphere"], f"{r['depth_mm']:+.3f}", f"{r['depth_stderr_mm']:.3f}",
                          f"{r['depth_mm'] / r['depth_stderr_mm']:+.2f}", f"{r['lateral_mm']:.3f}",
                          f"{r['lateral_stderr_mm']:.3f}", f"{r['lateral_mm'] / r['lateral_stderr_mm']:.2f}",
                          f"{r['before_stderr_mm']:.3f}", f"{r['edge_width_px']:.1f}", f"{r['seconds']:.2f}"])
    print_table(["session", "sphere", "depth mm", "sigma", "z", "lateral mm", "sigma", "z", "before", "edge px",
                 "time s"], table, right=set(range(2, 11)))

    def share(sel):
        zd = np.array([abs(r["depth_mm"]) / r["depth_stderr_mm"] for r in sel])
        zl = np.array([r["lateral_mm"] / r["lateral_stderr_mm"] for r in sel])
        zb = np.array([np.hypot(r["depth_mm"], r["lateral_mm"]) / r["before_stderr_mm"] for r in sel])
        return [len(sel), f"{np.mean(zd <= 2):.2f}", f"{np.mean(zl <= 2):.2f}", f"{np.median(zd):.2f}",
                f"{zd.max():.2f}", f"{np.mean(zb <= 2):.2f}"]

    sets = {"set LIMB_EDGE_PX (sample, MC wax, wax_forward, skin1)": [r for r in rows if r["session"] in TRAIN],
            "set SOFT_EDGE_POWER (dipole defocus 4 px)": [r for r in rows if r["session"] in TRAIN_SOFT],
            "checked: sharp edges": [r for r in rows if r["session"] not in TRAIN | TRAIN_SOFT and r["edge_width_px"] == 0],
            "checked: soft edges": [r for r in rows if r["session"] not in TRAIN | TRAIN_SOFT and r["edge_width_px"] > 0],
            "checked: all": [r for r in rows if r["session"] not in TRAIN | TRAIN_SOFT]}
    print()
    print_table(["set", "spheres", "depth <= 2 sigma", "lateral <= 2 sigma", "median depth z", "max depth z",
                 "before: 3D <= 2 sigma"], [[k] + share(v) for k, v in sets.items() if v], right=set(range(1, 7)))
    # LIMB_EDGE_PX as it is set (calibrate.silhouette): on the sharp spheres of TRAIN, the RMS radial residual
    # of the outline (depth error / depth_per_px) less the jackknife's depth part, in quadrature
    train = [r for r in rows if r["session"] in TRAIN and r["edge_width_px"] == 0]
    res = float(np.sqrt(np.mean([(r["depth_mm"] / r["depth_per_px"]) ** 2 for r in train])))
    jk = float(np.sqrt(np.mean([(r["jackknife_depth_mm"] / r["depth_per_px"]) ** 2 for r in train])))
    print(f"\nLIMB_EDGE_PX from {len(train)} sharp spheres of {', '.join(sorted(TRAIN))}: RMS radial residual "
          f"{res:.4f} px, jackknife {jk:.4f} px -> {np.sqrt(max(res ** 2 - jk ** 2, 0.0)):.4f} px "
          f"(in use: {sil.LIMB_EDGE_PX})")
    write_json("bench_geometry_coverage.json", {"info": info, "spheres": rows})
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default=None, help="comma-separated case names")
    ap.add_argument("--radii", default="40,25,15")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--regenerate", action="store_true")
    ap.add_argument("--limb-profile", choices=("fixed", "image"), default=None,
                    help="calibrate.silhouette.LIMB_PROFILE for this run (default: the module's)")
    ap.add_argument("--coverage", action="store_true", help="the stated uncertainty's coverage over COVERAGE")
    args = ap.parse_args(argv)
    if args.limb_profile:
        import calibrate.silhouette as sil
        sil.LIMB_PROFILE = args.limb_profile
    if args.coverage:
        return run_coverage(args.regenerate)
    radii = tuple(float(r) for r in args.radii.split(","))
    names = list(CASES) if not args.only else args.only.split(",")
    from acquire.sim.truth import load_truth
    from calibrate.pipeline import calibrate_session
    from core.errors import UserError

    import calibrate.silhouette as sil
    info = print_header(f"sphere geometry, {args.width} px, radii {args.radii} mm, limb profile {sil.LIMB_PROFILE}")
    rows, data = [], {}
    for name in names:
        folder = session(name, radii, args.regenerate, args.width)
        t0 = time.perf_counter()
        try:
            res = calibrate_session(folder)
        except UserError as exc:
            rows.append([name, "", "refused", "", "", "", "", f"{time.perf_counter() - t0:.1f}", exc.message()[:70]])
            continue
        wall = time.perf_counter() - t0
        truth = {s["id"]: s for s in load_truth(folder)["spheres"]}
        data[name] = {"wall_s": wall, "spheres": {}}
        for s in res.spheres:
            t = truth[s.spec.id]
            dc = float(np.linalg.norm(np.asarray(s.fit.centre_mm) - np.asarray(t["centre_mm"])))
            db = float(np.degrees(s.fit.beta_rad) - t["beta_deg"])
            codes = [w.code for w in res.warnings if getattr(w, "sphere", None) == s.spec.id
                     and w.code.startswith("geometry")]
            t_c = np.asarray(t["centre_mm"], dtype=np.float64)
            e = np.asarray(s.fit.centre_mm) - t_c
            dep = float(e @ t_c) / float(np.linalg.norm(t_c))
            lat = float(np.sqrt(max(dc ** 2 - dep ** 2, 0.0)))
            sd, sl = s.fit.depth_stderr_mm, s.fit.lateral_stderr_mm
            rows.append([name, s.spec.id, f"{dc:.3f}", f"{dep:+.3f}", f"{sd:.3f}", f"{dep / sd:+.1f}",
                         f"{lat:.3f}", f"{sl:.3f}", f"{lat / sl:.1f}", f"{db:+.4f}", ",".join(codes) or "-",
                         f"{wall:.1f}",
                         "; ".join(str(w) for w in res.warnings if getattr(w, "sphere", None) == s.spec.id)[:60]])
            data[name]["spheres"][s.spec.id] = {"centre_error_mm": dc, "depth_error_mm": dep, "lateral_error_mm": lat,
                                                "depth_stderr_mm": sd, "lateral_stderr_mm": sl,
                                                "warning_stderr_mm": s.fit.centre_stderr_mm, "beta_error_deg": db,
                                                "geometry_warnings": codes}
    print_table(["case", "sphere", "centre mm", "depth mm", "sigma", "z", "lateral mm", "sigma", "z", "beta deg",
                 "geometry warn", "time s", "warnings"], rows, right=set(range(2, 10)) | {11})
    write_json(f"bench_geometry_{args.width}px.json", {"info": info, "cases": data})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
