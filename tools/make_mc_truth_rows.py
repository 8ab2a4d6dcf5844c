"""Truth rows L(theta, phi = 0) of spheres the rig tables do not photograph, made independently of them.

    python tools/make_mc_truth_rows.py [--media wax wax_forward skin1] [--radii 3 5 8 10] [--photons 1200000]

Two files are made with it: tests/data/mc_small_rows.npz (the defaults: the material fit's rows below the
spheres) and tests/data/mc_extra_rows.npz (``--radii 18 27 60 500 --seed 29 --out tests/data/mc_extra_rows.npz``,
made in two runs, 18 27 and 500 60, whose runs' seeds are the same as one's: the interpolated and flat-limit rows of
the accuracy figures, bench/bench_mc_accuracy.py; the rig tables' own rows there hold 200-300k photons, 0.5-1.3 %
RMS noise).

Per medium of acquire/sim/media.py, radius and channel one core.mc sphere run with its own seed (not the
committed tables' nor the surrogate's); only the next-event phi = 0 row and its standard error are kept
(the full tables of acquire/sim/mc_tables are not needed for a row). Written whole or not at all.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from acquire.sim.media import medium
    from core import mc, mcsurrogate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--media", nargs="+", default=["wax", "wax_forward", "skin1"])
    ap.add_argument("--radii", type=float, nargs="+", default=[3.0, 5.0, 8.0, 10.0])
    ap.add_argument("--photons", type=int, default=1_200_000)
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--out", type=Path, default=ROOT / "tests" / "data" / "mc_small_rows.npz")
    args = ap.parse_args(argv)
    arrays, runs = {}, {}
    for name in args.media:
        spec = medium(name)
        for r in args.radii:
            for c in range(3):
                albedo, st = spec.channel(c)
                seed = int(np.random.SeedSequence([args.seed, c, int(round(r * 1000)), len(name)]).generate_state(1)[0])
                t0 = time.perf_counter()
                tab = mc.simulate_sphere(albedo=albedo, g=spec.g, eta=spec.eta, optical_radius=r * st,
                                         n_photons=args.photons, seed=seed, n_u=2, n_psi=1)
                key = f"{name}_r{r:g}_c{c}"
                arrays[key + "_phi0"], arrays[key + "_phi0_se"] = tab.phi0, tab.phi0_se
                runs[key] = {"seed": seed, "seconds": round(time.perf_counter() - t0, 2)}
                print(f"{key}: {time.perf_counter() - t0:.1f} s", flush=True)
    header = {"format": "cdrf-mc-rows/1", "version": mc.VERSION, "media": args.media, "radii_mm": args.radii,
              "photons": args.photons, "n_theta": 45, "runs": runs,
              "units": "radiance for unit collimated irradiance E0 = 1 (core.mc)"}
    mcsurrogate.write_atomic(args.out, header, arrays)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
