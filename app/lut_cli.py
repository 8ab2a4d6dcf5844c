"""``lut``: rebuild, export, tabulate and compare curvature x angle LUTs (docs/FORMATS.md section 7).

Commands: ``build`` (calib folder -> LUT), ``export`` (LUT -> engine files), ``baseline``
(formula LUTs), ``compare`` (two LUTs). The argparse side of each lives here (the work in
:mod:`lut.rebuild`, :mod:`lut.export`, :mod:`lut.baselines`, :mod:`lut.compare`); heavy libraries
(OpenEXR, cv2, scipy, trimesh) load only where a command uses them, so ``--help`` is instant; every
user error is one message and exit status 1 (:func:`core.errors.run_cli`).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from core.falloff import describe_falloff
from core.cliargs import Progress, add_quiet_flag, add_version_flag, nonnegative, positive, size_type
from core.errors import UserError, did_you_mean, run_cli
from core.splines import ALIASES, METHODS
from lut.baselines import BASELINES, DEFAULT_PARAMS, baseline_lut
from lut.compare import compare_luts, format_comparison, write_difference_png
from lut.export import NDOTL_NOTE_STEPS, export_lut
from lut.io import read_lut, write_lut
from lut.rebuild import rebuild_from_calibration
from lut.writers import ndotl_error_text

STEP = 1.0 / 255.0


# --------------------------------------------------------------------------- argument types
_size = size_type(min_width=2, min_height=1)
_positive, _nonnegative = positive, nonnegative


def _method_names() -> tuple[str, ...]:
    return METHODS + tuple(ALIASES)


# --------------------------------------------------------------------------- build
BUILD_EPILOG = """\
the size:
  --size WxH       as given (default 181 x 64 rows per 0.07 /mm of --kappa-max: 181x64 at 0.07, 181x458 at 0.5)
  --max-error E    the smallest width x height whose bilinear reading (texel centres, clamp to
                   edge, as a shader samples) stays within E of the full 720x280 table; E on the
                   LUT's scale (kappa = 0, theta = 0 is 1; one 8-bit step is 1/255 = 0.0039)

writes into --out: lut.exr + lut.json, lut_sigma.exr, lut_mask.png, build_report.json

example:
  lut build SESSION/calib --out /tmp/lut --max-error 0.002 --method pchip
