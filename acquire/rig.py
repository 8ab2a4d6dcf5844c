"""The rig abstraction: small device protocols that the simulated and the real rig both satisfy.

A rig is a camera, optionally a turntable, a light controller and a light arm (a second rotation
stage that carries the collimated light around the sphere, for light-angle sweeps), and an operator
for the steps no device can do (placing a sphere, turning the polarizer, moving a turntable or the
light by hand when no device is attached). Devices know nothing of sessions; the capture engine
(``acquire.engine``) drives them. ``app.rigs`` assembles a rig from command-line options.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable


@runtime_checkable
class Camera(Protocol):
    """Takes one RAW exposure and writes it, whole, to ``dest`` (temporary name, then rename)."""
    name: str

    def capture(self, dest: Path, *, exposure_s: float) -> Path: ...


@runtime_checkable
class Turntable(Protocol):
    """A rotation stage. Angles in degrees on the wire and here (it is the device's unit)."""
    name: str

    def home(self) -> None: ...

    def move_to(self, angle_deg: float) -> float:
        """Move, wait until done, verify and return the position reached (degrees)."""
        ...

    def position(self) -> float: ...


@runtime_checkable
class LightController(Protocol):
    """On/off and intensity (0..1) of the collimated light, with read-back."""
    name: str

    def set_output(self, *, on: bool, intensity: float = 1.0) -> tuple[bool, float]:
        """Set the light and return the (on, intensity) the device reports back."""
        ...


@runtime_checkable
class Operator(Protocol):
    """The person at the rig (or, in the simulator, a stand-in that updates the scene).

    ``request`` asks for a manual action and returns when it is done (e.g. the technician pressed
    Enter). ``action`` is a machine-readable tag (``place_sphere``, ``set_polarization``,
    ``turn_table``, ``move_light``, ``light``) and ``params`` its arguments (those of the plan's
    step, ``acquire.plan.Step``). It may raise :class:`StopRequested` to stop the run.
    """

    def request(self, action: str, text: str, **params) -> None: ...


class StopRequested(Exception):
    """Raised by an operator (the technician typed ``q`` at a prompt) to stop the run between steps."""


@dataclass
class Rig:
    """The devices of one run.

    ``light_arm`` is a :class:`Turntable` that moves the light: its position in degrees is the
    light angle (``acquire.plan``) minus ``light_arm_zero_deg`` (the light angle at which the arm
    reads 0 after homing).
    """
    camera: Camera
    operator: Operator
    turntable: Turntable | None = None
    light: LightController | None = None
    light_arm: Turntable | None = None
    light_arm_zero_deg: float = 0.0

    def close(self) -> None:
        """Close every device (each one even if another fails to close)."""
        errors = []
        for dev in (self.turntable, self.light, self.light_arm, self.camera):
            close = getattr(dev, "close", None)
            if close:
                try:
                    close()
                except Exception as exc:  # noqa: BLE001 - close the others first
                    errors.append(exc)
        if errors:
            raise errors[0]
