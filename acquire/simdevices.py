"""Simulated devices, in memory: a turntable and a light controller with optional injected faults.

They satisfy :class:`acquire.rig.Turntable` and :class:`acquire.rig.LightController`, refuse what
the real drivers refuse (with the same checks, from :mod:`acquire.turntable` and
:mod:`acquire.lightctl`) and fail the way a real device fails. The shared contract tests
(``tests/acquire/test_device_contract.py``) hold them and the serial drivers to the same behaviour.
Moves are instant. Faults are plain attributes, settable at any time:

- ``stop_short_deg`` (turntable): every move ends this far short of its setpoint (a blocked stage).
- ``clamp_intensity`` (light): the lamp cannot go above this; read-back shows what it reached.
- ``disconnect_after`` (both): answer this many more calls, then the link is gone for good
  (``None``: never).
"""
from __future__ import annotations

import math

from core.errors import UserError
from acquire.lightctl import check_intensity, verify_output
from acquire.turntable import check_setpoint, verify_position

__all__ = ["SimTurntable", "SimLightController"]


class _Link:
    """The fault that ends every call after ``disconnect_after`` more."""

    name: str
    disconnect_after: int | None

    def _call(self, what: str) -> None:
        if self.disconnect_after is not None:
            if self.disconnect_after <= 0:
                raise UserError(self.name, f"connection lost during {what} (simulated)",
                                "check the cable and the power, then connect again")
            self.disconnect_after -= 1


class SimTurntable(_Link):
    """An ideal turntable that homes to 0 deg and moves instantly.

    Parameters
    ----------
    min_deg, max_deg, tolerance_deg
        As :class:`acquire.turntable.GrblTurntable`.
    requires_home : bool
        Refuse moves until :meth:`home` has run (as a GRBL controller with homing enabled does).
    stop_short_deg : float
        Fault: stop this far short of every setpoint.
    disconnect_after : int or None
        Fault: answer this many calls, then fail every call with "connection lost".
    """

    def __init__(self, *, name: str = "simulated turntable", min_deg: float = -360.0, max_deg: float = 360.0,
                 tolerance_deg: float = 0.05, requires_home: bool = True, stop_short_deg: float = 0.0,
                 disconnect_after: int | None = None):
        self.name = name
        self.min_deg = float(min_deg)
        self.max_deg = float(max_deg)
        self.tolerance_deg = float(tolerance_deg)
        self.requires_home = requires_home
        self.stop_short_deg = float(stop_short_deg)
        self.disconnect_after = disconnect_after
        self.homed = False
        self.moves: list[float] = []
        self._a_deg = 0.0

    def home(self) -> None:
        self._call("home()")
        self._a_deg = 0.0
        self.homed = True

    def move_to(self, angle_deg: float) -> float:
        target = check_setpoint(angle_deg, where=self.name, min_deg=self.min_deg, max_deg=self.max_deg)
        self._call(f"move_to({angle_deg})")
        if self.requires_home and not self.homed:
            raise UserError(self.name, f"refused move_to({angle_deg}): not homed", "home the turntable first")
        start = self._a_deg
        travel = target - start
        if abs(travel) > self.stop_short_deg:
            self._a_deg = round(target - math.copysign(self.stop_short_deg, travel), 3)
        self.moves.append(target)
        return verify_position(self._a_deg, target, where=self.name, tolerance_deg=self.tolerance_deg,
                               start_deg=start)

    def position(self) -> float:
        self._call("position()")
        return self._a_deg

    def close(self) -> None:
        pass


class SimLightController(_Link):
    """An ideal light controller with 0.001 intensity steps and read-back.

    Parameters
    ----------
    clamp_intensity : float or None
        Fault: the lamp cannot go above this (the read-back shows it, so :meth:`set_output` fails).
    disconnect_after : int or None
        Fault: answer this many calls, then fail every call with "connection lost".
    """

    def __init__(self, *, name: str = "simulated light", clamp_intensity: float | None = None,
                 disconnect_after: int | None = None):
        self.name = name
        self.clamp_intensity = clamp_intensity
        self.disconnect_after = disconnect_after
        self.on = False
        self.intensity = 0.0

    def set_output(self, *, on: bool, intensity: float = 1.0) -> tuple[bool, float]:
        value = round(check_intensity(intensity, where=self.name), 3)
        self._call(f"set_output(on={on}, intensity={intensity})")
        self.on = bool(on)
        self.intensity = value
        reached = value if self.clamp_intensity is None else min(value, self.clamp_intensity)
        return verify_output((self.on, reached), (self.on, value), where=self.name)

    def close(self) -> None:
        pass
