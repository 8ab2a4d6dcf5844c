"""Benchmark (not a test): the cost of measured-LUT shading against Lambert, and of curvature.

    .venv/bin/python bench/bench_viewer.py [--triangles 1000000] [--size 512] [--frames 21]

One torus of about 1M triangles; the same renderer, mesh and camera for every mode; frames are
drawn in turn (each round in the reverse order of the last) into the float framebuffer and timed to
``ctx.finish()`` (no read-back). The measured-like LUT is the cdrf baseline (181 x 64, theta axis)
with three view falloffs, each the shader a measured LUT compiles to: the paper's Gaussian
(c = 93.32 deg: one fetch, two angles and an exp, the figure in README.md), the Fresnel law that
calibrate picks on real data (eta = 1.41), and Fresnel per channel (``cdrf_view_falloff`` a vec3).

Each mode's median frame time is reported as wall clock and as the CPU time of the process (all of
llvmpipe's threads): on a shared 2-core VM the wall clock jumps between "both cores" and "one core"
as other work comes and goes, the CPU time much less. The ratio to Lambert is given both ways, and
the spread (quartiles) of the ratio within a round. Also times the per-vertex curvature
precomputation of that mesh, and prints machine, load and date.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from bench.bench_common import cpu_name  # noqa: E402

#: The view falloffs timed, each a measured LUT's ``view_falloff``.
FALLOFFS = {
    "gaussian": {"model": "gaussian", "c_deg": 93.32, "a": 0.0},
    "fresnel": {"model": "fresnel", "eta": 1.41},
    "fresnel-rgb": {"model": "fresnel", "eta": 1.41,
                    "per_channel": {"R": {"eta": 1.44}, "G": {"eta": 1.41}, "B": {"eta": 1.37}}},
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--triangles", type=int, default=1_000_000)
    p.add_argument("--size", type=int, default=512, help="framebuffer side in pixels")
    p.add_argument("--frames", type=int, default=21, help="timed frames per mode")
    args = p.parse_args(argv)

    import numpy as np

    from lut.baselines import baseline_lut
    from lut.curvature import vertex_mean_curvature
    from lut.mesh import torus
    from viewer.preview import View, camera_and_light
    from viewer.render import Renderer, create_offscreen_context
    from viewer.scene import scene_from_arrays

    n_minor = max(3, int(round(math.sqrt(args.triangles / 4))))
    n_major = max(3, int(round(args.triangles / (2 * n_minor))))
    t0 = time.perf_counter()
    mesh = torus(30.0, 10.0, n_major, n_minor)
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    kappa = vertex_mean_curvature(mesh.vertices, mesh.faces)
    t_curv = time.perf_counter() - t0
    scene = scene_from_arrays(mesh.vertices, mesh.faces, kappa, normals=mesh.normals, up="y")

    base = baseline_lut("cdrf", width=181, height=64, l_d_mm=8.0)
    ctx = create_offscreen_context()
    # one renderer per falloff (each draws "measured" with its LUT); Lambert from the first
    renderers = {name: Renderer(ctx, scene, {"measured": replace(base, view_falloff=f)})
                 for name, f in FALLOFFS.items()}
    draws = {"lambert": (renderers["gaussian"], "lambert"), **{n: (r, "measured") for n, r in renderers.items()}}
    view = View(width=args.size, height=args.size, ssaa=1, orbit_elevation_rad=math.radians(30))
    cam, light = camera_and_light(scene, view)
    fbo = renderers["gaussian"].framebuffer(args.size, args.size)
    wall = {m: [] for m in draws}
    cpu = {m: [] for m in draws}
    try:
        for i in range(args.frames + 2):
            for name in list(draws) if i % 2 == 0 else list(draws)[::-1]:
                renderer, mode = draws[name]
                fbo.use()
                ctx.viewport = (0, 0, args.size, args.size)
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                ctx.finish()
                t0, c0 = time.perf_counter(), time.process_time()
                renderer.draw(mode, cam, light, gain=view.gain)
                ctx.finish()
                if i >= 2:  # the first two rounds compile shaders and warm caches
                    wall[name].append(time.perf_counter() - t0)
                    cpu[name].append(time.process_time() - c0)
        covered = float((renderers["gaussian"].render("lambert", cam, light)[..., 3] > 0).mean())
        info = ctx.info
    finally:
        for r in renderers.values():
            r.release()
        ctx.release()

    print(f"bench_viewer  {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"machine       {platform.node()}, {cpu_name()}, {os.cpu_count()} cores, {platform.system()} "
          f"{platform.release()}, Python {platform.python_version()}, numpy {np.__version__}, "
          f"load {os.getloadavg()[0]:.2f}")
    print(f"OpenGL        {info['GL_RENDERER']} ({info['GL_VERSION']})")
    print(f"mesh          torus {n_major} x {n_minor}: {len(mesh.faces):,} triangles, {len(mesh.vertices):,} "
          f"vertices (built in {t_mesh:.2f} s)")
    print(f"curvature     {t_curv:.2f} s (vertex_mean_curvature, rusinkiewicz, {len(mesh.vertices):,} vertices)")
    print(f"frame         {args.size}x{args.size}, {covered:.0%} of pixels covered, median of {args.frames} frames")
    print(f"  {'mode':<22} {'wall ms':>8} {'(min-max)':>15} {'CPU ms':>8}   ratio to Lambert: wall, CPU "
          f"(quartiles of the CPU ratio within a round)")
    base_wall, base_cpu = np.array(wall["lambert"]), np.array(cpu["lambert"])
    for name in draws:
        w, c = np.array(wall[name]), np.array(cpu[name])
        label = "lambert" if name == "lambert" else f"measured, {name}"
        q1, q3 = np.percentile(c / base_cpu, [25, 75])
        print(f"  {label:<22} {np.median(w) * 1e3:8.1f} {f'({w.min() * 1e3:.1f}-{w.max() * 1e3:.1f})':>15} "
              f"{np.median(c) * 1e3:8.1f}   {np.median(w) / np.median(base_wall):.3f}, "
              f"{np.median(c) / np.median(base_cpu):.3f} ({q1:.3f}-{q3:.3f})")
    g = statistics.median(wall["gaussian"]) / statistics.median(wall["lambert"])
    print(f"ratio         measured (gaussian) / Lambert = {g:.3f} wall, "
          f"{statistics.median(cpu['gaussian']) / statistics.median(cpu['lambert']):.3f} CPU (target 1.15)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
