"""SerialLine over real pseudo-terminals (acquire.devsim) and pyserial's loop:// URL."""
from __future__ import annotations

import time

import pytest
import serial

from acquire.devsim import FakeGrbl, FakeLightController
from core.errors import UserError
from acquire.serialline import GarbledReply, LinkLost, ReplyTimeout, SerialLine, open_serial_line


def wait_for(condition, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.002)


@pytest.fixture
def fake():
    dev = FakeLightController()
    with dev:
        yield dev


@pytest.fixture
def line(fake):
    with open_serial_line(fake.port, device="light controller", timeout_s=0.2, retries=2) as ln:
        yield ln


def test_missing_port_is_a_one_line_user_error():
    with pytest.raises(UserError) as info:
        open_serial_line("/dev/ttyUSB-cdrf-missing", device="turntable")
    message = info.value.message()
    assert message == "turntable on /dev/ttyUSB-cdrf-missing: cannot open the port: no such port; " \
                      "check the cable and the port name"
    assert "\n" not in message


def test_unknown_url_scheme_is_a_user_error():
    with pytest.raises(UserError, match=r"^turntable on nosuch://x: cannot open the port \(invalid URL"):
        open_serial_line("nosuch://x", device="turntable")


def test_opens_pyserial_urls():
    with open_serial_line("loop://", device="echo", timeout_s=0.2) as ln:
        assert ln.where == "echo on loop://"
        assert ln.query("PING 1") == "PING 1"  # loop:// echoes the line back


def test_injected_port_and_exact_bytes(fake):
    port = serial.serial_for_url(fake.port, baudrate=115200, timeout=0.2)
    with SerialLine(port, device="light controller", timeout_s=0.2) as ln:
        assert ln.where == f"light controller on {fake.port}"
        assert ln.query("*IDN?") == "CDRF,LIGHTCTL,0001,1.0"
    assert bytes(fake.received) == b"*IDN?\n"
    assert not port.is_open


def test_realtime_command_is_sent_without_line_end():
    grbl = FakeGrbl()
    with grbl, open_serial_line(grbl.port, device="turntable", timeout_s=0.2) as ln:
        report = ln.query("?", line_end=False, until=lambda s: s.startswith("<"))
    assert report == ["<Alarm|MPos:0.000,0.000,0.000,0.000|FS:0,0>"]
    assert bytes(grbl.received) == b"?"


def test_stale_input_is_discarded_before_a_command(fake):
    port = serial.serial_for_url(fake.port, baudrate=115200, timeout=0.2)
    with SerialLine(port, device="light controller", timeout_s=0.2) as ln:
        fake.send_unsolicited("STALE LINE")
        wait_for(lambda: port.in_waiting > 0)
        assert ln.query("OUT?") == "0"


def test_timeout_names_device_port_and_command(fake, line):
    fake.delay_s = 0.5
    start = time.monotonic()
    with pytest.raises(ReplyTimeout) as info:
        line.query("OUT?", retries=0)
    assert time.monotonic() - start < 0.45
    assert info.value.message().splitlines()[0] == f"light controller on {fake.port}: no reply to 'OUT?' within 0.2 s"
    assert info.value.__suppress_context__  # no pyserial traceback chained


def test_slow_reply_within_timeout_is_fine(fake, line):
    fake.delay_s = 0.05
    assert line.query("OUT?") == "0"


def test_dropped_reply_is_retried(fake, line):
    fake.drop_next(1, match="OUT?")
    assert line.query("OUT?") == "0"
    assert fake.commands == ["OUT?", "OUT?"]
    assert fake.dropped == ["OUT?"]


def test_dropped_replies_fail_after_a_bounded_number_of_tries(fake, line):
    fake.drop_next(100)
    with pytest.raises(ReplyTimeout, match=r"no reply to 'INT\?' within 0.2 s \(3 tries\)"):
        line.query("INT?")
    assert fake.commands == ["INT?"] * 3


def test_line_noise_is_detected(fake, line):
    fake.garble_next(1, mode="noise")
    with pytest.raises(GarbledReply, match=r"garbled reply to 'OUT\?'.*not ASCII text") as info:
        line.query("OUT?", retries=0)
    assert info.value.where == f"light controller on {fake.port}"


def test_line_noise_is_retried(fake, line):
    fake.garble_next(1, mode="noise")
    assert line.query("OUT?") == "0"
    assert fake.commands == ["OUT?", "OUT?"]


def test_a_reply_the_parser_rejects_is_garbled(fake, line):
    def parse(reply: str) -> float:
        if len(reply) != 5:
            raise ValueError("expected 5 characters")
        return float(reply)

    fake.garble_next(5, match="INT?", mode="truncate")
    with pytest.raises(GarbledReply, match=r"garbled reply to 'INT\?': '0\.' \(expected 5 characters\) \(3 tries\)"):
        line.query("INT?", parse=parse)


def test_user_errors_from_the_parser_are_not_retried(fake, line):
    def parse(reply: str) -> None:
        raise UserError(line.where, f"refused: {reply}")

    with pytest.raises(UserError, match="refused: ERR unknown command"):
        line.query("BOGUS", parse=parse)
    assert fake.commands == ["BOGUS"]


def test_disconnect_is_a_user_error_not_a_pyserial_traceback(fake, line):
    assert line.query("OUT?") == "0"
    fake.disconnect_after = 0
    with pytest.raises(LinkLost) as info:
        line.query("INT?")
    assert info.value.message().splitlines()[0].startswith(
        f"light controller on {fake.port}: connection lost during 'INT?'")
    assert info.value.__suppress_context__
    assert fake.commands == ["OUT?", "INT?"]  # not retried
    with pytest.raises(LinkLost, match="connection lost during 'OUT\\?'"):
        line.query("OUT?")


def test_closed_line_refuses_politely(line):
    line.close()
    line.close()
    assert line.closed
    with pytest.raises(LinkLost, match="the port is closed"):
        line.query("OUT?")
