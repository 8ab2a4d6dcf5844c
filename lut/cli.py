"""``lut``: rebuild, export, tabulate and compare curvature x angle LUTs (docs/FORMATS.md section 7).

Commands: ``build`` (calib folder -> LUT), ``export`` (LUT -> engine files), ``baseline``
(formula LUTs), ``compare`` (two LUTs). Heavy libraries load inside the handlers, so ``--help``
is instant; every user error is one message and exit status 1 (:func:`core.errors.run_cli`).
"""
from __future__ import annotations

import argparse
import sys

from core.cliargs import add_quiet_flag, add_version_flag, nonnegative, positive, size_type
from core.errors import UserError, did_you_mean, run_cli

STEP = 1.0 / 255.0


# --------------------------------------------------------------------------- argument types
_size = size_type(min_width=2, min_height=1)
_positive, _nonnegative = positive, nonnegative


def _method_names() -> tuple[str, ...]:
    from core.splines import ALIASES, METHODS
    return METHODS + tuple(ALIASES)


# --------------------------------------------------------------------------- build
BUILD_EPILOG = """\
the size:
  --size WxH       as given (default 181x64)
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
    size.add_argument("--size", type=_size, metavar="WxH", help="columns (theta) x rows (kappa), default 181x64")
    size.add_argument("--max-error", type=_positive, metavar="E", help="choose the size by error (see below)")
    p.add_argument("--method", default="pchip", choices=_method_names(),
                   help="spline across curvature (default pchip: monotone; knot-aware is the paper's Catmull-Rom)")
    p.add_argument("--kappa-max", type=_positive, default=0.07, metavar="PER_MM",
                   help="top of the kappa range, 1/mm (default 0.07)")
    p.add_argument("--channels", choices=("gray", "rgb"),
                   help="gray (the mean of R, G, B where the file has them) or rgb; default: what profiles.csv holds")
    p.add_argument("--half", action="store_true", help="store HALF floats (the size search accounts for them)")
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


def run_build_command(args) -> int:
    """Handler of ``lut build``."""
    def body() -> int:
        from lut.products import rebuild_from_calibration

        from core.cliargs import Progress

        console = Progress(quiet=args.quiet)
        try:
            with console.bar(None, "size search and LUT" if args.max_error else "building the LUT", unit="s"):
                res = rebuild_from_calibration(args.calib_dir, args.out, size=args.size, max_error=args.max_error,
                                               method=args.method, kappa_max_per_mm=args.kappa_max,
                                               channels=args.channels, half=args.half)
        except OSError as exc:
            raise UserError(args.out, f"cannot write ({exc.strerror or exc})",
                            hint="check that the folder is writable") from None
        cal, b, rep = res.calibration, res.built, res.built.report
        ks = [r.kappa_per_mm for r in cal.rows]
        from core.falloff import describe_falloff
        vf = describe_falloff(cal.view_falloff)
        print(f"read {args.calib_dir}: {len(cal.rows)} spheres (kappa {min(ks):.4g}..{max(ks):.4g} /mm), "
              f"{cal.channels}, view falloff {cal.view_falloff['model']}{' (' + vf + ')' if vf else ''}")
        for w in cal.warnings:
            console.warn(w)
        if res.size_choice is not None:
            print(f"size: chose {res.size_choice.describe()}")
        print(f"LUT: {b.lut.width}x{b.lut.height}, {rep['method']} across kappa, {rep['clamped_negative_cells']} "
              f"cells clamped at 0 (deepest {rep['max_negative_clamped'] / STEP:.2g} 8-bit steps), "
              f"{rep['extrapolated_rows']} rows extrapolated above {max(ks):.4g} /mm")
        print(format_methods(res.comparison))
        print("written:")
        for f in res.files:
            print(f"  {f}")
        return 0

    return run_cli(body)


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from lut.baselines import add_baseline_command
    from lut.compare import add_compare_command
    from lut.export import add_export_command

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
