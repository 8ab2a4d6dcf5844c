"""LUT resolution against reconstruction error and file size; interpolation methods against a truth LUT.

Usage: ``python bench/bench_lut.py [--truth-rows N] [--skip-sample]``

1. Resolution: a LUT built from the simulator's profiles at the paper's 8 radii, at sizes from
   16 x 4 to 720 x 280, read the way a shader reads it (bilinear, texel centres, clamp to edge)
   and compared with the full 720 x 280 table: max and RMS error in 8-bit steps (1/255 of the
   LUT's scale), and the bytes of lut.exr (FLOAT and HALF, ZIP) and of a 16-bit PNG. Then the
   sizes ``--max-error`` picks for 2, 1, 0.5 and 0.25 steps, on the theta and the N.L axis.
2. Methods: the truth LUT is the simulator's physical profile (``core.dipole``) at
   ``--truth-rows`` curvatures; each interpolation method builds the LUT from only the 8 paper
   radii, (a) from the simulator's exact profiles, (b) from the calibrated sample session (noise,
   view-falloff correction and the fill of unseen angles included). Error against the truth in
   8-bit steps, in the anchor gap (0 .. 1/50 /mm) and between the spheres (1/50 .. 1/15 /mm), with
   the build time.

Not a test: prints tables, with the machine and the date.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.splines import METHODS  # noqa: E402
from lut.build import STEP_8BIT, ProfileRow, build_lut, lut_function  # noqa: E402
from lut.io import Lut, write_lut  # noqa: E402
from lut.resolution import FULL_SIZE, choose_size, reconstruct  # noqa: E402

PAPER_RADII = (50, 45, 40, 35, 30, 25, 20, 15)
THETA = np.arange(0.5, 180.0, 1.0)


def header() -> None:
    cpu = "unknown CPU"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"bench_lut: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print(f"machine: {platform.node()}, {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}")
    print(f"python {platform.python_version()}, numpy {np.__version__}")
    print()


def sim_gray(radius_mm: float, medium) -> np.ndarray:
    from core.dipole import exitance_profile

    theta, m = exitance_profile(radius_mm, medium, n_theta=181, n_psi=61)
    return np.interp(THETA, np.degrees(theta), m.mean(axis=1))


def sim_rows(medium) -> list[ProfileRow]:
    rows = []
    for r in PAPER_RADII:
        v = sim_gray(r, medium)[:, None]
        rows.append(ProfileRow(1.0 / r, THETA, v, 1e-4 * v + 1e-9, np.ones(THETA.size, bool), (0.0, 180.0)))
    return sorted(rows, key=lambda r: r.kappa_per_mm)


def file_bytes(values: np.ndarray, folder: Path) -> tuple[int, int, int]:
    import cv2

    lut = Lut(values=values)
    a = write_lut(lut, folder / "f.exr")
    b = write_lut(lut, folder / "h.exr", half=True)
    png = folder / "p.png"
    cv2.imwrite(str(png), np.clip(np.rint(values / max(1.0, float(values.max())) * 65535), 0, 65535)
                .astype(np.uint16)[:, :, ::-1])
    return a.stat().st_size, b.stat().st_size, png.stat().st_size


def bench_resolution(rows) -> None:
    print("== 1. resolution against error and bytes (simulated wax, 8 paper radii, knot-aware)")
    f = lut_function(rows)
    wf, hf = FULL_SIZE
    ref = f.grid(wf, hf)
    sizes = [(16, 4), (32, 8), (45, 16), (64, 16), (91, 32), (128, 32), (181, 64), (256, 64), (362, 128),
             (512, 128), (720, 280)]
    tmp = Path(tempfile.mkdtemp(prefix="bench_lut_"))
    try:
        print(f"{'size':>9} {'texels':>7} {'max steps':>10} {'RMS steps':>10} {'EXR float B':>12} {'EXR half B':>11}"
              f" {'PNG16 B':>8}")
        for w, h in sizes:
            vals = f.grid(w, h)
            d = reconstruct(vals, wf, hf) - ref
            fb, hb, pb = file_bytes(vals.astype(np.float32), tmp)
            print(f"{w:>4}x{h:<4} {w * h:>7} {np.abs(d).max() / STEP_8BIT:>10.3f} "
                  f"{np.sqrt(np.mean(d ** 2)) / STEP_8BIT:>10.4f} {fb:>12} {hb:>11} {pb:>8}")
        print()
        print("sizes that --max-error picks (smallest texel count within the limit):")
        print(f"{'limit steps':>11} {'u axis':>7} {'size':>9} {'max steps':>10} {'EXR half B':>11} {'search s':>9}")
        for steps in (2.0, 1.0, 0.5, 0.25):
            for axis in ("theta", "ndotl"):
                if axis == "theta":
                    table = f.grid
                else:
                    def table(w, h):
                        u = (np.arange(w) + 0.5) / w
                        theta = np.degrees(np.arccos(np.clip(-1 + 2 * u, -1, 1)))
                        kappa = (np.arange(h) + 0.5) / h * 0.07
                        return f(theta, kappa)
                t0 = time.perf_counter()
                c = choose_size(table, max_error=steps * STEP_8BIT, full_size=FULL_SIZE, quantize="float16")
                dt = time.perf_counter() - t0
                _, hb, _ = file_bytes(table(c.width, c.height).astype(np.float32), tmp)
                print(f"{steps:>11g} {axis:>7} {c.width:>4}x{c.height:<4} {c.max_error / STEP_8BIT:>10.3f} "
                      f"{hb:>11} {dt:>9.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print()


def truth_table(medium, n_rows: int, kappa_top: float):
    kappa = np.linspace(0.0, kappa_top, n_rows + 1)[1:]
    t0 = time.perf_counter()
    truth = np.stack([sim_gray(1.0 / k, medium) for k in kappa])
    return kappa, truth, time.perf_counter() - t0


def method_table(label, rows, kappa, truth, flat_rows) -> None:
    print(f"-- {label}")
    print(f"{'method':>13} {'max all':>8} {'RMS all':>8} {'max anchor gap':>15} {'max between':>12} "
          f"{'build 181x64 ms':>16}")
    # one normalisation for the truth: the builder's, from the flattest measured row of the truth itself
    amp_truth = lut_function(flat_rows).amplitude[0]
    t_norm = truth / amp_truth
    gap = kappa < 1.0 / 50
    for m in METHODS:
        f = lut_function(rows, method=m)
        got = f(THETA, kappa)[..., 0]
        e = np.abs(got - t_norm) / STEP_8BIT
        t0 = time.perf_counter()
        for _ in range(3):
            build_lut(rows, method=m)
        ms = (time.perf_counter() - t0) / 3 * 1e3
        print(f"{m:>13} {e.max():>8.2f} {np.sqrt(np.mean(e ** 2)):>8.3f} {e[gap].max():>15.2f} "
              f"{e[~gap].max():>12.2f} {ms:>16.1f}")
    print()


def sample_rows():
    """The bundled sample session calibrated (the default options), as builder rows."""
    from calibrate.pipeline import calibrate_session
    from app.calibrate_job import profile_rows

    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="bench_lut_"))
    try:
        dst = tmp / "sample_session"
        shutil.copytree(root / "fixtures" / "sample_session", dst)
        result = calibrate_session(dst)
        return profile_rows(result)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--truth-rows", type=int, default=48, help="curvatures of the truth LUT (default 48)")
    ap.add_argument("--skip-sample", action="store_true", help="leave out the calibrated sample session")
    args = ap.parse_args(argv)
    from core.radiance import Medium

    header()
    medium = Medium.from_lengths()
    rows = sim_rows(medium)
    bench_resolution(rows)
    print(f"== 2. interpolation methods against the truth (simulated wax, {args.truth_rows} curvatures "
          "0..1/15 /mm; errors in 8-bit steps)")
    kappa, truth, dt = truth_table(medium, args.truth_rows, 1.0 / 15)
    print(f"truth LUT: {truth.shape[0]} rows x {truth.shape[1]} angles from the simulator in {dt:.1f} s")
    gaps = np.diff([r.kappa_per_mm for r in rows])
    print(f"knots: flat anchor + {len(rows)} spheres; gaps between spheres {gaps.min():.5f}..{gaps.max():.5f} /mm "
          f"({gaps.max() / gaps.min():.1f}-fold)")
    print()
    method_table("(a) from the simulator's exact profiles at the 8 radii", rows, kappa, truth, rows)
    if not args.skip_sample:
        t0 = time.perf_counter()
        srows = sample_rows()
        print(f"(calibrated the sample session in {time.perf_counter() - t0:.1f} s)")
        gray = [ProfileRow(r.kappa_per_mm, r.theta_deg, r.values.mean(axis=1, keepdims=True),
                           r.stderr.mean(axis=1, keepdims=True), r.measured, r.theta_measured_deg) for r in srows]
        method_table("(b) from the calibrated sample session (640 px, noise, fill of unseen angles)", gray, kappa,
                     truth, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
