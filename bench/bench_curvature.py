"""Accuracy and speed of the mean-curvature estimators, side by side.

Usage: ``python bench/bench_curvature.py [--repeat N] [--skip-million]``

For each method and mesh: relative RMS and max error against analytic H, and the wall time
(best of ``--repeat`` runs). Then the time for a 1M-vertex mesh (the brief: < 5 s, default method).
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lut.curvature import METHODS, vertex_areas, vertex_mean_curvature  # noqa: E402
from lut.mesh import icosphere, mesh_from_arrays, torus, uv_ellipsoid  # noqa: E402


def ellipsoid_h(p: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    d = np.array([a * a, b * b, c * c])
    g = 2.0 * p / d
    hess = 2.0 / d
    g2 = (g * g).sum(axis=1)
    return (g2 * hess.sum() - (g * g * hess).sum(axis=1)) / (2.0 * g2 ** 1.5)


def torus_h(p: np.ndarray, major: float, minor: float) -> np.ndarray:
    cos_v = (np.hypot(p[:, 0], p[:, 1]) - major) / minor
    return (major + 2.0 * minor * cos_v) / (2.0 * minor * (major + minor * cos_v))


def hull_ellipsoid(n: int, seed: int):
    from scipy.spatial import ConvexHull

    x = np.random.default_rng(seed).normal(size=(n, 3))
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * [3.0, 2.0, 1.0]
    f = ConvexHull(x).simplices.astype(np.int64)
    p = x[f]
    inward = (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) * p.mean(axis=1)).sum(axis=1) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    m = mesh_from_arrays(x, f)
    return m.vertices, m.faces, ellipsoid_h(m.vertices, 3.0, 2.0, 1.0)


def cases():
    for s in (3, 5, 7):
        m = icosphere(1.0, s)
        yield f"icosphere r=1 s={s}", m.vertices, m.faces, np.ones(len(m.vertices))
    for n in (32, 128, 512):
        m = uv_ellipsoid(3.0, 2.0, 1.0, 2 * n, n)
        yield f"ellipsoid 3:2:1 {2 * n}x{n}", m.vertices, m.faces, ellipsoid_h(m.vertices, 3.0, 2.0, 1.0)
    for n in (32, 128, 512):
        m = torus(2.0, 0.5, 2 * n, n)
        yield f"torus R=2 r=0.5 {2 * n}x{n}", m.vertices, m.faces, torus_h(m.vertices, 2.0, 0.5)
    m = icosphere(1.0, 5)
    edge = float(np.linalg.norm(m.vertices[m.faces[:, 0]] - m.vertices[m.faces[:, 1]], axis=1).mean())
    for rel in (0.01, 0.05):
        v = m.vertices + np.random.default_rng(1).normal(0.0, rel * edge, m.vertices.shape)
        yield f"icosphere s=5 + noise {rel:.0%} edge", v, m.faces, np.ones(len(v))
    for n in (3000, 30000):
        v, f, t = hull_ellipsoid(n, 7)
        yield f"irregular hull ellipsoid {n} pts", v, f, t


def timed(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per timing, best kept (default 3)")
    parser.add_argument("--skip-million", action="store_true", help="leave out the 1M-vertex timing")
    args = parser.parse_args(argv)

    print(f"date      {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"machine   {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"python    {platform.python_version()}, numpy {np.__version__}")
    print()
    head = f"{'mesh':36s} {'V':>8s} | " + " | ".join(f"{m:>12s} rms   max    time s" for m in METHODS)
    print(head)
    print("-" * len(head))
    for name, v, f, truth in cases():
        cols = []
        scale = np.sqrt(np.mean(truth ** 2))
        for method in METHODS:
            h, t = timed(lambda: vertex_mean_curvature(v, f, method=method), args.repeat)
            rms = np.sqrt(np.mean((h - truth) ** 2)) / scale
            worst = np.abs(h - truth).max() / scale
            cols.append(f"{rms:18.2e} {worst:7.1e} {t:8.4f}")
        print(f"{name:36s} {len(v):8d} | " + " | ".join(cols))
    print("(rms, max: relative to the RMS of the analytic H; noise cases against 1/r)")

    if not args.skip_million:
        print()
        m = uv_ellipsoid(1.0, 0.8, 0.5, 1414, 708)
        print(f"1M-vertex mesh: uv_ellipsoid 1414x708, {len(m.vertices):,} vertices, {len(m.faces):,} faces")
        for method in METHODS:
            _, t = timed(lambda: vertex_mean_curvature(m.vertices, m.faces, method=method), args.repeat)
            print(f"  vertex_mean_curvature {method:13s} {t:6.2f} s (best of {args.repeat})"
                  + ("   limit 5 s: ok" if method == "rusinkiewicz" and t < 5 else ""))
        _, t = timed(lambda: vertex_areas(m.vertices, m.faces), args.repeat)
        print(f"  vertex_areas                        {t:6.2f} s")
        _, t = timed(lambda: mesh_from_arrays(m.vertices, m.faces), 1)
        print(f"  mesh_from_arrays (weld, checks)     {t:6.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
