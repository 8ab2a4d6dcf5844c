"""Benchmark (not a test): the cost of measured-LUT shading against Lambert, and of curvature.

    .venv/bin/python bench/bench_viewer.py [--triangles 1000000] [--size 512] [--frames 15]

One torus of about 1M triangles; the same renderer, mesh and camera for both modes; frames are
drawn alternately (measured, Lambert, measured, ...) into the float framebuffer and timed to
``ctx.finish()`` (no read-back), and the median of each is reported with their ratio. The
measured-like LUT is the cdrf baseline (181 x 64) with the paper's view falloff (c = 93.32 deg), so
the shader does exactly what a measured LUT costs: one texture fetch, two angles and an exp.
Also times the per-vertex curvature precomputation of that mesh, and prints machine and date.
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--triangles", type=int, default=1_000_000)
    p.add_argument("--size", type=int, default=512, help="framebuffer side in pixels")
    p.add_argument("--frames", type=int, default=15, help="timed frames per mode")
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

    lut = replace(baseline_lut("cdrf", width=181, height=64, l_d_mm=8.0),
                  view_falloff={"model": "gaussian", "c_deg": 93.32, "a": 0.0})
    ctx = create_offscreen_context()
    renderer = Renderer(ctx, scene, {"measured": lut})
    view = View(width=args.size, height=args.size, ssaa=1, orbit_elevation_rad=math.radians(30))
    cam, light = camera_and_light(scene, view)
    fbo = renderer.framebuffer(args.size, args.size)
    times = {"measured": [], "lambert": []}
    try:
        for i in range(args.frames + 2):
            for mode in ("measured", "lambert") if i % 2 == 0 else ("lambert", "measured"):
                fbo.use()
                ctx.viewport = (0, 0, args.size, args.size)
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                ctx.finish()
                t0 = time.perf_counter()
                renderer.draw(mode, cam, light, gain=view.gain)
                ctx.finish()
                if i >= 2:  # the first two rounds compile shaders and warm caches
                    times[mode].append(time.perf_counter() - t0)
        covered = float((renderer.render("lambert", cam, light)[..., 3] > 0).mean())
        info = ctx.info
    finally:
        renderer.release()
        ctx.release()

    med = {m: statistics.median(t) for m, t in times.items()}
    print(f"bench_viewer  {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"machine       {platform.node()}, {cpu_name()}, {os.cpu_count()} cores, {platform.system()} "
          f"{platform.release()}, Python {platform.python_version()}, numpy {np.__version__}")
    print(f"OpenGL        {info['GL_RENDERER']} ({info['GL_VERSION']})")
    print(f"mesh          torus {n_major} x {n_minor}: {len(mesh.faces):,} triangles, {len(mesh.vertices):,} "
          f"vertices (built in {t_mesh:.2f} s)")
    print(f"curvature     {t_curv:.2f} s (vertex_mean_curvature, rusinkiewicz, {len(mesh.vertices):,} vertices)")
    print(f"frame         {args.size}x{args.size}, {covered:.0%} of pixels covered, median of {args.frames} frames")
    for m in ("measured", "lambert"):
        t = np.array(times[m]) * 1e3
        print(f"  {m:<9}   {med[m] * 1e3:8.1f} ms  (min {t.min():.1f}, max {t.max():.1f})")
    print(f"ratio         measured / Lambert = {med['measured'] / med['lambert']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
