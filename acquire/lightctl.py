"""A light controller on a serial line, speaking a small SCPI-like protocol.

:class:`SerialLightController` satisfies :class:`acquire.rig.LightController`. It is a thin driver
over an injected :class:`~acquire.serialline.SerialLine`; :meth:`SerialLightController.open`
builds one from a port name or pyserial URL.

The protocol (a DIY controller, e.g. a microcontroller driving an LED through a PWM or a DAC)
---------------------------------------------------------------------------------------------
Serial: 115200 baud, 8N1, no flow control, ASCII. Every command is one line ending ``\\n``; every
command gets exactly one reply line ending ``\\n`` (a ``\\r`` before it is accepted). Commands are
case-insensitive. The controller must never change the output on its own.

=================  ===========================================================================
host sends         controller replies
=================  ===========================================================================
``*IDN?``          ``<maker>,<model>,<serial>,<version>``; the host checks ``<model>``
                   (``LIGHTCTL`` unless told otherwise), e.g. ``CDRF,LIGHTCTL,0001,1.0``
``OUT 0|1``        ``OK``: light off / on
``OUT?``           ``0`` or ``1``
``INT <x>``        ``OK``; ``<x>`` the intensity 0.000..1.000, three decimals, applied at once
                   (also while the output is off, for the next ``OUT 1``)
``INT?``           the intensity in effect, three decimals, e.g. ``0.500``
=================  ===========================================================================

Any command the controller cannot carry out gets ``ERR <text>`` (``ERR out of range``,
``ERR unknown command``). A controller that cannot reach an intensity must report, in ``INT?``,
what it did reach: the host reads every setting back and refuses a mismatch. All commands may be
repeated safely (the host repeats one whose reply was lost or garbled, up to ``retries`` times).
"""
from __future__ import annotations

import math
import re
from typing import Any

from core.errors import UserError
from acquire.serialline import SerialLine, open_serial_line

__all__ = ["SerialLightController", "check_intensity", "verify_output", "INTENSITY_STEP"]

#: The protocol's intensity resolution.
INTENSITY_STEP = 0.001
_INT_RE = re.compile(r"[01]\.\d{3}")  # replies carry exactly three decimals


def check_intensity(intensity: float, *, where: str) -> float:
    """Return ``intensity`` as a float, or raise UserError if it is NaN or outside 0..1 (never clamped)."""
    value = float(intensity)
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise UserError(where, f"intensity {intensity} is outside 0..1; refused",
                        "check the light intensity in the plan (the light was not changed)")
    return value


def verify_output(read_back: tuple[bool, float], wanted: tuple[bool, float], *, where: str) -> tuple[bool, float]:
    """Return ``read_back`` if it matches ``wanted`` (intensity within half a step), else raise UserError."""
    on, intensity = read_back
    if on != wanted[0] or abs(intensity - wanted[1]) > INTENSITY_STEP / 2 + 1e-9:
        def show(state: tuple[bool, float]) -> str:
            return f"{'on' if state[0] else 'off'} at {state[1]:.3f}"
        raise UserError(where, f"reads back {show(read_back)} after being set {show(wanted)}",
                        "the controller did not apply the setting; check its power supply and the lamp")
    return read_back


class SerialLightController:
    """A light controller speaking the protocol in the module docstring.

    Parameters
    ----------
    line : SerialLine
        The open link; the controller owns it from now on (:meth:`close` closes it).
    model : str
        The ``<model>`` field ``*IDN?`` must report.

    Raises
    ------
    UserError
        At construction, when the device does not identify as ``model``.
    """

    def __init__(self, line: SerialLine, *, model: str = "LIGHTCTL"):
        self._line = line
        self.name = line.where
        self.model = model
        self.identity = self._identify()

    @classmethod
    def open(cls, port: str, *, baudrate: int = 115200, timeout_s: float = 1.0, retries: int = 2,
             **options: Any) -> SerialLightController:
        """Open ``port`` (name or pyserial URL), check the device identifies, return the controller."""
        line = open_serial_line(port, device="light controller", baudrate=baudrate, timeout_s=timeout_s,
                                retries=retries)
        try:
            return cls(line, **options)
        except BaseException:
            line.close()
            raise

    def __enter__(self) -> SerialLightController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._line.close()

    # -- LightController protocol ---------------------------------------------------------------
    def set_output(self, *, on: bool, intensity: float = 1.0) -> tuple[bool, float]:
        """Set intensity and on/off, read both back, verify and return ``(on, intensity)``.

        The intensity is sent rounded to the protocol's 0.001 step. When switching on, the
        intensity is set first (no flash at the old level); when switching off, the output first.
        """
        value = round(check_intensity(intensity, where=self.name), 3)
        if on:
            self._set(f"INT {value:.3f}")
            self._set("OUT 1")
        else:
            self._set("OUT 0")
            self._set(f"INT {value:.3f}")
        return verify_output(self.read_output(), (bool(on), value), where=self.name)

    def read_output(self) -> tuple[bool, float]:
        """``(on, intensity)`` as the controller reports them (``OUT?``, ``INT?``)."""
        return self._query("OUT?", _parse_out), self._query("INT?", _parse_int)

    # -- internals ------------------------------------------------------------------------------
    def _identify(self) -> str:
        def parse(reply: str) -> str:
            fields = [f.strip() for f in reply.split(",")]
            if len(fields) != 4 or fields[1].upper() != self.model.upper():
                raise UserError(self.name, f"identifies as {reply!r}, expected '<maker>,{self.model},<serial>,"
                                           f"<version>'; is this the right port?")
            return reply
        return self._line.query("*IDN?", parse=parse)

    def _refused(self, command: str, reply: str) -> UserError:
        return UserError(self.name, f"refused {command!r}: {reply}")

    def _set(self, command: str) -> None:
        def parse(reply: str) -> None:
            if reply.upper().startswith("ERR"):
                raise self._refused(command, reply)
            if reply.upper() != "OK":
                raise ValueError("expected 'OK' or 'ERR ...'")
        self._line.query(command, parse=parse)

    def _query(self, command: str, convert: Any) -> Any:
        def parse(reply: str) -> Any:
            if reply.upper().startswith("ERR"):
                raise self._refused(command, reply)
            return convert(reply)
        return self._line.query(command, parse=parse)


def _parse_out(reply: str) -> bool:
    if reply not in ("0", "1"):
        raise ValueError("expected '0' or '1'")
    return reply == "1"


def _parse_int(reply: str) -> float:
    if not _INT_RE.fullmatch(reply):
        raise ValueError("expected an intensity 0.000..1.000, three decimals")
    value = float(reply)
    if not 0.0 <= value <= 1.0:
        raise ValueError("expected an intensity 0.000..1.000")
    return value
