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


def os_error_message(exc: OSError) -> UserError:
    """An OS error (a read-only or full disk, a file where a folder belongs, no permission) as a message
    naming the path, what the system said and what to do."""
    import errno
    where = exc.filename or "file system"
    if exc.filename2:
        where = f"{exc.filename} -> {exc.filename2}"
    text = exc.strerror or str(exc) or type(exc).__name__
    hints = {errno.EACCES: "check the permissions of the folder (and that the disk is not read-only)",
             errno.EPERM: "check the permissions (and that the file or folder is not immutable)",
             errno.EROFS: "the disk is read-only; choose a writable folder (e.g. with --out)",
             errno.ENOSPC: "free some disk space, then run again",
             errno.EEXIST: "a file of that name is in the way; expected a folder (move it, or choose another --out)",
             errno.ENOTDIR: "a file of that name is in the way where a folder is expected; choose another path",
             errno.EISDIR: "expected a file name, got a folder",
             errno.ENOENT: "check the path"}
    hint = hints.get(exc.errno) if exc.errno is not None else None
    return UserError(where, text, hint or "check the path and that the disk is readable and writable")


def run_cli(body: Callable[[], int]) -> int:
    """Run a command body: the one boundary between a command and the person who ran it.

    UserError, and the failures a command cannot foresee in detail but a person can fix (an OS
    error: a read-only or full disk, a file where a folder belongs; MemoryError: an allocation the
    machine refused; OverflowError: a number too large for the arithmetic) become one message on
    stderr and exit status 1. Ctrl-C is exit status 130. A broken pipe (output piped into ``head``)
    is left to the caller.
    """
    try:
        return body()
    except UserError as exc:
        print(exc.message(), file=sys.stderr)
        return 1
    except BrokenPipeError:
        raise
    except OSError as exc:
        print(os_error_message(exc).message(), file=sys.stderr)
        return 1
    except MemoryError as exc:
        detail = f" ({exc})" if str(exc) else ""
        print(UserError(_prog(), f"not enough memory{detail}",
                        "check the sizes asked for (image, LUT, --width) and the input files").message(),
              file=sys.stderr)
        return 1
    except OverflowError as exc:
        print(UserError(_prog(), f"a number is out of range ({exc})",
                        "check the numbers in the options and input files").message(), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _prog() -> str:
    import os
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "command"