"""


def add_build_command(subparsers):
    """Register ``lut build CALIB_DIR --out DIR [--size WxH | --max-error E] [--method] ...``."""
    p = subparsers.add_parser("build", help="rebuild the LUT from a calib folder (profiles.csv + summary.json)",
                              description="Rebuild the LUT from calibrate's profiles.csv and summary.json, "
                                          "without the photographs, and report what each interpolation "
                                          "method across curvature changes.",
                              epilog=BUILD_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("calib_dir", metavar="CALIB_DIR", help="folder with summary.json and profiles.csv")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--size", type=_size, metavar="WxH", help="columns (theta) x rows (kappa), default 181 x (64 rows per 0.07 /mm of --kappa-max)")
    size.add_argument("--max-error", type=_positive, metavar="E", help="choose the size by error (see below)")
    p.add_argument("--method", default="pchip", choices=_method_names(),
                   help="spline across curvature (default pchip: monotone; knot-aware is the paper's Catmull-Rom)")
    p.add_argument("--kappa-max", type=_positive, default=0.07, metavar="PER_MM",
                   help="top of the kappa range, 1/mm (default 0.07)")
    p.add_argument("--channels", choices=("gray", "rgb"),
                   help="gray (the mean of R, G, B where the file has them) or rgb; default: what profiles.csv holds")
    p.add_argument("--half", action="store_true", help="store HALF floats (the size search accounts for them)")
    p.add_argument("--material", action="store_true",
                   help="fill the rows above the most curved sphere (up to --kappa-max) from the medium fitted to "
                        "the rows (as calibrate --material) instead of holding that sphere's row")
    p.add_argument("--material-model", choices=("mc", "dipole"), default="mc",
                   help="the material fit's forward model: mc (default; the Monte Carlo surrogate, every scattering "
                        "order) or dipole (the diffusion dipole + single scattering; the LUT above the spheres from its "
                        "change with curvature)")
    p.set_defaults(func=run_build_command)
    return p


def format_methods(comparison: dict, reference: str = "knot-aware") -> str:
    """The method comparison as a table of 8-bit steps, and the largest change per gap between knots."""
    lines = [f"interpolation methods against {reference} (8-bit steps; changed = cells moved > 0.5 step):",
             f"  {'method':<12}{'max':>7}{'rms':>7}{'changed':>9}  {'kappa /mm':<17}{'theta deg':<14}worst at"]
    for m, s in comparison.items():
        if m == reference:
            continue
        kr = "-" if not s["changed_kappa_per_mm"] else "{:.4f}-{:.4f}".format(*s["changed_kappa_per_mm"])
        tr = "-" if not s["changed_theta_deg"] else "{:.0f}-{:.0f}".format(*s["changed_theta_deg"])
        at = s["max_at"]
        lines.append(f"  {m:<12}{s['max_steps_8bit']:>7.2f}{s['rms_steps_8bit']:>7.2f}{s['cells_changed']:>9d}  "
                     f"{kr:<17}{tr:<14}kappa {at['kappa_per_mm']:.4f}, theta {at['theta_deg']:.0f}")
    first = next(iter(comparison.values()))
    gaps = [f"{g['kappa_per_mm'][0]:.4f}-{g['kappa_per_mm'][1]:.4f}" for g in first["by_interval"]]
    lines.append("  largest change per kappa gap (/mm):")
    lines.append("    " + " " * 12 + "".join(f"{g:>15}" for g in gaps))
    for m, s in comparison.items():
        if m != reference:
            lines.append(f"    {m:<12}" + "".join(f"{g['max_steps_8bit']:>15.2f}" for g in s["by_interval"]))
    return "\n".join(lines)


def _material_extension(built, cal, calib_dir, model: str = "mc"):
    """``lut build --material``: the medium fitted to the calibration's rows, the LUT above
    the spheres from it (the composition of app/calibrate_job.py, on rows read back from profiles.csv),
    and build_report.json's ``material``: the fit and its engine profiles, as summary.json holds them."""
    from dataclasses import replace

    from app.calibrate_job import engine_profiles_summary, extend_products, fit_material_products  # defers OpenCV
    try:
        mat = fit_material_products(cal.rows, cal.view_falloff, forward=model)
        built = extend_products(built, mat.extension_fit, cal.rows)
    except ValueError as exc:
        hint = ("a calibration of at least 2 spheres of different radii" if "spheres" in str(exc)
                else "build without --material, and report the message")
        raise UserError(str(Path(calib_dir) / "profiles.csv"), f"--material: {exc}", hint=hint) from None
    built.report["notes"] += [f.describe() for f in mat.fits]
    try:
        mat = replace(mat, engine_profiles=engine_profiles_summary(mat.medium, built.lut))
    except ValueError as exc:         # a medium outside the albedo table (eta), or lengths that overflow
        built.report["notes"].append(f"engine profiles not derived from the fitted material: {exc}")
    built.report["notes"].extend(str(w) for w in mat.warnings)
    return built, {"material": mat.to_summary()}


