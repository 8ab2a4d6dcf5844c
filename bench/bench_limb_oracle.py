"""The silhouette's limb law against the best any limb law can do (benchmark, not a test; issue 13).

    .venv/bin/python bench/bench_limb_oracle.py [--media wax,wax_forward,skin1] [--seeds 2031,101,102,103,104]
                                                [--sweep-seeds 2031,101,102]

The edge estimator's bias is measured on a model of the sphere's limb (``calibrate.silhouette._limb_bias``),
so the centres rest on how bright that model's last pixels before the outline are. Here the model is
shaded three ways on the same Monte Carlo sessions (bench/bench_mc_accuracy.py's rig, 640 px, the 8 radii,
one light at 90 deg or the 5-angle sweep, one session per seed): the fixed lit profile max(cos theta, 0) +
0.03 (``LIMB_PROFILE = "fixed"``), the sphere's own profile read from its image (``"image"``, the default),
and the oracle -- the Monte Carlo table the session was rendered from, put in the limb model's place
(``acquire.sim.mctable.load_radiance``). The oracle is not a calibration (it knows the medium); it shows how
far each law is from its own best, apart from the noise and the outline's geometry that no law changes.

Printed per medium and setup, over all its spheres and seeds: each law's RMS distance from the oracle's
centres along the line of sight, the worst centre error against truth.json and the share beyond 0.3 mm
(issue 13's target at 640 px), the share of depth errors within 2 stated sigma, and the geometry's time per
sphere. The geometry alone is fitted (``bench_geometry.geometry_only``: the groups' consensus, no profiles).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench.bench_common import out_dir, print_header, print_table, write_json  # noqa: E402

LAWS = ("fixed", "image", "oracle")


def session_folder(medium: str, setup: str, seed: int) -> Path:
    """bench_mc_accuracy's session for seed 2031, else one of its rig at another seed (made once)."""
    import bench_mc_accuracy as mca

    if seed == mca.SEED:
        folder = out_dir() / f"mc_acc_{medium}_{setup}"
    else:
        folder = out_dir() / f"limb_oracle_{medium}_{setup}_{seed}"
    if not (folder / "session.toml").exists():
        keep, mca.SEED = mca.SEED, seed
        try:
            mca.generate(folder, medium, mca.SETUPS[setup], mca.exposures_for(medium, setup))
        finally:
            mca.SEED = keep
    return folder


def geometry(folder: Path, law: str, medium: str) -> tuple[list[dict], float]:
    """bench_geometry.geometry_only's rows with the limb model shaded by ``law``, and the seconds per sphere."""
    import bench_geometry as bg

    import calibrate.silhouette as sil
    from acquire.sim.mctable import load_radiance

    keep_profile, keep_model, keep_bias = sil.LIMB_PROFILE, sil.SphereRadiance, sil._limb_bias
    radius = {}

    def bias(camera, centre_mm, radius_mm, *a, **k):     # note the sphere the limb model is made for
        radius["mm"] = radius_mm
        return keep_bias(camera, centre_mm, radius_mm, *a, **k)

    sil.LIMB_PROFILE = "fixed" if law == "fixed" else "image"
    if law == "oracle":
        sil._limb_bias = bias
        sil.SphereRadiance = lambda *a, **k: load_radiance(medium, radius["mm"])
    try:
        t0 = time.perf_counter()
        rows = bg.geometry_only(folder)
        return rows, (time.perf_counter() - t0) / max(len(rows), 1)
    finally:
        sil.LIMB_PROFILE, sil.SphereRadiance, sil._limb_bias = keep_profile, keep_model, keep_bias


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--media", default="wax,wax_forward,skin1")
    ap.add_argument("--seeds", default="2031,101,102,103,104", help="one-light sessions")
    ap.add_argument("--sweep-seeds", default="2031,101,102", help="light-sweep sessions")
    args = ap.parse_args(argv)
    info = print_header("limb law against the oracle (the Monte Carlo field in the limb model), 640 px")
    table, data = [], []
    for medium in args.media.split(","):
        for setup, seeds in (("single", args.seeds), ("sweep", args.sweep_seeds)):
            got = {law: [] for law in LAWS}
            secs = {law: [] for law in LAWS}
            for seed in (int(s) for s in seeds.split(",") if s):
                folder = session_folder(medium, setup, seed)
                for law in LAWS:
                    rows, s = geometry(folder, law, medium)
                    got[law] += rows
                    secs[law].append(s)
            oracle = np.array([r["depth_mm"] for r in got["oracle"]])
            for law in LAWS:
                depth = np.array([r["depth_mm"] for r in got[law]])
                err = np.hypot(depth, [r["lateral_mm"] for r in got[law]])
                z = np.abs(depth) / np.array([r["depth_stderr_mm"] for r in got[law]])
                rec = {"medium": medium, "setup": setup, "law": law, "spheres": len(depth),
                       "rms_from_oracle_mm": float(np.sqrt(np.mean((depth - oracle) ** 2))),
                       "worst_mm": float(err.max()), "beyond_0p3": float(np.mean(err > 0.3)),
                       "within_2_sigma": float(np.mean(z <= 2.0)), "s_per_sphere": float(np.mean(secs[law]))}
                data.append(rec)
                table.append([medium, setup, law, rec["spheres"], f"{rec['rms_from_oracle_mm']:.3f}",
                              f"{rec['worst_mm']:.2f}", f"{100 * rec['beyond_0p3']:.0f}",
                              f"{100 * rec['within_2_sigma']:.0f}", f"{rec['s_per_sphere']:.2f}"])
    print_table(["medium", "setup", "limb law", "spheres", "RMS from oracle mm", "worst mm", "> 0.3 mm %",
                 "depth <= 2 sigma %", "s / sphere"], table, right=set(range(3, 9)))
    write_json("bench_limb_oracle.json", {"info": info, "rows": data})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
