"""``calibrate SESSION``: from RAW photos of spheres to profiles, beta limits and the LUT."""
from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import functools
import json
import math
import sys
import time
from pathlib import Path

from acquire.session import read_session
from app.calibrate_job import build_products, write_products   # the command composes calibrate -> lut
from calibrate.outputs import output_set
from lut.build import default_size
from calibrate.pipeline import CalibrationOptions, calibrate_session, check_session
from core.falloff import describe_falloff
from calibrate.report import write_report
from core.cliargs import Progress, add_json_flag, add_quiet_flag, add_version_flag, count_type, size_type
from core.errors import UserError, run_cli

EPILOG = """\
what it does:
  reads SESSION/session.toml and every RAW shot it names (never modifying them), fits each
  sphere's silhouette and 3D position, measures brightness against theta and phi on every
  valid pixel, removes the view falloff, fills the angles the camera cannot see, and
  interpolates across curvature into the LUT. Writes SESSION/calib/: summary.json,
  profiles.csv, lut.exr + lut.json (the LUT for engines), lut_sigma.exr, lut_mask.png and
  report.html (open it in a browser: every figure, the beta table and the QA flags).

example:
  calibrate fixtures/sample_session
  calibrate my_session --channels rgb --out /tmp/calib
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="calibrate", description=__doc__, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("session", type=Path, help="session folder (holds session.toml)")
    p.add_argument("--out", type=Path, help="output folder (default SESSION/calib)")
    p.add_argument("--channels", choices=("gray", "luminance", "rgb"), default="gray",
                   help="gray: mean of R, G, B as the paper (default); luminance: CIE Y from the camera's "
                        "colour matrix; rgb: one LUT per channel")
    p.add_argument("--fast", action="store_true",
                   help="fit silhouettes on the half-size green plane (faster; see README for the error)")
    p.add_argument("--pixel-stride", type=count_type(lo=0, hi=16), default=0, metavar="N",
                   help="sample every N-th 2x2 quad of each sphere along each axis (default 0: every quad up to "
                        "about 300k per sphere, a stride beyond; see README for the error)")
    p.add_argument("--workers", type=count_type(lo=0, hi=64), default=0, metavar="N",
                   help="spheres calibrated at once (default 0: one per CPU core, at most 4)")
    p.add_argument("--per-channel-falloff", action="store_true",
                   help="with --channels rgb: correct each channel with its own view-model fit where the "
                        "channels differ by more than 3 standard errors (always reported; off by default)")
    p.add_argument("--allow-srgb", action="store_true",
                   help="accept 8-bit sRGB images (decoded with the sRGB curve; RAW is better)")
    p.add_argument("--view-model", choices=("auto", "gaussian", "fresnel"), default="auto",
                   help="view falloff model: the paper's Gaussian, the dielectric Fresnel law, or auto "
                        "(the better fit; both are reported)")
    p.add_argument("--interpolation", choices=("knot-aware", "uniform", "centripetal", "pchip"),
                   default="pchip", help="spline across curvature (default pchip: monotone, the smallest "
                                         "error against simulated truth; knot-aware is the paper's Catmull-Rom)")
    p.add_argument("--lut-size", type=size_type(min_width=2), default=None, metavar="WxH",
                   help="LUT columns (theta) x rows (kappa); default 181 x (64 rows per 0.07 /mm of --kappa-max)")
    p.add_argument("--kappa-max", type=float, default=0.07, metavar="PER_MM", help="LUT kappa range top (1/mm)")
    p.add_argument("--material", action="store_true",
                   help="fit the medium (reduced scattering and absorption per channel) to the rows, report "
                        "it in summary.json, and fill the LUT above the most curved sphere (up to --kappa-max) "
                        "from it instead of holding that sphere's row")
    p.add_argument("--material-model", choices=("mc", "dipole"), default="mc",
                   help="the material fit's forward model: mc (default; the Monte Carlo surrogate, every scattering "
                        "order) or dipole (the diffusion dipole + single scattering, as before)")
    p.add_argument("--pole-fill", choices=("material", "line"), default="material",
                   help="the lit pole one light never sees near the normal: material (default; the mean of the "
                        "fitted medium's row and the line in cos(theta), where that medium explains every row) "
                        "or line (the line alone)")
    p.add_argument("--phi-max", type=float, default=80.0, metavar="DEG",
                   help="ignore pixels seen more obliquely than this (default 80)")
    p.add_argument("--half-float", action="store_true", help="write the EXR as HALF instead of FLOAT")
    p.add_argument("--check-polarization", action="store_true",
                   help="require the cross-polarization check (a parallel shot beside a cross one for some sphere)")
    p.add_argument("--accept-metadata-mismatch", action="store_true",
                   help="use session.toml's exposure_s even where the RAW's ExposureTime (or the journal) says "
                        "otherwise, or the shots' ISO differ (recorded in summary.json as waived_checks)")
    p.add_argument("--accept-changed-files", action="store_true",
                   help="use shots whose size or sha256 differs from what journal.jsonl recorded at capture "
                        "(recorded in summary.json as waived_checks)")
    p.add_argument("--accept-nonfinite-pixels", action="store_true",
                   help="read NaN/Inf values of float TIFF/EXR shots as saturated (left out) instead of refusing "
                        "the shot (recorded in summary.json as waived_checks)")
    p.add_argument("--check-only", action="store_true",
                   help="check the session and every shot (journal sizes and sha256, metadata, decoding) and "
                        "write nothing")
    p.add_argument("--no-report", action="store_true",
                   help="skip report.html (its figures take 9-11 s for the 8-sphere sample on a 2-core VM)")
    p.add_argument("--strict", action="store_true", help="treat warnings as errors (exit 1)")
    add_quiet_flag(p)
    add_json_flag(p, "the calibration summary (summary.json's content)")
    add_version_flag(p)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    keep_freed_memory()
    return run_cli(lambda: _run(args))


@functools.cache          # once per process: find_library starts a subprocess
def keep_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed large blocks for reuse instead of unmapping them.

    A calibration allocates and frees arrays of tens of MB per shot; by default glibc maps each
    afresh and the kernel zero-fills every page on first touch (on the 24 MP benchmark 4.1 s of
    system time against 0.8 s with this, about 10 % of the wall time). The process is short-lived,
    so memory not returned to the system until exit costs nothing. A no-op (False) off glibc.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, 1 << 30)) and bool(mallopt(m_trim_threshold, 1 << 30))


def _run(args) -> int:
    width, height = args.lut_size or default_size(args.kappa_max)
    t0 = time.perf_counter()
    console = Progress(quiet=args.quiet)

    def progress(msg: str) -> None:
        console.line(f"[{time.perf_counter() - t0:6.1f} s] {msg}")

    opts = CalibrationOptions(channels=args.channels, view_model=args.view_model, phi_max_deg=args.phi_max,
                              check_polarization=args.check_polarization, fast=args.fast,
                              allow_srgb=args.allow_srgb, pixel_stride=args.pixel_stride, workers=args.workers,
                              per_channel_falloff=args.per_channel_falloff,
                              accept_metadata_mismatch=args.accept_metadata_mismatch,
                              accept_changed_files=args.accept_changed_files,
                              accept_nonfinite_pixels=args.accept_nonfinite_pixels, pole_fill=args.pole_fill)
    if args.check_only:
        session, checks = check_session(args.session, opts)
        for w in checks.warnings:
            console.warn(w)
        print(f"{session.path}: {len(session.shots)} shots checked: each decodes, "
              "matches its journal record and its own metadata" + (" (some checks waived)" if checks.waived else ""))
        return 0
    # a session that is not there is refused before anything is created; read here also to size the bar
    session = read_session(args.session)
    total = sum(1 for sp in session.spheres if any(s.polarization == "cross" for s in session.shots_of(sp.id)))
    out = args.out or Path(args.session) / "calib"
    # the whole set is written into a fresh folder beside `out` and swapped in at the end, under a
    # per-output lock taken first (a second calibrate of the same folder is refused at once)
    with output_set(out, say=console.warn) as staging:     # a removed leftover is said even with -q
        with console.bar(total, "spheres", unit="sphere") as update:
            result = calibrate_session(args.session, opts, progress=progress,
                                       sphere_done=lambda sphere_id, n: update(1))
        products = build_products(result, width=width, height=height, kappa_max_per_mm=args.kappa_max,
                                  method=args.interpolation, material=args.material,
                                  material_model=args.material_model)
        if args.strict and result.warnings:
            raise UserError(str(args.session), f"{len(result.warnings)} warning(s) with --strict: "
                            f"{result.warnings[0]}")
        files = write_products(result, products, staging, half=args.half_float)
        if not args.no_report:
            progress("writing the report")
            with console.bar(None, "writing report.html", unit="s"):
                material = None if products.material is None else products.material.to_summary()
                files.append(write_report(result, products.built, staging / "report.html", material=material))
    files = [out / Path(f).relative_to(staging) for f in files]
    for w in result.warnings:
        console.warn(w)
    for w in (products.material.warnings if products.material is not None else ()):
        console.warn(w)
    if args.json:
        print(json.dumps(json.loads((out / "summary.json").read_text(encoding="utf-8")), indent=2))
    else:
        print(format_summary(result, products, files))
    return 0


def format_summary(result, products, files) -> str:
    lines = [f"{'sphere':<8}{'r mm':>6}{'pixels':>9}{'beta deg':>10}{'theta measured':>17}  warnings"]
    for s in result.spheres:
        lo, hi = s.theta_measured_deg
        lines.append(f"{s.spec.id:<8}{s.spec.radius_mm:>6g}{s.pixels_used:>9d}{math.degrees(s.fit.beta_rad):>10.3f}"
                     f"{lo:>8.1f}-{hi:<7.1f}  {len(s.warnings) or '-'}")
    vf = result.falloff.params
    desc = describe_falloff(vf)
    lines.append(f"view falloff: {vf['model']} ({desc}), log rms {result.falloff.rms_log:.4f}")
    rep = products.built.report
    lines.append(f"LUT: {products.built.lut.width}x{products.built.lut.height}, {rep['method']} across kappa, "
                 f"{rep['clamped_negative_cells']} cells clamped at 0, {rep['extrapolated_rows']} rows extrapolated"
                 + (f" ({rep['material_rows']} from the fitted material)" if rep.get("material_rows") else ""))
    if products.material is not None:
        lines += [f.describe() for f in products.material.fits]
        ep = products.material.engine_profiles
        if ep is not None:
            d = ep["medium"]["d_mm"]
            lines.append("engine profiles (Burley d from the medium vs fitted to the LUT): "
                         + ", ".join(f"{ch} {d[ch]['value']:.3g} "
                                     + ("(not constrained)" if d[ch]['stderr'] > abs(d[ch]['value']) else f"+- {d[ch]['stderr']:.2g}")
                                     + f" vs {ep['lut_fit']['d_mm'][ch]:.3g} mm"
                                     for ch in d) + " (summary.json material.engine_profiles; report.html)")
    if result.warnings:
        lines.append(f"{len(result.warnings)} warning(s) (on stderr and in summary.json)")
    lines.append("written:")
    lines += [f"  {f}" for f in files]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