def run_build_command(args) -> int:
    """Handler of ``lut build``."""
    def body() -> int:
        console = Progress(quiet=args.quiet)
        try:
            with console.bar(None, "size search and LUT" if args.max_error else "building the LUT", unit="s"):
                res = rebuild_from_calibration(args.calib_dir, args.out, size=args.size, max_error=args.max_error,
                                               method=args.method, kappa_max_per_mm=args.kappa_max,
                                               channels=args.channels, half=args.half,
                                               extend=(lambda b, c: _material_extension(b, c, args.calib_dir, args.material_model))
                                               if args.material else None)
        except OSError as exc:
            raise UserError(args.out, f"cannot write ({exc.strerror or exc})",
                            hint="check that the folder is writable") from None
        cal, b, rep = res.calibration, res.built, res.built.report
        ks = [r.kappa_per_mm for r in cal.rows]
        vf = describe_falloff(cal.view_falloff)
        print(f"read {args.calib_dir}: {len(cal.rows)} spheres (kappa {min(ks):.4g}..{max(ks):.4g} /mm), "
              f"{cal.channels}, view falloff {cal.view_falloff['model']}{' (' + vf + ')' if vf else ''}")
        for w in cal.warnings:
            console.warn(w)
        if res.size_choice is not None:
            print(f"size: chose {res.size_choice.describe()}")
        print(f"LUT: {b.lut.width}x{b.lut.height}, {rep['method']} across kappa, {rep['clamped_negative_cells']} "
              f"cells clamped at 0 (deepest {rep['max_negative_clamped'] / STEP:.2g} 8-bit steps), "
              f"{rep['extrapolated_rows']} rows extrapolated above {max(ks):.4g} /mm"
              + (f" ({rep['material_rows']} from the fitted material)" if rep.get("material_rows") else ""))
        print(format_methods(res.comparison))
        print("written:")
        for f in res.files:
            print(f"  {f}")
        return 0

    return run_cli(body)


# --------------------------------------------------------------------------- export
EXPORT_EPILOG = """\
examples:
  lut export calib/lut.exr --out unity/ --preset unity --half
  lut export calib/lut.exr --out small/ --max-error 0.002 --png16 --csv
  lut export calib/lut.exr --out game/ --scene head.glb ears.obj --scene-scale-mm-per-unit 10

--max-error E: the smallest size whose bilinear reading stays within E of the input as a shader
reads it (E on the LUT's scale, kappa = 0, theta = 0 being 1; one 8-bit step is 0.0039).
--scene: export only the kappa range the meshes use (area quantiles 0.5%..99.5% with a margin),
at the size that keeps --max-error (default half an 8-bit step).
"""


