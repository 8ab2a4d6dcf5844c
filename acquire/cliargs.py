"""argparse types the commands share: a bad value is one line naming the option and what was expected."""
from __future__ import annotations

import argparse
import math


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
