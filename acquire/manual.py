"""The technician at the terminal: an :class:`acquire.rig.Operator` that prompts and waits for Enter.

Each manual step is one prompt, ``[ 12/98] turn the sphere to 90 deg, press Enter (q to stop):``;
Enter confirms it is done, ``q`` (or ``stop``) stops the run there, cleanly (nothing is in progress
at a prompt; ``acquire run`` resumes). Ctrl-C at a prompt stops the same way.

It reads lines, so it works on a terminal and with piped input alike. With no input at all (stdin
closed, ``/dev/null``, a service with no terminal) the first prompt fails with one line saying so,
instead of hanging or pretending the step was done.
"""
from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TextIO

from core.errors import UserError
from acquire.rig import StopRequested

_STOP_WORDS = {"q", "quit", "stop"}


class TerminalOperator:
    """Prompts on ``output`` and waits for a line on ``input``.

    Parameters
    ----------
    input, output : text streams, optional
        Default ``sys.stdin`` and ``sys.stdout`` (looked up at each prompt, so tests may swap them).
    prefix : callable, optional
        Returns text put before each prompt (the CLI passes the shot counter).
    """

    name = "technician at the terminal"

    def __init__(self, input: TextIO | None = None, output: TextIO | None = None, *,
                 prefix: Callable[[], str] | None = None):
        self._input = input
        self._output = output
        self.prefix = prefix or (lambda: "")
        self.log: list[tuple[str, str]] = []

    @property
    def input(self) -> TextIO | None:
        return self._input if self._input is not None else sys.stdin

    @property
    def output(self) -> TextIO:
        return self._output if self._output is not None else sys.stdout

    def request(self, action: str, text: str, **params) -> None:
        """Show ``text``, wait for Enter; raise StopRequested on ``q``, UserError when there is no input."""
        out, inp = self.output, self.input
        prompt = f"{self.prefix()}{text}, press Enter (q to stop): "
        if inp is None or getattr(inp, "closed", False):
            raise self._no_input(text, "there is no standard input")
        while True:
            out.write(prompt)
            out.flush()
            try:
                line = inp.readline()
            except (OSError, ValueError) as exc:  # a closed or unreadable stream
                raise self._no_input(text, f"standard input cannot be read ({exc})") from None
            if not line:
                out.write("\n")
                out.flush()
                raise self._no_input(text, "standard input is closed (end of file)")
            answer = line.strip().lower()
            if answer in _STOP_WORDS:
                raise StopRequested(text)
            if answer == "":
                self.log.append((action, text))
                return
            out.write("  (press Enter when it is done, or type q to stop)\n")

    def _no_input(self, text: str, why: str) -> UserError:
        return UserError("manual rig", f"no one to confirm '{text}': {why}",
                         "run 'acquire run' in a terminal, or attach devices (--rig serial --turntable PORT ...)")
