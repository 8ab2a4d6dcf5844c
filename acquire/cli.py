"""``acquire``: plan a capture session, run it on a rig (simulated or real), see what is left."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from acquire.errors import UserError, run_cli

EPILOG = """\
typical afternoon:
  acquire plan wax-2026-12-12 --radii 50 45 40 35 30 25 20 15 --exposures 0.25 --darks 2
  acquire run wax-2026-12-12 --rig sim          # or a real rig, see README
  acquire status wax-2026-12-12
  calibrate wax-2026-12-12

an interrupted run (Ctrl-C, cable, power) resumes with the same 'acquire run': recorded shots
are never retaken or overwritten.
"""


def _floats(name):
    def conv(text):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got {text!r}") from None
    return conv


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="acquire", description=__doc__, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    pl = sub.add_parser("plan", help="write SESSION/session.toml from a few arguments")
    pl.add_argument("session", type=Path)
    pl.add_argument("--radii", nargs="+", type=_floats("--radii"), metavar="MM",
                    default=[50, 45, 40, 35, 30, 25, 20, 15], help="sphere radii in mm (default: the paper's 8)")
    pl.add_argument("--exposures", nargs="+", type=_floats("--exposures"), metavar="S", default=[0.25],
                    help="exposure bracket in seconds (default 0.25)")
    pl.add_argument("--turntable", nargs="+", type=_floats("--turntable"), metavar="DEG",
                    help="turntable angles in degrees (default: no turntable)")
    pl.add_argument("--polarizations", nargs="+", choices=("cross", "parallel"), default=["cross"])
    pl.add_argument("--darks", type=int, default=1, help="dark frames (lens capped) to take (default 1)")
    pl.add_argument("--light-direction", nargs=3, type=_floats("--light-direction"), default=[-1.0, 0.0, 0.0],
                    metavar=("X", "Y", "Z"), help="unit vector sphere -> light, camera coordinates")
    pl.add_argument("--name", help="session name (default: the folder name)")
    pl.add_argument("--force", action="store_true", help="replace an existing session.toml with no shots taken")

    rn = sub.add_parser("run", help="take every shot of the plan that is not recorded yet")
    rn.add_argument("session", type=Path)
    rn.add_argument("--rig", choices=("sim",), default="sim", help="which rig (sim: the simulated rig)")
    rn.add_argument("--width", type=int, default=None, help="sim: image width in px (default 640, or as before)")
    rn.add_argument("--seed", type=int, default=None, help="sim: random seed (default 1, or as before)")
    rn.add_argument("--view-model", choices=("fresnel", "gaussian", "none"), default=None,
                    help="sim: view falloff of the simulated material (default fresnel: physical)")

    st = sub.add_parser("status", help="what is recorded and what is left")
    st.add_argument("session", type=Path)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: COMMANDS[args.command](args))


def _plan(args) -> int:
    from acquire.plan import plan_session
    from acquire.session import SESSION_FILE, write_session
    from acquire.journal import read_journal

    folder = args.session
    if (folder / SESSION_FILE).exists():
        if not args.force:
            raise UserError(str(folder / SESSION_FILE), "already exists", hint="use --force to replace the plan")
        if read_journal(folder).records:
            raise UserError(str(folder / SESSION_FILE), "shots are already recorded; a plan with data is kept",
                            hint="plan into a new folder")
    if any(r <= 0 for r in args.radii):
        raise UserError("--radii", "expected positive radii in mm")
    if any(e <= 0 for e in args.exposures):
        raise UserError("--exposures", "expected positive exposure times in seconds")
    try:
        session = plan_session(folder, name=args.name, radii_mm=args.radii, exposures_s=args.exposures,
                               turntable_deg=args.turntable or (None,), polarizations=args.polarizations,
                               darks=args.darks, light_direction=args.light_direction)
    except ValueError as exc:
        raise UserError("acquire plan", str(exc)) from None
    path = write_session(session)
    print(f"{path}: {len(session.spheres)} spheres, {len(session.shots)} shots planned")
    return 0


def _run(args) -> int:
    from acquire.engine import run_capture
    from acquire.session import read_session

    session = read_session(args.session)
    if args.rig == "sim":
        from acquire.sim.rig import load_sim_config, make_sim_rig
        overrides = {k: v for k, v in (("width_px", args.width), ("seed", args.seed),
                                       ("view_model", args.view_model)) if v is not None}
        rig = make_sim_rig(session, load_sim_config(session.folder, **overrides))
    else:  # pragma: no cover - argparse restricts the choices
        raise UserError("--rig", f"unknown rig {args.rig!r}")

    def progress(ev):
        if ev.kind in ("shot", "adopted"):
            print(f"[{ev.done:>3}/{ev.total}] {ev.kind:<7} {ev.step.shot.file}", flush=True)

    try:
        result = run_capture(rig, session, progress=progress)
    finally:
        rig.close()
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{result.status}: {result.reason} ({result.shots_done}/{result.shots_total} shots)")
    return 0 if result.status == "complete" else 2


def _status(args) -> int:
    from acquire.engine import capture_status
    from acquire.session import read_session

    session = read_session(args.session)
    done, missing = capture_status(session)
    print(f"{session.name}: {len(done)} of {len(done) + len(missing)} shots recorded")
    for f in missing[:20]:
        print(f"  to take: {f}")
    if len(missing) > 20:
        print(f"  ... and {len(missing) - 20} more")
    return 0


COMMANDS = {"plan": _plan, "run": _run, "status": _status}

if __name__ == "__main__":
    sys.exit(main())
