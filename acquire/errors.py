"""The one exception type a person reads, and the one place that turns it into an exit code."""
from __future__ import annotations

import difflib
import sys
from collections.abc import Callable, Iterable


class UserError(Exception):
    """A problem the user can fix: printed as ``where: what`` plus an optional hint, exit status 1.

    Parameters
    ----------
    where : str
        The file, device or key the problem is in (``session/session.toml``).
    what : str
        What is wrong, with the measured value against its limit where there is one.
    hint : str, optional
        What to do about it.
    """

    def __init__(self, where: str, what: str, hint: str | None = None):
        self.where = str(where)
        self.what = what
        self.hint = hint
        super().__init__(self.message())

    def message(self) -> str:
        text = f"{self.where}: {self.what}"
        if self.hint:
            text += f"\n  hint: {self.hint}"
        return text


def did_you_mean(word: str, choices: Iterable[str]) -> str | None:
    """A hint naming the closest of ``choices`` to ``word``, or None."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'?" if close else None


def run_cli(body: Callable[[], int]) -> int:
    """Run a command body; map UserError to one message on stderr and exit status 1."""
    try:
        return body()
    except UserError as exc:
        print(exc.message(), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
