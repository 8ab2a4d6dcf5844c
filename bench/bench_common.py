"""Helpers the benchmarks share: machine and date header, timing, peak memory, tables, plots.

Not a test and not product code: imported by ``bench/bench_*.py`` only. Everything a benchmark
writes goes to ``bench/out/`` (ignored by git through ``bench/out/.gitignore``, written here).

Peak memory, two ways:

- :func:`run_child` runs a command in a child process and returns its own ``ru_maxrss`` (from
  ``os.wait4`` on that child, so one setting's peak is not mixed with another's);
- :func:`traced_peak` runs a function under ``tracemalloc`` (numpy reports its buffers to it),
  for the Python-heap peak of one call inside the current process.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
MB = 1024.0 * 1024.0


# --------------------------------------------------------------------------- output folder
def out_dir() -> Path:
    """``bench/out/``, created with a ``.gitignore`` that keeps its contents out of git."""
    OUT.mkdir(parents=True, exist_ok=True)
    ignore = OUT / ".gitignore"
    if not ignore.exists():
        ignore.write_text("# benchmark outputs (sessions, plots, tables): regenerated, never committed\n*\n")
    return OUT


def write_json(name: str, data) -> Path:
    """Write ``data`` as ``bench/out/NAME`` (indented JSON); returns the path."""
    path = out_dir() / name
    path.write_text(json.dumps(data, indent=1, sort_keys=True, default=float) + "\n", encoding="utf-8")
    return path


# --------------------------------------------------------------------------- machine and date
def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def total_memory_bytes() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def git_revision() -> str:
    """The checked-out commit (short), and ``+dirty(files)`` naming modified tracked files; read-only git calls."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.split("\n")
        files = [line[3:] for line in dirty if line.strip()]
        return (rev or "unknown") + (f"+dirty({', '.join(files)})" if files else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine_info() -> dict:
    """Machine, software and date of a run, as a dict (every figure a benchmark prints carries it)."""
    import numpy as np

    mem = total_memory_bytes()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": f"{platform.node()} {platform.platform()}",
        "cpu": cpu_name(), "cpus": os.cpu_count(),
        "memory_gb": None if mem is None else round(mem / 1024 ** 3, 1),
        "load_1min": round(load, 2),
        "python": platform.python_version(), "numpy": np.__version__,
        "commit": git_revision(),
    }


def print_header(title: str, info: dict | None = None) -> dict:
    """Print a benchmark's title, date and machine; returns the info dict."""
    info = info or machine_info()
    print(title)
    print(f"date      {info['date']}")
    print(f"machine   {info['cpu']}, {info['cpus']} CPUs, {info['memory_gb']} GB, load {info['load_1min']}")
    print(f"          {info['machine']}")
    print(f"software  python {info['python']}, numpy {info['numpy']}, commit {info['commit']}")
    print()
    return info


# --------------------------------------------------------------------------- timing and memory
def timed(fn, repeat: int = 1):
    """(result of the last call, best wall time in seconds over ``repeat`` calls)."""
    best, out = float("inf"), None
    for _ in range(max(int(repeat), 1)):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def self_maxrss_bytes() -> int:
    """This process's peak resident set so far (Linux reports ru_maxrss in KiB)."""
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def traced_peak(fn):
    """(result, peak bytes traced by tracemalloc during ``fn()``): Python-heap and numpy buffers."""
    was = tracemalloc.is_tracing()
    if not was:
        tracemalloc.start()
    tracemalloc.reset_peak()
    try:
        out = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        if not was:
            tracemalloc.stop()
    return out, int(peak)


@dataclass(frozen=True)
class ChildRun:
    """What :func:`run_child` saw: exit status, wall time, the child's own peak RSS, its output."""
    returncode: int
    wall_s: float
    maxrss_bytes: int
    stdout: str
    stderr: str


