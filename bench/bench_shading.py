"""Benchmark: LUT shading against the light transport it approximates (the simulator's radiance).

A LUT built straight from the simulator's phi = 0 profiles at the paper's radii, with the exit
Fresnel view law, shades a sphere exactly as the viewer and the exported snippet do
(``lut.shaders.shade_reference``, which the GPU matches to 3e-6); the simulator renders the same
sphere with its full model (diffusion + single scattering). Printed: relative RMS error over the
lit sphere per radius (including radii between the measured ones) and the time per frame of each.

    .venv/bin/python bench/bench_shading.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_common import print_header, print_table  # noqa: E402


def main() -> int:
    from core.optics import PinholeCamera, intersect_sphere
    from core.dipole import exitance_profile
    from core.radiance import Medium, SphereRadiance
    from lut.build import ProfileRow, build_lut
    from lut.shaders import shade_reference

    print_header("LUT shading against the simulator's radiance")
    m = Medium.from_lengths()
    rows, models = [], {}
    for r in (50.0, 45.0, 40.0, 35.0, 30.0, 25.0, 20.0, 15.0, 27.5, 17.5):
        t, p = exitance_profile(r, m)
        models[r] = SphereRadiance(t, p, m.eta, "fresnel", medium=m, g=0.5)
        if r in (50.0, 45.0, 40.0, 35.0, 30.0, 25.0, 20.0, 15.0):
            th = np.degrees(t)
            g = models[r].profile_phi0(t).mean(axis=1, keepdims=True)
            rows.append(ProfileRow(1.0 / r, th, g, 1e-3 * g, np.ones(th.size, bool), (0.0, 180.0)))
    vf = {"model": "fresnel", "eta": m.eta}
    lut = build_lut(rows, width=181, height=64, view_falloff=vf, anchor_eta=m.eta).lut
    cam = PinholeCamera.from_sensor(width_px=640, height_px=456, sensor_width_mm=23.4, focal_length_mm=34.0)
    light = np.array([-1.0, 0.0, 0.0])
    table = []
    for r, model in sorted(models.items()):
        ys, xs = np.mgrid[0:cam.height_px, 0:cam.width_px].astype(np.float64)
        rays = cam.rays(xs, ys)
        tt, n = intersect_sphere(rays, np.array([0.0, 0.0, 320.0]), r)
        hit = np.isfinite(tt)
        n, v = n[hit], -rays[hit]
        t0 = time.perf_counter()
        truth = model.radiance_vectors(n, light, v).mean(axis=1)
        t1 = time.perf_counter()
        shaded = shade_reference(lut, n, light, v, np.full(n.shape[0], 1.0 / r))[:, 0]
        t2 = time.perf_counter()
        k = float(np.dot(truth, shaded) / np.dot(shaded, shaded))      # one scale (the LUT's is conventional)
        lit = truth > 0.05 * truth.max()
        err = float(np.sqrt(np.mean((k * shaded[lit] - truth[lit]) ** 2)) / np.sqrt(np.mean(truth[lit] ** 2)))
        table.append([f"{r:g}", "measured" if r in (50, 45, 40, 35, 30, 25, 20, 15) else "between",
                      f"{100 * err:.2f} %", f"{1000 * (t1 - t0):.0f} ms", f"{1000 * (t2 - t1):.0f} ms"])
    print_table(["radius mm", "row", "rel. RMS (truth >= 5 % of max)", "simulator", "LUT shading (numpy)"], table)
    print("the residual is the view model: Fresnel alone, against transport that also has single scattering")
    return 0


if __name__ == "__main__":
    sys.exit(main())
