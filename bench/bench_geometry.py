"""Sphere-centre error and run time per case, side by side (benchmark, not a test; issues 13 and 15).

    .venv/bin/python bench/bench_geometry.py [--only name,...] [--regenerate] [--radii 40,25,15]
                                             [--limb-profile fixed|image]

Each case is a simulated 640 px session (one light at 90 deg, one 0.25 s exposure, one dark),
generated once into ``bench/out/geom_<name>/`` and reused while its settings match:

- ``dipole``: the default simulator (dipole + single scattering), clean;
- ``defocus4+cup``: the same with 4 px of defocus and a dark turntable cup hiding 15 % of each outline;
- ``mc <medium>``: Monte Carlo physics (acquire/sim/mc_tables/<medium>.npz) -- light transport the
  calibration's limb model does not assume.

Printed per case and sphere: the 3D centre error (mm) against truth.json, the centre's stated
standard uncertainty (``SphereFit.centre_stderr_mm``, a jackknife over 12 sectors of the outline) and
the ratio of the two, the beta error (deg), the geometry warnings calibrate gave (code), and the
calibration's wall time (of the whole session, all its spheres).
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

CASES = {
    "dipole": {},
    "defocus4+cup": {"defocus_px": 4.0, "support_cover": 0.15},
    "defocus4": {"defocus_px": 4.0},
    "mc wax": {"physics": "mc", "mc_medium": "wax"},
    "mc wax_forward": {"physics": "mc", "mc_medium": "wax_forward"},
    "mc skin1": {"physics": "mc", "mc_medium": "skin1"},
}


def session(name: str, radii, regenerate: bool = False, width: int = 640, seed: int = 4) -> Path:
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig

    sim = {"width_px": width, "seed": seed, **CASES[name]}
    stamp_val = {"sim": sim, "radii": list(radii)}
    folder = out_dir() / f"geom_{name.replace(' ', '_').replace('+', '_')}_{width}px"
    stamp = folder / "bench_settings.json"
    if not regenerate and stamp.exists() and json.loads(stamp.read_text()) == stamp_val:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    s = plan_session(folder, radii_mm=tuple(radii), darks=1, exposures_s=(0.25,))
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(**sim)), s).status == "complete"
    stamp.write_text(json.dumps(stamp_val))
    return folder


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default=None, help="comma-separated case names")
    ap.add_argument("--radii", default="40,25,15")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--regenerate", action="store_true")
    ap.add_argument("--limb-profile", choices=("fixed", "image"), default=None,
                    help="calibrate.silhouette.LIMB_PROFILE for this run (default: the module's)")
    args = ap.parse_args(argv)
    if args.limb_profile:
        import calibrate.silhouette as sil
        sil.LIMB_PROFILE = args.limb_profile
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
            se = float(getattr(s.fit, "centre_stderr_mm", float("nan")))
            rows.append([name, s.spec.id, f"{dc:.3f}", f"{se:.3f}", f"{dc / se:.1f}" if se > 0 else "-",
                         f"{db:+.4f}", ",".join(codes) or "-", f"{wall:.1f}",
                         "; ".join(str(w) for w in res.warnings if getattr(w, "sphere", None) == s.spec.id)[:70]])
            data[name]["spheres"][s.spec.id] = {"centre_error_mm": dc, "centre_stderr_mm": se, "beta_error_deg": db,
                                                "geometry_warnings": codes}
    print_table(["case", "sphere", "centre mm", "stderr mm", "err/se", "beta deg", "geometry warn", "time s",
                 "warnings"], rows, right={2, 3, 4, 5, 7})
    write_json(f"bench_geometry_{args.width}px.json", {"info": info, "cases": data})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
