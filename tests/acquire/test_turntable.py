"""GrblTurntable against FakeGrbl on a real pseudo-terminal: the GRBL subset, byte for byte, and its failures."""
from __future__ import annotations

import math
import threading
import time

import pytest

from acquire.devsim import FakeGrbl, FakeLightController
from core.errors import UserError
from acquire.rig import Turntable
from acquire.serialline import GarbledReply, LinkLost, ReplyTimeout
from acquire.turntable import GrblTurntable

FAST = dict(timeout_s=0.2, poll_s=0.005, idle_grace_s=0.05, move_timeout_s=2.0, home_timeout_s=1.0)


def connect(port: str, **options) -> GrblTurntable:
    return GrblTurntable.open(port, **{**FAST, **options})


@pytest.fixture
def fake():
    dev = FakeGrbl()
    with dev:
        yield dev


@pytest.fixture
def table(fake):
    with connect(fake.port) as tt:
        yield tt


@pytest.fixture
def homed(table):
    table.home()
    return table


def test_identifies_on_connect(fake, table):
    assert isinstance(table, Turntable)
    assert table.identity == "1.1h.20190830"
    assert table.name == f"turntable on {fake.port}"
    assert bytes(fake.received) == b"$I\n"


def test_old_firmware_is_refused_in_one_line():
    with FakeGrbl(identity="0.9j.20160316") as port:
        with pytest.raises(UserError) as info:
            connect(port)
    assert info.value.message() == f"turntable on {port}: identifies as Grbl 0.9j.20160316, expected Grbl 1.1"


def test_another_device_on_the_port_is_refused_in_one_line_at_once():
    with FakeLightController() as port:
        start = time.monotonic()
        with pytest.raises(UserError) as info:
            connect(port, timeout_s=1.0)
    assert time.monotonic() - start < 0.5  # decided on the first reply, not after three 1 s timeouts
    assert info.value.message() == (f"turntable on {port}: does not identify as Grbl 1.1: reply to '$I' was "
                                     f"'ERR unknown command'; is this the right port?")


def test_missing_port_is_refused_in_one_line():
    with pytest.raises(UserError) as info:
        connect("/dev/ttyACM-cdrf-missing")
    assert "\n" not in info.value.message()
    assert info.value.message().startswith("turntable on /dev/ttyACM-cdrf-missing: cannot open the port")


def test_silent_device_times_out_naming_the_command(fake):
    fake.drop_next(100)
    with pytest.raises(ReplyTimeout, match=r"turntable on .*: no reply to '\$I' within 0.2 s \(3 tries\)"):
        connect(fake.port)


def test_home_and_move_speak_exact_bytes(fake, table):
    table.home()
    assert table.position() == 0.0
    fake.received.clear()
    assert table.move_to(90) == 90.0
    sent = bytes(fake.received)
    assert sent.startswith(b"?G90 G0 A90.000\n?")
    assert sent.replace(b"?", b"") == b"G90 G0 A90.000\n"  # '?' is real-time: never followed by a line end
    assert table.move_to(-45.25) == -45.25
    assert table.position() == -45.25


def test_move_before_homing_is_refused_with_a_hint(table):
    with pytest.raises(UserError, match=r"refused 'G90 G0 A10.000': error:9 \(G-code locked out") as info:
        table.move_to(10)
    assert info.value.hint == "home the turntable first"


@pytest.mark.parametrize("angle", [360.5, -400, math.nan, math.inf])
def test_out_of_range_setpoint_is_refused_not_clamped(fake, homed, angle):
    n = len(fake.commands)
    with pytest.raises(UserError, match=r"setpoint .* deg is outside the range -360..360 deg; refused"):
        homed.move_to(angle)
    assert fake.commands[n:] == []  # nothing was sent
    assert homed.position() == 0.0


def test_custom_range(fake):
    with connect(fake.port, min_deg=0, max_deg=180) as tt:
        tt.home()
        assert tt.move_to(180) == 180.0
        with pytest.raises(UserError, match="outside the range 0..180 deg"):
            tt.move_to(-1)


def test_stage_that_stops_short_is_caught(fake, homed):
    fake.stop_short_deg = 1.5
    with pytest.raises(UserError) as info:
        homed.move_to(90)
    assert info.value.what == ("stopped at 88.500 deg, 1.500 deg short of the setpoint 90.000 deg "
                               "(tolerance 0.05 deg)")


def test_small_error_within_tolerance_is_accepted(fake, homed):
    fake.stop_short_deg = 0.02
    assert homed.move_to(30) == pytest.approx(29.98)


def test_move_that_never_finishes_times_out(fake, homed):
    fake.speed_deg_s = 10.0
    homed.move_timeout_s = 0.2
    with pytest.raises(UserError, match=r"still Run 0.2 s after 'G90 G0 A90.000' \(at \d+\.\d+ deg, setpoint 90.000"):
        homed.move_to(90)


def test_dropped_status_reply_is_retried(fake, homed):
    fake.drop_next(1, match="?")
    assert homed.move_to(90) == 90.0
    assert fake.dropped == ["?"]


def test_dropped_ok_resends_the_absolute_move(fake, homed):
    fake.drop_next(1, match="G90")
    assert homed.move_to(120) == 120.0
    assert fake.commands.count("G90 G0 A120.000") == 2


def test_truncated_status_report_is_detected(fake, homed):
    fake.garble_next(5, match="?", mode="truncate")
    with pytest.raises(GarbledReply, match=r"garbled reply to '\?': '<Idle\|MPos:0.000,0.00' \(not a status report"):
        homed.position()


def test_garbled_status_report_is_retried(fake, homed):
    fake.garble_next(1, match="?", mode="noise")
    assert homed.move_to(15) == 15.0


def test_disconnect_mid_move_is_a_clear_user_error(fake, homed):
    fake.disconnect_after = 2  # answers the position query and the move, then the cable is pulled
    with pytest.raises(LinkLost) as info:
        homed.move_to(90)
    assert info.value.message().splitlines()[0].startswith(f"turntable on {fake.port}: connection lost during '?'")
    assert info.value.__suppress_context__
    assert fake.commands[-2:] == ["G90 G0 A90.000", "?"]


def test_alarm_while_moving_is_an_error(fake, homed):
    fake.speed_deg_s = 100.0  # 0.9 s for the move

    def trip():
        deadline = time.monotonic() + 2
        while fake.commands.count("?") < 5 and time.monotonic() < deadline:
            time.sleep(0.002)
        fake.trigger_alarm(1)

    thread = threading.Thread(target=trip)
    thread.start()
    try:
        with pytest.raises(UserError, match="alarm") as info:
            homed.move_to(90)
    finally:
        thread.join()
    assert "home the turntable" in info.value.hint


def test_work_offset_is_subtracted(fake):
    fake.work_offset_deg = 12.5
    with connect(fake.port) as tt:
        tt.home()
        assert tt.position() == 0.0
        assert tt.move_to(45) == 45.0
        assert fake.commands[-1] == "?"


def test_close_is_idempotent(table):
    table.close()
    table.close()
    with pytest.raises(LinkLost, match="the port is closed"):
        table.position()
