"""A line-protocol serial port: send a command, read the reply lines, with a timeout and bounded retries.

Drivers (:mod:`acquire.turntable`, :mod:`acquire.lightctl`) are thin classes over an injected
:class:`SerialLine`; they do not inherit from it or from a pyserial port. Every failure of the link
becomes a :class:`~core.errors.UserError` subclass whose message names the device, the port and
the command (``turntable on /dev/ttyUSB0: no reply to 'G0 A90' within 5.0 s``), never a traceback
from pyserial.

What one :meth:`SerialLine.query` does, per attempt:

1. discard whatever is waiting in the input (a late reply to an earlier command, a boot banner);
2. write the command, ASCII, followed by the line end (``\\n``) unless ``line_end=False``
   (real-time single-byte commands such as GRBL's ``?``);
3. read lines (``\\n``-terminated; a trailing ``\\r`` is dropped, empty lines are skipped) until
   ``until(line)`` says the reply is complete (one line when ``until`` is None), all within
   ``timeout_s``;
4. hand the line (or the list of lines) to ``parse``. ``parse`` raises :class:`ValueError` for a
   reply that makes no sense (a garbled line) and :class:`UserError` for a well-formed refusal
   from the device (``ERR ...``, ``error:9``), which is not retried.

A timeout or a garbled reply is retried ``retries`` times (so all commands sent through here must
be safe to repeat: absolute setpoints and queries are); a lost connection is not retried.

Line protocols without sequence numbers cannot tell a late reply from a fresh one: a reply that
arrives after ``timeout_s`` may be read as the reply to the repeated command. Step 1 drops such
replies when they arrive between commands, and strict parsers (a value where a value is due, ``OK``
where ``OK`` is due) plus the drivers' read-back checks catch most of the rest; still, choose
``timeout_s`` well above the device's slowest reply rather than close to it.
"""
from __future__ import annotations

import errno as _errno
import os
import time
from collections.abc import Callable
from typing import Any

import serial

from core.errors import UserError

try:  # termios.error is not an OSError; pyserial lets it escape from reset_input_buffer()
    import termios as _termios
    _PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, _termios.error)
except ImportError:  # pragma: no cover - not POSIX
    _PORT_ERRORS = (serial.SerialException, OSError)

__all__ = ["SerialLine", "open_serial_line", "LinkError", "ReplyTimeout", "GarbledReply", "LinkLost"]

_HINT_LINK = "check the cable, the power and the baud rate"


class LinkError(UserError):
    """Base of the errors of a serial link (a UserError: the user can fix the cable or the port)."""


class ReplyTimeout(LinkError):
    """No (complete) reply within the timeout. ``received`` holds the lines that did arrive."""

    def __init__(self, where: str, what: str, hint: str | None = None, *, received: list[str] | None = None):
        super().__init__(where, what, hint)
        self.received = list(received or [])


class GarbledReply(LinkError):
    """A reply arrived but is not text, or not what the command's reply must look like."""


class LinkLost(LinkError):
    """The port went away (unplugged, powered off) while talking to the device."""


class _Timeout(Exception):
    def __init__(self, lines: list[str], partial: bytes):
        self.lines = lines
        self.partial = partial


class _Garbled(Exception):
    def __init__(self, raw: bytes | str, reason: str):
        self.raw = raw
        self.reason = reason


