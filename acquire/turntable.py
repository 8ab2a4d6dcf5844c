"""A rotary turntable driven by a GRBL 1.1 controller, on its A axis.

:class:`GrblTurntable` satisfies :class:`acquire.rig.Turntable`. It is a thin driver over an
injected :class:`~acquire.serialline.SerialLine`; :meth:`GrblTurntable.open` builds one from a
port name or pyserial URL.

The protocol (a subset of GRBL 1.1, enough for a DIY controller to speak)
-------------------------------------------------------------------------
Serial: 115200 baud, 8N1, no flow control. The host ends each line with ``\\n``; the controller
ends each line with ``\\r\\n`` (``\\n`` alone is accepted). ASCII only. Angles are degrees, written
with three decimals.

=====================  ====================================================================
host sends             controller replies
=====================  ====================================================================
(reset / port opened)  optional banner ``Grbl 1.1h ['$' for help]`` (ignored by the host)
``$I``                 any ``[...]`` lines, one of them ``[VER:1.1<x>.<date>:<name>]``, then
                       ``ok``. The version must start with ``1.1``.
``$H``                 runs the homing cycle and replies ``ok`` when it is **finished**, or
                       ``error:<n>`` / ``ALARM:<n>``. After homing A reads 0.000.
``G90 G0 A<deg>``      ``ok`` as soon as the move is accepted (the stage is still moving), or
                       ``error:<n>``; e.g. ``error:9`` when the controller is locked in alarm
                       (not homed yet). Units must be degrees (G21 with steps/degree in $103).
``?``                  a real-time command: the single byte ``?``, **no line end**. Reply, one
                       line, ``<State|MPos:<x>,<y>,<z>,<a>|...>``; State is ``Idle``, ``Run``,
                       ``Home``, ``Alarm``, ``Hold:<n>``, ``Jog``, ``Door:<n>``, ``Check`` or
                       ``Sleep``. Four axes, A last. ``WPos:`` may replace ``MPos:``; a ``WCO:``
                       field (work offset) is remembered and subtracted from ``MPos``.
=====================  ====================================================================

Lines starting ``[MSG:`` may appear at any time and are ignored. The host never sends anything
else, and every command above may be repeated safely (the host repeats one whose reply was lost
or garbled, up to ``retries`` times).

How a move is done and checked: refuse a setpoint outside ``min_deg..max_deg`` (or NaN) without
sending anything; send ``G90 G0 A<deg>``; poll ``?`` every ``poll_s`` until ``Idle``; the A
position then must be within ``tolerance_deg`` of the setpoint, else the stage stopped short
(or overshot) and a :class:`UserError` says by how much. ``Alarm`` while moving is an error; a move
still not ``Idle`` after ``move_timeout_s`` is an error.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from core.errors import UserError
from acquire.serialline import ReplyTimeout, SerialLine, open_serial_line

__all__ = ["GrblTurntable", "GrblStatus", "check_setpoint", "verify_position", "GRBL_ERRORS", "GRBL_ALARMS"]

#: The GRBL 1.1 error codes a turntable is likely to see (``error:<n>``).
GRBL_ERRORS = {
    1: "expected command letter",
    2: "bad number format",
    3: "invalid '$' statement",
    8: "'$' command only valid when idle",
    9: "G-code locked out during alarm or jog state",
    15: "travel exceeds machine limits",
    20: "unsupported or invalid g-code command",
    26: "no axis words in the command",
}

#: The GRBL 1.1 alarm codes (``ALARM:<n>``).
GRBL_ALARMS = {
    1: "hard limit triggered; position lost",
    2: "soft limit: target outside the machine travel",
    3: "reset while in motion; position lost",
    4: "probe fail",
    5: "probe fail",
    6: "homing fail: reset during homing",
    7: "homing fail: safety door opened during homing",
    8: "homing fail: could not clear the limit switch",
    9: "homing fail: limit switch not found",
}

_STATES = {"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"}
_HINT_HOME = "clear the cause (limit switch, obstruction), then home the turntable"


@dataclass(frozen=True)
class GrblStatus:
    """One ``?`` report: the machine state (``Idle``, ``Run``, ...) and the A position in degrees."""
    state: str
    a_deg: float


def check_setpoint(angle_deg: float, *, where: str, min_deg: float, max_deg: float) -> float:
    """Return ``angle_deg`` as a float, or raise UserError if it is NaN or outside the range.

    Out-of-range setpoints are refused, never clamped: a clamped move would photograph the wrong
    angle and record the requested one.
    """
    angle = float(angle_deg)
    if not (math.isfinite(angle) and min_deg <= angle <= max_deg):
        raise UserError(where, f"setpoint {angle_deg} deg is outside the range {min_deg:g}..{max_deg:g} deg; refused",
                        "check the turntable angles in the plan (the stage was not moved)")
    return angle


def verify_position(reached_deg: float, target_deg: float, *, where: str, tolerance_deg: float,
                    start_deg: float | None = None) -> float:
    """Return ``reached_deg`` if within ``tolerance_deg`` of ``target_deg``, else raise UserError.

    The message says "short of" when the stage stopped between ``start_deg`` and the target.
    """
    miss = reached_deg - target_deg
    if abs(miss) <= tolerance_deg:
        return reached_deg
    if start_deg is not None and (start_deg - target_deg) * miss > 0:
        how = "short of"
    elif start_deg is not None:
        how = "past"
    else:
        how = "away from"
    raise UserError(where, f"stopped at {reached_deg:.3f} deg, {abs(miss):.3f} deg {how} the setpoint "
                           f"{target_deg:.3f} deg (tolerance {tolerance_deg} deg)",
                    "check for an obstruction, a slipping belt or lost steps; home the turntable and try again")


def _ends_reply(line: str) -> bool:
    return line == "ok" or line.startswith("error:") or line.startswith("ALARM:")


def _ends_status(line: str) -> bool:
    return line.startswith("<") or line.startswith("ALARM:") or line.startswith("Grbl ")


def _code(line: str) -> int | None:
    try:
        return int(line.partition(":")[2])
    except ValueError:
        return None


class GrblTurntable:
    """A turntable on the A axis of a GRBL 1.1 controller (protocol in the module docstring).

    Parameters
    ----------
    line : SerialLine
        The open link; the turntable owns it from now on (:meth:`close` closes it).
    min_deg, max_deg : float
        Setpoints outside this range are refused.
    tolerance_deg : float
        How far the reported position may be from the setpoint after a move.
    home_deg : float or None
        Where A must read after homing; None: do not check.
    move_timeout_s, home_timeout_s : float
        Longest time a move or the homing cycle may take.
    poll_s : float
        Interval between ``?`` polls while moving.
    idle_grace_s : float
        How long the controller may report ``Idle`` away from the setpoint before the move counts
        as stopped short (covers the moment between ``ok`` and the start of motion).

    Raises
    ------
    UserError
        At construction, when the device does not identify as GRBL 1.1.
    """

    def __init__(self, line: SerialLine, *, min_deg: float = -360.0, max_deg: float = 360.0,
                 tolerance_deg: float = 0.05, home_deg: float | None = 0.0, move_timeout_s: float = 60.0,
                 home_timeout_s: float = 120.0, poll_s: float = 0.05, idle_grace_s: float = 0.25):
        if not min_deg < max_deg:
            raise ValueError(f"min_deg must be < max_deg, got {min_deg!r}, {max_deg!r}")
        if not tolerance_deg > 0:
            raise ValueError(f"tolerance_deg must be > 0, got {tolerance_deg!r}")
        self._line = line
        self.name = line.where
        self.min_deg = float(min_deg)
        self.max_deg = float(max_deg)
        self.tolerance_deg = float(tolerance_deg)
        self.home_deg = home_deg
        self.move_timeout_s = float(move_timeout_s)
        self.home_timeout_s = float(home_timeout_s)
        self.poll_s = float(poll_s)
        self.idle_grace_s = float(idle_grace_s)
        self._wco_a = 0.0
        self.identity = self._identify()

    @classmethod
    def open(cls, port: str, *, baudrate: int = 115200, timeout_s: float = 1.0, retries: int = 2,
             **options: Any) -> GrblTurntable:
        """Open ``port`` (name or pyserial URL), check the device is GRBL 1.1, return the turntable."""
        line = open_serial_line(port, device="turntable", baudrate=baudrate, timeout_s=timeout_s, retries=retries)
        try:
            return cls(line, **options)
        except BaseException:
            line.close()
            raise

    def __enter__(self) -> GrblTurntable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._line.close()

    # -- Turntable protocol ---------------------------------------------------------------------
    def home(self) -> None:
        """Run the homing cycle (``$H``), wait for ``Idle`` and check A reads ``home_deg``."""
        start = time.monotonic()
        self._command("$H", timeout_s=self.home_timeout_s)
        remaining = max(self.home_timeout_s - (time.monotonic() - start), self.poll_s)
        self._wait_idle("$H", self.home_deg, None, remaining)

    def move_to(self, angle_deg: float) -> float:
        """Move to ``angle_deg`` (absolute), wait until ``Idle``, verify and return the position reached."""
        target = round(check_setpoint(angle_deg, where=self.name, min_deg=self.min_deg, max_deg=self.max_deg), 3)
        start = self.status().a_deg
        command = f"G90 G0 A{target:.3f}"
        self._command(command)
        return self._wait_idle(command, target, start, self.move_timeout_s)

    def position(self) -> float:
        """The A position the controller reports, degrees."""
        return self.status().a_deg

    # -- more --------------------------------------------------------------------------------------
    def status(self) -> GrblStatus:
        """Poll ``?`` once."""
        return self._line.query("?", line_end=False, until=_ends_status, parse=self._parse_status)

    def _identify(self) -> str:
        def ends(line: str) -> bool:  # stop at once on a line no GRBL would send
            return _ends_reply(line) or not (line.startswith("[") or line.startswith("Grbl "))

        def parse(lines: list[str]) -> str:
            versions = [ln[5:].split(":")[0] for ln in lines if ln.startswith("[VER:")]
            if not versions:
                raise UserError(self.name, f"does not identify as Grbl 1.1: reply to '$I' was "
                                           f"{' | '.join(lines)!r}; is this the right port?")
            if not versions[0].startswith("1.1"):
                raise UserError(self.name, f"identifies as Grbl {versions[0]}, expected Grbl 1.1")
            return versions[0]

        try:
            return self._line.query("$I", until=ends, parse=parse)
        except ReplyTimeout as exc:
            if exc.received:
                raise UserError(self.name, f"does not identify as Grbl 1.1: reply to '$I' was "
                                           f"{' | '.join(exc.received)!r}; is this the right port?") from None
            raise

    def _command(self, command: str, *, timeout_s: float | None = None) -> None:
        def parse(lines: list[str]) -> None:
            last = lines[-1]
            if last == "ok":
                return
            code = _code(last)
            if last.startswith("error:"):
                hint = "home the turntable first" if code == 9 else None
                raise UserError(self.name, f"refused {command!r}: {last} ({GRBL_ERRORS.get(code, 'unknown error')})",
                                hint)
            raise UserError(self.name, f"alarm during {command!r}: {last} ({GRBL_ALARMS.get(code, 'unknown alarm')})",
                            _HINT_HOME)

        self._line.query(command, until=_ends_reply, parse=parse, timeout_s=timeout_s)

    def _parse_status(self, lines: list[str]) -> GrblStatus:
        for ln in lines:
            if ln.startswith("ALARM:"):
                code = _code(ln)
                raise UserError(self.name, f"alarm: {ln} ({GRBL_ALARMS.get(code, 'unknown alarm')})", _HINT_HOME)
            if ln.startswith("Grbl "):
                raise UserError(self.name, f"the controller reset itself ({ln!r}); its position is lost",
                                "check the power and the USB cable, then home the turntable")
        report = lines[-1]
        if not (report.startswith("<") and report.endswith(">")):
            raise ValueError("not a status report '<...>'")
        fields = report[1:-1].split("|")
        state = fields[0].split(":")[0]
        if state not in _STATES:
            raise ValueError(f"unknown state {state!r}")
        mpos = wpos = None
        for field in fields[1:]:
            key, _, value = field.partition(":")
            if key in ("MPos", "WPos", "WCO"):
                numbers = [float(v) for v in value.split(",")]
                if len(numbers) < 4 or not all(math.isfinite(v) for v in numbers):
                    raise ValueError(f"{key} must hold four finite axes X,Y,Z,A")
                if key == "WCO":
                    self._wco_a = numbers[3]
                elif key == "MPos":
                    mpos = numbers[3]
                else:
                    wpos = numbers[3]
        if wpos is not None:
            return GrblStatus(state, wpos)
        if mpos is None:
            raise ValueError("no MPos or WPos field")
        return GrblStatus(state, mpos - self._wco_a)

    def _wait_idle(self, command: str, target: float | None, start: float | None, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        idle_away_since: float | None = None
        while True:
            st = self.status()
            now = time.monotonic()
            if st.state == "Idle":
                if target is None or abs(st.a_deg - target) <= self.tolerance_deg:
                    return st.a_deg
                if idle_away_since is None:
                    idle_away_since = now
                elif now - idle_away_since >= self.idle_grace_s:
                    return verify_position(st.a_deg, target, where=self.name, tolerance_deg=self.tolerance_deg,
                                           start_deg=start)
            elif st.state == "Alarm":
                raise UserError(self.name, f"went into alarm during {command!r} at {st.a_deg:.3f} deg", _HINT_HOME)
            else:
                idle_away_since = None
            if now >= deadline:
                setpoint = "" if target is None else f", setpoint {target:.3f} deg"
                raise UserError(self.name, f"still {st.state} {timeout_s:.1f} s after {command!r} "
                                           f"(at {st.a_deg:.3f} deg{setpoint})",
                                "check that nothing blocks the stage and the controller is not paused (Hold/Door)")
            time.sleep(self.poll_s)
