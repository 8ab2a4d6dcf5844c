"""What every command shares: --version, -q, --json, results on stdout and progress on stderr,
progress bars on a real terminal (a pseudo-terminal from the pty module) and never in a pipe, and
lines from threads that never run into each other."""
from __future__ import annotations

import fcntl
import json
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import threading
from importlib.metadata import version
from pathlib import Path

import pytest

from core.cliargs import Progress

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {"acquire": "app.acquire_cli", "calibrate": "app.calibrate_cli", "lut": "app.lut_cli", "viewer": "app.viewer_cli"}


def _run(module: str, argv: list[str], *, stderr_tty: bool = False, timeout: float = 120.0):
    """Run ``module``'s main(argv) in a fresh interpreter; stderr a pty (a terminal) or a pipe.

    Returns (exit status, stdout, stderr) as text.
    """
    code = f"import sys; from {module} import main; sys.exit(main({argv!r}))"
    env = dict(os.environ, COLUMNS="100")
    if not stderr_tty:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                           env=env)
        return p.returncode, p.stdout, p.stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))   # a terminal 100 columns wide
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=slave, cwd=ROOT, env=env)
    os.close(slave)
    chunks = []
    while True:                       # drain the terminal while the command runs (it blocks on a full pty)
        ready, _, _ = select.select([master], [], [], timeout)
        if not ready:
            proc.kill()
            raise AssertionError("no output for too long")
        try:
            data = os.read(master, 65536)
        except OSError:               # EIO: the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    out = proc.stdout.read().decode()
    proc.stdout.close()
    proc.wait(timeout)
    os.close(master)
    return proc.returncode, out, b"".join(chunks).decode(errors="replace")


@pytest.mark.parametrize("prog", COMMANDS)
def test_version_from_the_package_metadata(prog):
    rc, out, err = _run(COMMANDS[prog], ["--version"])
    assert rc == 0 and out == f"{prog} (cdrf-lab) {version('cdrf-lab')}\n" and err == ""


@pytest.mark.parametrize("argv", [["acquire", "plan", "S", "-q"], ["acquire", "run", "S", "-q"],
                                  ["acquire", "status", "S", "-q", "--json"], ["calibrate", "S", "-q", "--json"],
                                  ["lut", "build", "C", "--out", "o", "-q"], ["lut", "export", "L", "--out", "o", "-q"],
                                  ["lut", "baseline", "wrap", "--out", "o", "-q"], ["lut", "compare", "A", "B", "-q"],
                                  ["viewer", "builtin:sphere", "-q"]])
def test_every_command_takes_quiet(argv):
    import importlib

    parser = importlib.import_module(COMMANDS[argv[0]]).build_parser()
    args = parser.parse_args(argv[1:])
    assert args.quiet is True and getattr(args, "json", True) is True


VIEWER_GRID = ["builtin:sphere", "--mode", "grid", "--grid-modes", "curvature,lambert,wrap,range", "--size", "48x40",
               "--ssaa", "1", "--lut", "LUT", "--out", "OUT"]


@pytest.fixture(scope="module")
def measured_lut(tmp_path_factory):
    from dataclasses import replace

    from lut.io import write_lut
    from tests.viewer.helpers import measured_like_lut

    lut = replace(measured_like_lut(width=37, height=8), measured_kappa_per_mm=(0.02, 0.04, 1 / 15))
    return write_lut(lut, tmp_path_factory.mktemp("lut") / "lut.exr")


def _viewer_argv(lut, out):
    return [str(lut) if a == "LUT" else str(out) if a == "OUT" else a for a in VIEWER_GRID]


def test_progress_bar_on_a_terminal_and_not_in_a_pipe(measured_lut, tmp_path):
    rc, out, err = _run("app.viewer_cli", _viewer_argv(measured_lut, tmp_path / "a.png"), stderr_tty=True)
    assert rc == 0, err
    assert "rendering" in err and "tile/s" in err and "\r" in err and "/4 [" in err  # tqdm's bar, redrawn
    assert "rendering" not in out and "1 frame(s)" in out                             # results on stdout
    rc, out, err = _run("app.viewer_cli", _viewer_argv(measured_lut, tmp_path / "b.png"))
    assert rc == 0 and err == "" and "1 frame(s)" in out                               # a pipe: no bar at all
    rc, out, err = _run("app.viewer_cli", [*_viewer_argv(measured_lut, tmp_path / "c.png"), "-q"], stderr_tty=True)
    assert rc == 0 and "rendering" not in err and "\r" not in err                      # -q: none on a terminal


def test_calibrate_json_and_its_sphere_bar(tmp_path):
    """calibrate --json prints summary.json's content and nothing else on stdout; on a terminal its
    stderr carries the per-sphere bar and whole progress lines; in a pipe, lines only. About 9 s on
    2 cores: a 2-sphere simulated session and two calibrate runs in fresh interpreters (the bar needs
    a real terminal, so it cannot run in-process)."""
    from tests.conftest import make_sim_session

    session = make_sim_session(tmp_path / "s", radii=(40, 20), width_px=320, seed=3)
    rc, out, err = _run("app.calibrate_cli", [str(session), "--no-report", "--json", "--workers", "2"], stderr_tty=True)
    assert rc == 0, err
    summary = json.loads(out)
    assert summary == json.loads((session / "calib" / "summary.json").read_text())
    assert summary["format"] == "cdrf-calibration/1" and [s["id"] for s in summary["spheres"]] == ["r40", "r20"]
    assert "spheres" in err and "2/2" in err and "\r" in err
    rc, out, err = _run("app.calibrate_cli", [str(session), "--no-report", "--workers", "2"])
    assert rc == 0 and "\r" not in err and "sphere r40: fitted" in err and "r40" in out
    for line in err.splitlines():                  # every progress line whole: "[   t s] message"
        assert (line.startswith("[") and " s] " in line) or line.startswith("warning: "), line


def test_lines_from_threads_never_run_into_each_other(tmp_path):
    """8 threads x 300 lines through one Progress into a real file: every line whole and present."""
    path = tmp_path / "err.txt"
    with open(path, "w", buffering=1) as stream:
        console = Progress(stream=stream)

        def work(k):
            for i in range(300):
                console.line(f"thread {k} line {i:03d} " + "x" * 40)
        threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    lines = path.read_text().splitlines()
    assert len(lines) == 2400
    assert sorted(lines) == sorted(f"thread {k} line {i:03d} " + "x" * 40 for k in range(8) for i in range(300))