class SerialLine:
    """A command/reply line protocol over an already open pyserial port (injected).

    Parameters
    ----------
    port : serial.SerialBase
        An open port, e.g. from :func:`serial.serial_for_url`. The SerialLine owns it from now on
        and closes it in :meth:`close`.
    device : str
        What is on the other end, for messages (``"turntable"``).
    port_name : str, optional
        The port's name for messages; default ``port.port``.
    timeout_s : float
        Default time allowed for one attempt's whole reply, seconds.
    retries : int
        Default number of extra attempts after a timeout or a garbled reply.
    eol : bytes
        Line terminator written after each command and expected after each reply line.
    """

    def __init__(self, port: Any, *, device: str, port_name: str | None = None, timeout_s: float = 1.0,
                 retries: int = 2, eol: bytes = b"\n"):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries!r}")
        self._port = port
        self.device = device
        self.port_name = port_name or str(getattr(port, "port", None) or "?")
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.eol = bytes(eol)
        self.where = f"{device} on {self.port_name}"

    # -- context management -------------------------------------------------------------------
    def __enter__(self) -> SerialLine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._port is None

    def close(self) -> None:
        """Close the port (idempotent; errors from a port that is already gone are ignored)."""
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except _PORT_ERRORS:
                pass

    # -- the one operation --------------------------------------------------------------------
    def query(self, command: str, *, parse: Callable[[Any], Any] | None = None,
              until: Callable[[str], bool] | None = None, timeout_s: float | None = None,
              retries: int | None = None, line_end: bool = True) -> Any:
        """Send ``command`` and return ``parse(reply)``.

        Parameters
        ----------
        command : str
            ASCII text, without the line end.
        parse : callable, optional
            Called with the reply line (``until`` None) or the list of lines (``until`` given);
            its result is returned. Raise ValueError for a garbled reply (retried), UserError for a
            refusal (not retried). Default: return the reply as it is.
        until : callable, optional
            ``until(line) -> bool``: True for the line that completes a multi-line reply.
        timeout_s, retries : optional
            Override the line's defaults for this command.
        line_end : bool
            Write the line end after the command (False for real-time single-byte commands).

        Raises
        ------
        ReplyTimeout, GarbledReply, LinkLost
            Naming the device, the port and the command.
        """
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        retries = self.retries if retries is None else int(retries)
        data = command.encode("ascii") + (self.eol if line_end else b"")
        attempts = retries + 1
        failure: _Timeout | _Garbled | None = None
        for _ in range(attempts):
            try:
                port = self._open_port(command)
                port.reset_input_buffer()
                port.write(data)
                lines = self._read_reply(port, command, until, time.monotonic() + timeout_s)
            except (_Timeout, _Garbled) as exc:
                failure = exc
                continue
            except serial.SerialTimeoutException as exc:
                raise LinkLost(self.where, f"could not send {command!r} within {timeout_s} s ({exc})",
                               _HINT_LINK) from None
            except _PORT_ERRORS as exc:
                raise self._lost(command, exc) from None
            reply = lines if until is not None else lines[0]
            if parse is None:
                return reply
            try:
                return parse(reply)
            except ValueError as exc:
                failure = _Garbled(" | ".join(lines), str(exc))
        tries = f" ({attempts} tries)" if attempts > 1 else ""
        if isinstance(failure, _Timeout):
            what = f"no reply to {command!r} within {timeout_s} s{tries}"
            if failure.lines or failure.partial:
                got = failure.lines + ([repr(failure.partial)] if failure.partial else [])
                what = f"no complete reply to {command!r} within {timeout_s} s{tries}; got {' | '.join(got)}"
            raise ReplyTimeout(self.where, what, _HINT_LINK, received=failure.lines) from None
        assert failure is not None
        raise GarbledReply(self.where, f"garbled reply to {command!r}: {failure.raw!r} ({failure.reason}){tries}",
                           _HINT_LINK) from None

    # -- internals ----------------------------------------------------------------------------
    def _open_port(self, command: str) -> Any:
        if self._port is None:
            raise LinkLost(self.where, f"cannot send {command!r}: the port is closed")
        return self._port

    def _lost(self, command: str, exc: BaseException) -> LinkLost:
        return LinkLost(self.where, f"connection lost during {command!r} ({_describe(exc)})",
                        "check the cable and the power, then connect again")

    def _read_reply(self, port: Any, command: str, until: Callable[[str], bool] | None,
                    deadline: float) -> list[str]:
        lines: list[str] = []
        while True:
            raw, partial = self._read_line(port, deadline)
            if raw is None:
                raise _Timeout(lines, partial)
            raw = raw.rstrip(b"\r")
            if not raw:
                continue
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError:
                raise _Garbled(raw, "not ASCII text") from None
            if not text.isprintable():
                raise _Garbled(raw, "control characters in the line")
            lines.append(text)
            if until is None or until(text):
                return lines

    def _read_line(self, port: Any, deadline: float) -> tuple[bytes | None, bytes]:
        buf = bytearray()
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, bytes(buf)
            port.timeout = remaining
            chunk = port.read_until(self.eol)
            buf += chunk
            if buf.endswith(self.eol):
                return bytes(buf[: -len(self.eol)]), b""


def _describe(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if code is None and len(exc.args) == 2 and isinstance(exc.args[0], int):
        code = exc.args[0]  # termios.error(errno, text)
    if isinstance(code, int) and code:
        return os.strerror(code)
    return str(exc) or type(exc).__name__


_OPEN_REASONS = {
    _errno.ENOENT: "no such port; check the cable and the port name",
    _errno.ENODEV: "no such device; check the cable and the port name",
    _errno.ENXIO: "no such device; check the cable and the port name",
    _errno.EACCES: "permission denied; add your user to the 'dialout' group (then log in again)",
    _errno.EPERM: "permission denied; add your user to the 'dialout' group (then log in again)",
    _errno.EBUSY: "port busy; is another program using it?",
}


def open_serial_line(port: str, *, device: str, baudrate: int = 115200, timeout_s: float = 1.0,
                     retries: int = 2, eol: bytes = b"\n", **serial_options: Any) -> SerialLine:
    """Open ``port`` (a name such as ``/dev/ttyUSB0`` or ``COM3``, or a pyserial URL) as a SerialLine.

    Parameters
    ----------
    port : str
        Passed to :func:`serial.serial_for_url`, so ``socket://host:port``, ``rfc2217://...`` and
        the other pyserial URL schemes work as well as device names.
    device : str
        What is expected on the other end, for messages (``"turntable"``).
    baudrate, timeout_s, retries, eol
        See :class:`SerialLine`; 8 data bits, no parity, 1 stop bit, no flow control.
    **serial_options
        More keyword arguments for :func:`serial.serial_for_url`.

    Raises
    ------
    UserError
        One line, naming the device and the port, when the port cannot be opened.
    """
    where = f"{device} on {port}"
    try:
        handle = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s, write_timeout=timeout_s,
                                       **serial_options)
    except ValueError as exc:  # unknown URL scheme, bad parameter
        raise UserError(where, f"cannot open the port ({exc})") from None
    except _PORT_ERRORS as exc:
        code = getattr(exc, "errno", None)
        reason = _OPEN_REASONS.get(code) if isinstance(code, int) else None
        if reason is None:
            reason = os.strerror(code) if isinstance(code, int) and code else str(exc)
        raise UserError(where, f"cannot open the port: {reason}") from None
    return SerialLine(handle, device=device, port_name=port, timeout_s=timeout_s, retries=retries, eol=eol)
