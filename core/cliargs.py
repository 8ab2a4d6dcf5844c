"""argparse types the commands share: a bad value is one line naming the option and what was expected."""
from __future__ import annotations

import argparse
import math

from core import __version__


def size_type(*, min_width: int = 1, min_height: int = 1, max_side: int | None = None):
    """A ``WIDTHxHEIGHT`` type, e.g. ``181x64``, with the limits a command needs."""
    def parse(text: str) -> tuple[int, int]:
        try:
            w, h = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT like 181x64, got {text!r}") from None
        if w < min_width or h < min_height or (max_side is not None and max(w, h) > max_side):
            top = f", at most {max_side}" if max_side is not None else ""
            raise argparse.ArgumentTypeError(f"expected width >= {min_width} and height >= {min_height}{top}, "
                                             f"got {text!r}")
        return w, h
    return parse


def _number(text: str, ok, expected: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    return _number(text, lambda v: v > 0, "a number > 0")


def nonnegative(text: str) -> float:
    """A finite number >= 0."""
    return _number(text, lambda v: v >= 0, "a number >= 0")


def count_type(*, lo: int = 0, hi: int | None = None):
    """An argparse type: an integer in lo..hi (hi None: no upper bound)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected an integer {lo}..{'' if hi is None else hi}, got {text!r}")
        return value
    return parse


# --------------------------------------------------------------------------- flags every command shares
def package_version() -> str:
    """cdrf-lab's version from the installed package's metadata (the source tree's when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cdrf-lab")
    except PackageNotFoundError:
        return __version__


def add_version_flag(parser: argparse.ArgumentParser) -> None:
    """``--version``: prints ``PROG (cdrf-lab) VERSION`` on stdout and exits 0."""
    parser.add_argument("--version", action="version", version=f"{parser.prog} (cdrf-lab) {package_version()}")


def add_quiet_flag(parser: argparse.ArgumentParser) -> None:
    """``-q/--quiet``: no progress lines or bars (results on stdout and warnings on stderr stay)."""
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress lines or bars on stderr (results and warnings are still printed)")


def add_json_flag(parser: argparse.ArgumentParser, what: str) -> None:
    """``--json``: ``what`` as one JSON document on stdout, nothing else there."""
    parser.add_argument("--json", action="store_true", help=f"print {what} as JSON on stdout (nothing else there)")


class Progress:
    """Progress and warnings on stderr for one command; results go to stdout, elsewhere.

    Lines are written whole, one ``write`` each under one lock, so lines from threads never run
    into each other; while a bar is shown they go through ``tqdm.write`` (above the bar). Bars
    (tqdm) appear only when the stream is a terminal and not ``quiet``; lines appear unless
    ``quiet``; warnings always.
    """

    def __init__(self, *, quiet: bool = False, stream=None):
        import sys
        import threading

        self.quiet = bool(quiet)
        self.stream = stream if stream is not None else sys.stderr
        self._lock = threading.RLock()
        self._bars = 0

    @property
    def bars_enabled(self) -> bool:
        isatty = getattr(self.stream, "isatty", None)
        return not self.quiet and bool(isatty and isatty())

    def _width(self) -> dict:
        """tqdm's width settings: follow the terminal, or 80 columns where it reports none (a fresh
        pseudo-terminal says 0 x 0, and tqdm draws nothing at width 0)."""
        import os

        try:
            columns = os.get_terminal_size(self.stream.fileno()).columns
        except (OSError, AttributeError, ValueError):
            columns = 0
        return {"dynamic_ncols": True} if columns > 0 else {"ncols": 80}

    def _write(self, text: str) -> None:
        with self._lock:
            if self._bars:
                from tqdm import tqdm
                tqdm.write(text, file=self.stream)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()

    def result(self, text: str) -> None:
        """A result line on stdout; while a bar is shown, written above it (not into its line)."""
        import sys

        with self._lock:
            if self._bars:
                from tqdm import tqdm
                tqdm.write(text, file=sys.stdout)
            else:
                sys.stdout.write(text + "\n")
            sys.stdout.flush()

    def line(self, text: str) -> None:
        """A progress line (dropped with ``quiet``)."""
        if not self.quiet:
            self._write(text)

    def warn(self, text: str) -> None:
        """``warning: text``, always."""
        self._write(f"warning: {text}")

    def bar(self, total: int | None, desc: str, unit: str = "step"):
        """A context manager yielding ``update(n=1)`` (thread-safe); a bar of ``total`` steps on a
        terminal, refreshed at least twice a second (so an open-ended one, ``total=None``, shows its
        elapsed time), else nothing."""
        from contextlib import contextmanager

        @contextmanager
        def manage():
            if not self.bars_enabled or total == 0:
                yield lambda n=1: None
                return
            import threading

            from tqdm import tqdm

            with self._lock:
                bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=False, mininterval=0.1,
                           **self._width())
                self._bars += 1
            stop = threading.Event()

            def tick():
                while not stop.wait(0.5):
                    with self._lock:
                        bar.refresh()
            ticker = threading.Thread(target=tick, daemon=True, name="progress-bar")
            ticker.start()

            def update(n: int = 1) -> None:
                with self._lock:
                    bar.update(n)
            try:
                yield update
            finally:
                stop.set()
                ticker.join()
                with self._lock:
                    bar.close()
                    self._bars -= 1
        return manage()
