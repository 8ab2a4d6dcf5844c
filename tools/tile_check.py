"""The flat tile's kappa = 0 row against the simulator's truth, on three simulated sessions.

    .venv/bin/python tools/tile_check.py [--width 640] [--out DIR]

Sessions (spheres 50, 30, 20 mm, a 30 mm tile at the default angles): diffusion only (the view law
exactly Fresnel), the default physics (with single scattering), and a 3-angle light sweep (30, 60,
90 deg). Prints, per measured angle, the error against the truth and the stated uncertainty, then the
row's largest error relative to its maximum, the largest |error| / sigma, and the time taken.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def run(folder: Path, *, width: int, light_angles=None, **sim) -> None:
    from acquire.engine import run_capture
    from acquire.plan import plan_session
    from acquire.session import read_session, write_session
    from acquire.sim.rig import SimConfig, make_sim_rig
    from calibrate.pipeline import CalibrationOptions, calibrate_session

    s = plan_session(folder, radii_mm=(50, 30, 20), darks=1, tile_size_mm=30.0, light_angles_deg=light_angles)
    write_session(s)
    s = read_session(folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=width, seed=5, **sim)), s).status == "complete"
    t0 = time.perf_counter()
    res = calibrate_session(folder, CalibrationOptions(workers=1))
    dt = time.perf_counter() - t0
    tile = res.tiles[0]
    p = tile.profile
    truth = json.loads((folder / "truth.json").read_text())
    th, tr = np.array(truth["theta_deg"]), np.array(truth["tiles"][0]["profile_phi0"]["gray"])
    for k in tile.knots:
        tv = np.interp(k["theta_deg"], th, tr)
        print(f"  theta {k['theta_deg']:5.1f} phi {k['phi_deg']:5.1f} pixels {k['pixels']:5d} "
              f"error {100 * (k['value'][0] / tv - 1):+.3f} %  stderr {100 * k['stderr'][0] / tv:.3f} %  "
              f"view model {100 * k['view_model_stderr'][0] / tv:.3f} %")
    true = np.interp(p.theta_deg, th, tr)
    lit = p.theta_deg < 90
    err = p.corrected[lit, 0] - true[lit]
    sigma = np.sqrt(p.stderr[lit, 0] ** 2 + p.model_stderr[lit, 0] ** 2)
    print(f"  row: max |error| {100 * np.abs(err).max() / true.max():.2f} % of its maximum, "
          f"max |error| / sigma {np.max(np.abs(err) / np.maximum(sigma, 1e-12)):.1f}; calibrate {dt:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    base = args.out or Path(tempfile.mkdtemp(prefix="tile_check_"))
    for name, kw in (("diffusion only", {"single_scatter": False}), ("default physics, light at 90 deg", {}),
                     ("default physics, sweep 30 60 90", {"light_angles": (30.0, 60.0, 90.0)})):
        print(name)
        run(base / name.split(",")[0].replace(" ", "_") / name.split(",")[-1].strip().replace(" ", "_"),
            width=args.width, **kw)


if __name__ == "__main__":
    main()