def add_export_command(subparsers):
    """Register ``lut export LUT.exr --out DIR [...]``; ``func`` is :func:`run_export_command`."""
    p = subparsers.add_parser("export", help="write engine files (EXR/JSON, PNG16, CSV, GLSL/HLSL, IMPORT.md)",
                              description="Export a cdrf-lut/1 LUT for an engine: resampled to the axis, kappa "
                                          "range and size asked for, with shader snippets and import notes.",
                              epilog=EXPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lut", metavar="LUT.exr", help="input LUT (lut.json beside it; lut_sigma.exr and lut_mask.png "
                                                  "are carried along when present)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--half", action="store_true", help="HALF floats in the EXR files")
    p.add_argument("--u-axis", choices=("theta", "ndotl"), help="column axis (default: the preset's; raw keeps the input's)")
    p.add_argument("--png16", action="store_true", help="also a 16-bit linear PNG copy (lut.png)")
    p.add_argument("--csv", action="store_true", help="also a CSV copy, one line per texel (lut.csv)")
    p.add_argument("--preset", choices=("unreal", "unity", "godot", "raw"), default="raw",
                   help="engine import notes in IMPORT.md (default raw)")
    p.add_argument("--kappa-range", nargs=2, type=_nonnegative, metavar=("A", "B"), help="export kappa A..B per mm only")
    p.add_argument("--scene", nargs="+", metavar="MESH", help="export the kappa range these meshes use")
    p.add_argument("--scene-scale-mm-per-unit", type=_positive, metavar="S",
                   help="millimetres per scene unit, written into lut.json and the snippets (default: the preset's "
                        "engine unit, unreal 10, unity and godot 1000, raw 1; required with --scene for raw)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--max-error", type=_positive, metavar="E", help="choose the size by error (see below)")
    size.add_argument("--size", type=_size, metavar="WxH", help="columns x rows (default: the input's)")
    p.set_defaults(func=run_export_command)
    return p


def run_export_command(args) -> int:
    """Handler of ``lut export``."""
    def body() -> int:
        console = Progress(quiet=getattr(args, "quiet", False))
        searching = args.size is None and (args.max_error is not None or bool(args.scene))
        with console.bar(None if searching else 0, "size search", unit="size") as tried:
            res = export_lut(args.lut, args.out, half=args.half, u_axis=args.u_axis, png16=args.png16, csv=args.csv,
                             preset=args.preset, kappa_range=args.kappa_range, scene=args.scene or (),
                             scene_scale_mm_per_unit=args.scene_scale_mm_per_unit, max_error=args.max_error,
                             size=args.size, on_size_tried=tried)
        lut = res.lut
        print(f"exported {args.lut} for {args.preset}: {lut.width}x{lut.height}, u axis {lut.u_axis}, kappa "
              f"{lut.kappa_min_per_mm:.4g}..{lut.kappa_max_per_mm:.4g} /mm, {lut.scene_scale_mm_per_unit:g} mm per "
              f"scene unit, {'HALF' if args.half else 'FLOAT'}")
        if res.size_choice is not None:
            print(f"size: chose {res.size_choice.describe()}")
        if res.scene is not None:
            for line in res.scene.describe():
                print(line)
        a = res.analytic
        def measured(fit):
            return ("" if fit.max_error_measured is None
                    else f" ({max(fit.max_error_measured) * 255:.2f} on measured cells)")
        print(f"analytic fit (5 coefficients per channel): max error {max(a.max_error) * 255:.2f} 8-bit steps"
              f"{measured(a)}, RMS {max(a.rms_error) * 255:.2f}")
        if res.burley is not None:
            b = res.burley
            print(f"HDRP Burley fit: d = {', '.join(f'{v:.3g}' for v in b.d_mm)} mm (R, G, B), max error "
                  f"{max(b.max_error) * 255:.2f} 8-bit steps{measured(b)}, RMS {max(b.rms_error) * 255:.2f}")
        if res.ndotl_error is not None and res.ndotl_error[0] * 255.0 < NDOTL_NOTE_STEPS:
            print(f"N.L axis: {ndotl_error_text(res.ndotl_error)}")
        for w in res.warnings:
            console.warn(w)
        print("written:")
        for f in res.files:
            print(f"  {f}")
        for f in res.removed:
            print(f"removed (listed by the previous export's manifest, not written by this one): {f}")
        return 0

    return run_cli(body)


# --------------------------------------------------------------------------- baseline
def _parse_param(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or not raw:
        raise UserError("--param", f"expected KEY=VALUE, got {text!r}", hint="e.g. --param l_d_mm=10")
    parts = [p.strip() for p in raw.split(",")]
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        return key, raw
    return key, nums[0] if len(nums) == 1 else tuple(nums)

def add_baseline_command(subparsers):
    """Register ``lut baseline NAME --out lut.exr [--width --height --kappa-max --param k=v ...]``.

    Returns the sub-parser; its ``func`` default is :func:`run_baseline_command`.
    """
    lines = "\n".join(f"  {n}: {entry[3]}" for n, entry in BASELINES.items())
    p = subparsers.add_parser("baseline", help="write a baseline LUT (lambert, wrap, cdrf, preintegrated)",
                              description=f"Write a baseline LUT in the cdrf-lut/1 format.\n{lines}",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", help=", ".join(BASELINES))
    p.add_argument("--out", required=True, help="output EXR path (lut.json is written beside it)")
    p.add_argument("--width", type=int, default=181, help="columns along theta or N.L (default 181)")
    p.add_argument("--height", type=int, default=64, help="rows along kappa (default 64)")
    p.add_argument("--kappa-max", type=float, default=0.07, help="largest curvature, 1/mm (default 0.07)")
    p.add_argument("--u-axis", choices=("theta", "ndotl"), default="theta", help="column axis (default theta)")
    p.add_argument("--half", action="store_true", help="store HALF floats instead of FLOAT")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="formula parameter, repeatable: w=0.5, l_d_mm=10, profile=gaussian, sigma_mm=1,0.5,0.25 "
                        "(defaults: wrap w=0.5, cdrf l_d_mm=8, as the viewer)")
    p.set_defaults(func=run_baseline_command)
    return p


def run_baseline_command(args) -> int:
    """Handler of ``lut baseline``: exit status 0, or 1 with one message for a user error."""
    def body() -> int:
        if args.name not in BASELINES:
            raise UserError("lut baseline", f"unknown baseline {args.name!r}, expected one of "
                            f"{', '.join(BASELINES)}", hint=did_you_mean(args.name, BASELINES))
        params = {**DEFAULT_PARAMS.get(args.name, {}), **dict(_parse_param(t) for t in args.param)}
        for flag, value, lo in (("--width", args.width, 2), ("--height", args.height, 1)):
            if not lo <= value <= 16384:
                raise UserError(flag, f"expected {lo}..16384 texels, got {value}")
        try:
            lut = baseline_lut(args.name, width=args.width, height=args.height,
                               kappa_max_per_mm=args.kappa_max, u_axis=args.u_axis, **params)
        except ValueError as exc:  # every input here came from the command line
            raise UserError(f"lut baseline {args.name}", str(exc), hint="see 'lut baseline --help'") from None
        try:
            out = write_lut(lut, args.out, half=args.half)
        except OSError as exc:
            raise UserError(args.out, f"cannot write the LUT ({exc.strerror or exc})",
                            hint="check that the folder exists and is writable") from None
        shown = ", ".join(f"{k}={v}" for k, v in params.items())
        print(f"wrote {out} ({lut.width}x{lut.height}, {args.name}{' ' + shown if shown else ''}, "
              f"kappa 0..{lut.kappa_max_per_mm:g} /mm, u axis {lut.u_axis})")
        return 0

    return run_cli(body)


# --------------------------------------------------------------------------- compare
def add_compare_command(subparsers):
    """Register ``lut compare A.exr B.exr [--diff diff.png]``; ``func`` is :func:`run_compare_command`."""
    p = subparsers.add_parser("compare", help="compare two LUTs (A - B on A's grid)",
                              description="Compare two cdrf-lut/1 LUTs: B is resampled onto A's texel grid "
                                          "as a shader would read it, and A - B is summarised.")
    p.add_argument("a", metavar="A.exr", help="reference LUT (its grid and measured range are used)")
    p.add_argument("b", metavar="B.exr", help="LUT to compare with A")
    p.add_argument("--diff", metavar="PNG", help="write the signed difference A - B as a PNG (blue < 0 < red)")
    p.add_argument("--limit", type=float, help="|A - B| at full colour in the PNG (default: the largest)")
    p.set_defaults(func=run_compare_command)
    return p


def run_compare_command(args) -> int:
    """Handler of ``lut compare``: prints the table, exit status 0 (1 for a user error)."""
    def body() -> int:
        a, b = read_lut(args.a), read_lut(args.b)
        result = compare_luts(a, b)
        print(format_comparison(result, labels=(str(args.a), str(args.b))))
        if args.diff:
            limit = getattr(args, "limit", None)
            if limit is not None and not (math.isfinite(limit) and limit > 0):
                raise UserError("--limit", f"expected a positive number, got {limit}")
            try:
                used = write_difference_png(result, args.diff, limit=limit)
            except OSError as exc:
                raise UserError(args.diff, f"cannot write the PNG ({exc.strerror or exc})",
                                hint="check that the folder exists and is writable") from None
            print(f"wrote {args.diff} (A - B, full colour at +/-{used:.4g})")
        return 0

    return run_cli(body)


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lut", description="Rebuild, export, tabulate and compare curvature x angle "
                                "LUTs (cdrf-lut/1, docs/FORMATS.md section 7).",
                                epilog="commands: build (calib folder -> LUT), export (LUT -> engine files), baseline "
                                       "(formula LUTs), compare (two LUTs); 'lut COMMAND --help' for each.")
    add_version_flag(p)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_build_command(sub)
    add_export_command(sub)
    add_baseline_command(sub)
    add_compare_command(sub)
    for command in sub.choices.values():           # one -q for every command (core.cliargs)
        add_quiet_flag(command)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    if argv and not argv[0].startswith("-") and argv[0] not in commands:
        hint = did_you_mean(argv[0], commands)
        print(f"lut: unknown command {argv[0]!r} (have {', '.join(commands)})" + (f"\n  hint: {hint}" if hint else ""),
              file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # output piped into head & co.: stop quietly
        sys.stdout = None
        return 0


if __name__ == "__main__":
    sys.exit(main())
