"""SerialLightController against FakeLightController on a real pseudo-terminal."""
from __future__ import annotations

import math

import pytest

from acquire.devsim import FakeGrbl, FakeLightController
from core.errors import UserError
from acquire.lightctl import SerialLightController
from acquire.rig import LightController
from acquire.serialline import GarbledReply, LinkLost, ReplyTimeout


def connect(port: str, **options) -> SerialLightController:
    return SerialLightController.open(port, timeout_s=0.2, **options)


@pytest.fixture
def fake():
    dev = FakeLightController()
    with dev:
        yield dev


@pytest.fixture
def light(fake):
    with connect(fake.port) as lc:
        yield lc


def test_identifies_on_connect(fake, light):
    assert isinstance(light, LightController)
    assert light.identity == "CDRF,LIGHTCTL,0001,1.0"
    assert light.name == f"light controller on {fake.port}"
    assert bytes(fake.received) == b"*IDN?\n"


def test_switch_on_speaks_exact_bytes(fake, light):
    fake.received.clear()
    assert light.set_output(on=True, intensity=0.5) == (True, 0.5)
    assert bytes(fake.received) == b"INT 0.500\nOUT 1\nOUT?\nINT?\n"  # intensity first: no flash at the old level


def test_switch_off_turns_the_output_off_first(fake, light):
    light.set_output(on=True, intensity=0.25)
    fake.received.clear()
    assert light.set_output(on=False) == (False, 1.0)
    assert bytes(fake.received) == b"OUT 0\nINT 1.000\nOUT?\nINT?\n"
    assert not fake.on


def test_intensity_is_rounded_to_the_protocol_step(light):
    assert light.set_output(on=True, intensity=0.12345) == (True, 0.123)


def test_another_device_is_refused_in_one_line():
    with FakeLightController(identity="ACME,PSU-3000,42,2.1") as port:
        with pytest.raises(UserError) as info:
            connect(port)
    assert info.value.message() == (f"light controller on {port}: identifies as 'ACME,PSU-3000,42,2.1', "
                                     f"expected '<maker>,LIGHTCTL,<serial>,<version>'; is this the right port?")


def test_grbl_on_the_light_port_is_refused_in_one_line():
    with FakeGrbl() as port:
        with pytest.raises(UserError) as info:
            connect(port)
    assert "\n" not in info.value.message()
    assert info.value.message().startswith(f"light controller on {port}: identifies as '<Alarm|MPos:")


def test_missing_port_is_refused_in_one_line():
    with pytest.raises(UserError) as info:
        connect("/dev/ttyUSB-cdrf-missing")
    assert info.value.message() == ("light controller on /dev/ttyUSB-cdrf-missing: cannot open the port: "
                                    "no such port; check the cable and the port name")


@pytest.mark.parametrize("intensity", [1.5, -0.01, math.nan])
def test_out_of_range_intensity_is_refused_not_clamped(fake, light, intensity):
    n = len(fake.commands)
    with pytest.raises(UserError, match=r"intensity .* is outside 0..1; refused"):
        light.set_output(on=True, intensity=intensity)
    assert fake.commands[n:] == []


def test_read_back_mismatch_is_caught(fake, light):
    fake.clamp_intensity = 0.5
    with pytest.raises(UserError) as info:
        light.set_output(on=True, intensity=0.8)
    assert info.value.what == "reads back on at 0.500 after being set on at 0.800"


def test_device_refusal_is_reported_not_retried(fake):
    class Overheated(FakeLightController):
        def respond(self, command, now):
            if command == "OUT 1":
                return [(0.0, "ERR overtemperature")]
            return super().respond(command, now)

    dev = Overheated()
    with dev, connect(dev.port) as light:
        with pytest.raises(UserError, match=r"refused 'OUT 1': ERR overtemperature"):
            light.set_output(on=True, intensity=0.3)
    assert dev.commands.count("OUT 1") == 1


def test_timeout_names_device_port_and_command(fake, light):
    fake.delay_s = 1.0  # later than all three tries
    with pytest.raises(ReplyTimeout) as info:
        light.set_output(on=True, intensity=1.0)
    assert info.value.what == "no reply to 'INT 1.000' within 0.2 s (3 tries)"
    assert info.value.where == f"light controller on {fake.port}"


def test_dropped_reply_is_retried(fake, light):
    fake.drop_next(1, match="INT?")
    assert light.set_output(on=True, intensity=0.7) == (True, 0.7)
    assert fake.dropped == ["INT?"]


def test_garbled_value_is_detected(fake, light):
    fake.garble_next(3, match="INT?", mode="truncate")
    with pytest.raises(GarbledReply, match=r"garbled reply to 'INT\?': '0\.' "
                                           r"\(expected an intensity 0.000..1.000, three decimals\) \(3 tries\)"):
        light.set_output(on=False, intensity=0.0)


def test_garbled_value_is_retried(fake, light):
    fake.garble_next(1, match="OUT?", mode="noise")
    assert light.set_output(on=True, intensity=0.2) == (True, 0.2)


def test_disconnect_is_a_clear_user_error(fake, light):
    fake.disconnect_after = 1  # accepts the intensity, then the cable is pulled
    with pytest.raises(LinkLost) as info:
        light.set_output(on=True, intensity=0.4)
    assert info.value.message().splitlines()[0].startswith(
        f"light controller on {fake.port}: connection lost during 'OUT 1'")
    assert info.value.__suppress_context__
