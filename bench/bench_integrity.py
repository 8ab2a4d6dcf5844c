"""What calibrate's shot checks cost (issue 14): metadata and journal sha256 against the calibration.

    .venv/bin/python bench/bench_integrity.py [--width PX] [--repeat N]

A simulated 8-sphere session (radii 50..15 mm, exposures 0.05, 0.25, 1 s, one dark: 25 DNGs) is
generated once into ``bench/out/integrity_session_<width>px/`` (default 2000 px). Then, ``--repeat``
times, interleaved in one process: the checks alone (``calibrate.integrity.start_shot_checks``,
without and with the sha256s), and ``calibrate_session`` with its checks (the sha256s in a thread
while the shots decode) and without them (``start_shot_checks`` replaced by a no-op), after one
untimed warm-up run, the order alternating. Not a test.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import out_dir, print_header  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    print_header("calibrate's shot checks against the calibration")

    import calibrate.integrity as ci
    from acquire.session import read_session
    from calibrate.pipeline import calibrate_session
    from tests.conftest import make_sim_session

    folder = out_dir() / f"integrity_session_{args.width}px"
    if not (folder / "journal.jsonl").is_file():
        t = time.perf_counter()
        make_sim_session(folder, radii=(50, 45, 40, 35, 30, 25, 20, 15), width_px=args.width,
                         exposures=(0.05, 0.25, 1.0))
        print(f"generated {folder} in {time.perf_counter() - t:.0f} s")
    s = read_session(folder)
    size_mb = sum(f.stat().st_size for f in (folder / "raw").iterdir()) / 1e6
    print(f"{len(s.shots)} shots, {size_mb:.0f} MB\n")
    print(f"{'run':>4}{'metadata s':>12}{'+ sha256 s':>12}{'calibrate, checks s':>21}{'without s':>11}")
    real = ci.start_shot_checks
    calibrate_session(folder)                    # warm-up: imports and caches, not timed
    for k in range(args.repeat):
        t = time.perf_counter()
        real(s, hash_files=False)
        t_meta = time.perf_counter() - t
        t = time.perf_counter()
        real(s).finish()
        t_sha = time.perf_counter() - t
        times = {}
        for checked in ((True, False) if k % 2 else (False, True)):     # alternate which goes first
            if not checked:
                ci.start_shot_checks = lambda *a, **kw: ci.ShotChecks()
            try:
                t = time.perf_counter()
                calibrate_session(folder)
                times[checked] = time.perf_counter() - t
            finally:
                ci.start_shot_checks = real
        t_with, t_without = times[True], times[False]
        print(f"{k + 1:>4}{t_meta:>12.3f}{t_sha:>12.3f}{t_with:>21.2f}{t_without:>11.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
