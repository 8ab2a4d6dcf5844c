"""One contract per device type, run against the simulated device and the serial driver on a pty.

Each fixture yields ``(device, faults)``: the device under test and the object whose fault
attributes (``stop_short_deg``, ``clamp_intensity``, ``disconnect_after``) make it misbehave: the
simulated device itself, or the fake controller at the other end of the pseudo-terminal.
"""
from __future__ import annotations

import math

import pytest

from acquire.devsim import FakeGrbl, FakeLightController
from core.errors import UserError
from acquire.lightctl import SerialLightController
from acquire.rig import LightController, Turntable
from acquire.simdevices import SimLightController, SimTurntable
from acquire.turntable import GrblTurntable


@pytest.fixture(params=["sim", "serial"])
def turntable(request):
    if request.param == "sim":
        sim = SimTurntable()
        yield sim, sim
        return
    fake = FakeGrbl()
    with fake, GrblTurntable.open(fake.port, timeout_s=0.2, poll_s=0.005, idle_grace_s=0.05,
                                  move_timeout_s=2.0, home_timeout_s=1.0) as table:
        yield table, fake


@pytest.fixture(params=["sim", "serial"])
def light(request):
    if request.param == "sim":
        sim = SimLightController()
        yield sim, sim
        return
    fake = FakeLightController()
    with fake, SerialLightController.open(fake.port, timeout_s=0.2) as controller:
        yield controller, fake


# -- Turntable -----------------------------------------------------------------------------------

def test_turntable_satisfies_the_protocol(turntable):
    table, _ = turntable
    assert isinstance(table, Turntable)
    assert isinstance(table.name, str) and table.name


def test_turntable_homes_to_zero(turntable):
    table, _ = turntable
    table.home()
    assert table.position() == pytest.approx(0.0, abs=0.05)


def test_turntable_moves_verifies_and_reports(turntable):
    table, _ = turntable
    table.home()
    for angle in (90.0, 359.5, -45.25, 0.0):
        reached = table.move_to(angle)
        assert reached == pytest.approx(angle, abs=0.05)
        assert table.position() == pytest.approx(reached, abs=1e-9)


def test_turntable_refuses_moves_before_homing(turntable):
    table, _ = turntable
    with pytest.raises(UserError, match="home the turntable first"):
        table.move_to(10.0)


@pytest.mark.parametrize("angle", [361.0, -360.001, math.nan])
def test_turntable_refuses_out_of_range_setpoints(turntable, angle):
    table, _ = turntable
    table.home()
    table.move_to(30.0)
    with pytest.raises(UserError, match=r"outside the range -360..360 deg; refused"):
        table.move_to(angle)
    assert table.position() == pytest.approx(30.0, abs=0.05)


def test_turntable_that_stops_short_is_caught(turntable):
    table, faults = turntable
    table.home()
    faults.stop_short_deg = 3.0
    with pytest.raises(UserError, match=r"stopped at 87.000 deg, 3.000 deg short of the setpoint 90.000 deg"):
        table.move_to(90.0)


def test_turntable_disconnect_is_a_user_error(turntable):
    table, faults = turntable
    table.home()
    faults.disconnect_after = 0
    with pytest.raises(UserError, match="connection lost during"):
        table.move_to(10.0)
    with pytest.raises(UserError, match="connection lost during"):
        table.position()


# -- LightController -------------------------------------------------------------------------------

def test_light_satisfies_the_protocol(light):
    controller, _ = light
    assert isinstance(controller, LightController)
    assert isinstance(controller.name, str) and controller.name


def test_light_sets_and_reads_back(light):
    controller, _ = light
    assert controller.set_output(on=True, intensity=0.5) == (True, 0.5)
    assert controller.set_output(on=True) == (True, 1.0)
    assert controller.set_output(on=False, intensity=0.0) == (False, 0.0)


def test_light_has_a_step_of_one_thousandth(light):
    controller, _ = light
    on, intensity = controller.set_output(on=True, intensity=0.3337)
    assert on and intensity == pytest.approx(0.334, abs=1e-12)


@pytest.mark.parametrize("intensity", [1.001, -0.5, math.nan, math.inf])
def test_light_refuses_out_of_range_intensity(light, intensity):
    controller, _ = light
    controller.set_output(on=True, intensity=0.25)
    with pytest.raises(UserError, match=r"outside 0..1; refused"):
        controller.set_output(on=True, intensity=intensity)
    assert controller.set_output(on=True, intensity=0.25) == (True, 0.25)


def test_light_read_back_mismatch_is_caught(light):
    controller, faults = light
    faults.clamp_intensity = 0.6
    assert controller.set_output(on=True, intensity=0.6) == (True, 0.6)
    with pytest.raises(UserError, match=r"reads back on at 0.600 after being set on at 0.900"):
        controller.set_output(on=True, intensity=0.9)


def test_light_disconnect_is_a_user_error(light):
    controller, faults = light
    faults.disconnect_after = 0
    with pytest.raises(UserError, match="connection lost during"):
        controller.set_output(on=True, intensity=0.5)