def run_child(argv: list[str], *, timeout_s: float | None = None, env: dict | None = None) -> ChildRun:
    """Run ``argv`` and return its exit status, wall time and peak RSS (``os.wait4`` on that child).

    Output goes through temporary files (no pipe can fill up and stall a long child). A child
    still running after ``timeout_s`` is killed (by its own pid) and reported with status -9.
    """
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, stdout=out, stderr=err, env=env, cwd=ROOT)
        deadline = None if timeout_s is None else t0 + timeout_s
        while True:
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid == p.pid:
                break
            if deadline is not None and time.perf_counter() > deadline:
                p.kill()
                pid, status, usage = os.wait4(p.pid, 0)
                break
            time.sleep(0.02)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)     # reaped here: tell Popen
        out.seek(0)
        err.seek(0)
        return ChildRun(p.returncode, wall, int(usage.ru_maxrss) * 1024, out.read(), err.read())


def python_argv(script: Path | str, *args: str) -> list[str]:
    """The command line that runs ``script`` with this interpreter (the venv's, when run from it)."""
    return [sys.executable, str(script), *map(str, args)]


# --------------------------------------------------------------------------- tables
def format_table(headers: list[str], rows: list[list], *, right: set[int] | None = None) -> str:
    """A plain-text table; numbers (and columns in ``right``) are right-aligned."""
    cells = [[str(h) for h in headers]] + [["" if v is None else str(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    numeric = set(right or ())
    for i in range(len(headers)):
        col = [r[i] for r in rows]
        if col and all(isinstance(v, (int, float)) or v is None for v in col):
            numeric.add(i)
    lines = []
    for k, r in enumerate(cells):
        parts = [r[i].rjust(widths[i]) if i in numeric else r[i].ljust(widths[i]) for i in range(len(headers))]
        lines.append("  ".join(parts).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def print_table(headers: list[str], rows: list[list], **kw) -> None:
    print(format_table(headers, rows, **kw))


def verdict(value: float, limit: float, *, unit: str) -> str:
    """'met, N % margin' or 'MISSED by D unit, R x the limit' for a value that must not exceed ``limit``."""
    if value <= limit:
        return f"met, {100 * (1 - value / limit):.0f} % margin under {limit:g} {unit}"
    return f"MISSED by {value - limit:.3g} {unit}, {value / limit:.1f}x the {limit:g} {unit} limit"


# --------------------------------------------------------------------------- plots
def scatter_plot(name: str, series, *, xlabel: str, ylabel: str, title: str, info: dict | None = None,
                 vlines=(), logx: bool = False, logy: bool = False) -> Path:
    """A scatter plot saved as ``bench/out/NAME`` (matplotlib, Agg backend); returns its path.

    ``series``: {legend name: [{"x", "y", optional "label"}, ...]} (or one list of points); each
    series gets its own marker and colour, labelled points are annotated. ``vlines``: (x, label)
    reference lines. The machine and date go in the figure's footer.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(series, dict):
        series = {"": list(series)}
    fig, ax = plt.subplots(figsize=(8.5, 5.5), dpi=110)
    markers = "osD^v<>"
    for i, (legend, points) in enumerate(series.items()):
        if not points:
            continue
        ax.plot([p["x"] for p in points], [p["y"] for p in points], markers[i % len(markers)], color=f"C{i}",
                label=legend or None, alpha=0.85)
        for p in points:
            if p.get("label"):
                ax.annotate(p["label"], (p["x"], p["y"]), textcoords="offset points", xytext=(5, 4), fontsize=8)
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    if logx:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(plain)
        ax.xaxis.set_minor_formatter(plain)
    if logy:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(plain)
    ax.tick_params(which="minor", labelsize=7)
    for i, (x, label) in enumerate(vlines):
        color = f"C{len(series) + i}"
        ax.axvline(x, color=color, linestyle="--", linewidth=1, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    info = info or machine_info()
    fig.text(0.01, 0.01, f"{info['date']}  {info['cpu']}, {info['cpus']} CPUs  commit {info['commit']}",
             fontsize=6, color="0.4")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path = out_dir() / name
    fig.savefig(path)
    plt.close(fig)
    return path
