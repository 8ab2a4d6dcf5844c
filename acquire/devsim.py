"""Fake devices on real pseudo-terminals, for testing the serial drivers end to end.

Each fake opens a pseudo-terminal pair (``os.openpty``; the pair is put in raw mode with
``tty.setraw``) and runs a device model in a thread on the controller side. The driver opens the
other side by its name (``/dev/pts/N``) through pyserial, exactly as it opens a USB adapter, so the
real serial code runs. Use a fake as a context manager; it yields the port name and stops its
thread and closes every descriptor on exit::

    fake = FakeGrbl()
    with fake as port:
        table = GrblTurntable.open(port, timeout_s=0.5)
        fake.drop_next(1, match="?")      # lose the next status report
        ...

Knobs (attributes and methods, settable while running, thread-safe):

- ``delay_s``: every reply is sent this long after its command (a slow device);
- :meth:`~PtyDevice.drop_next`: send no reply to the next ``n`` (matching) commands;
- :meth:`~PtyDevice.garble_next`: corrupt the reply to the next ``n`` (matching) commands, either
  with line noise (high bit set on every other byte, from the first) or by truncating it;
- ``disconnect_after``: answer this many more commands, then drop the line on the next one
  (the controller side closes, as when a USB cable is pulled);
- ``identity``: what the device says it is (GRBL version, ``*IDN?`` string).

``commands`` is the log of commands received, in order; ``received`` the raw bytes.
"""
from __future__ import annotations

import heapq
import math
import os
import re
import select
import threading
import time
import tty
from dataclasses import dataclass

__all__ = ["PtyDevice", "FakeGrbl", "FakeLightController"]


@dataclass
class _Fault:
    remaining: int
    match: str | None
    mode: str = ""

    def applies(self, command: str) -> bool:
        return self.remaining > 0 and (self.match is None or command.startswith(self.match))


def _garble(data: bytes, mode: str) -> bytes:
    if mode == "truncate":
        return data[: max(1, len(data) // 2)]
    return bytes(b if i % 2 else b | 0x80 for i, b in enumerate(data))


class PtyDevice:
    """A device model served on a pseudo-terminal by a thread. Subclasses implement :meth:`respond`.

    Parameters
    ----------
    delay_s : float
        Delay of every reply, seconds.
    disconnect_after : int or None
        Answer this many commands, then drop the line on the next one.
    """

    #: Bytes handled at once, outside lines (GRBL's real-time ``?``).
    realtime = b""
    #: What the device ends its reply lines with.
    line_end = b"\n"

    def __init__(self, *, delay_s: float = 0.0, disconnect_after: int | None = None):
        self.delay_s = float(delay_s)
        self.disconnect_after = disconnect_after
        self.commands: list[str] = []
        self.dropped: list[str] = []
        self.received = bytearray()
        self.port: str | None = None
        self.connected = False
        self._lock = threading.RLock()
        self._faults: dict[str, list[_Fault]] = {"drop": [], "garble": []}
        self._pending: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._inbuf = bytearray()
        self._master: int | None = None
        self._slave: int | None = None
        self._wake: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pseudo-terminal, start the thread and return the port name."""
        if self._thread is not None:
            raise RuntimeError("already started")
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # no echo, no CR/LF translation, from the first byte on
            os.set_blocking(master, False)
            wake = os.pipe()
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        # The fake keeps its own handle on the device side open, so that the controller side
        # never sees a hang-up when the driver closes and reopens the port.
        self._master, self._slave, self._wake = master, slave, wake
        self.port = os.ttyname(slave)
        self.connected = True
        with self._lock:
            self.on_start()
            self._send_due()  # a boot banner is waiting in the port before anyone opens it
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__} on {self.port}", daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        """Stop the thread and close every descriptor (idempotent)."""
        if self._thread is not None:
            self._stop.set()
            self._poke()
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():  # pragma: no cover - a bug in a model
                raise RuntimeError(f"{self._thread.name} did not stop")
            self._thread = None
        with self._lock:
            for fd in (self._master, self._slave, *(self._wake or ())):
                if fd is not None:
                    os.close(fd)
            self._master = self._slave = self._wake = None
            self.connected = False

    def __enter__(self) -> str:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- knobs ------------------------------------------------------------------------------------
    def drop_next(self, n: int = 1, *, match: str | None = None) -> None:
        """Send no reply to the next ``n`` commands (starting with ``match``, if given)."""
        with self._lock:
            self._faults["drop"].append(_Fault(n, match))

    def garble_next(self, n: int = 1, *, match: str | None = None, mode: str = "noise") -> None:
        """Corrupt the reply to the next ``n`` commands: ``mode`` "noise" (non-ASCII bytes) or "truncate"."""
        if mode not in ("noise", "truncate"):
            raise ValueError(f"mode must be 'noise' or 'truncate', got {mode!r}")
        with self._lock:
            self._faults["garble"].append(_Fault(n, match, mode))

    def send_unsolicited(self, text: str) -> None:
        """Send a line the host did not ask for (a message, a banner)."""
        with self._lock:
            self._schedule(time.monotonic(), text.encode("ascii") + self.line_end)
        self._poke()

    # -- the model ---------------------------------------------------------------------------------
    def on_start(self) -> None:
        """Called once the port exists, before the thread starts (e.g. to queue a boot banner)."""

    def respond(self, command: str, now: float) -> list[tuple[float, str]]:
        """Return the reply lines to ``command`` as ``(delay_s, text)``; called with the lock held."""
        raise NotImplementedError

    # -- internals ---------------------------------------------------------------------------------
    def _poke(self) -> None:
        if self._wake is not None:
            try:
                os.write(self._wake[1], b"!")
            except (BlockingIOError, OSError):
                pass

    def _schedule(self, due: float, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._pending, (due, self._seq, data))

    def _run(self) -> None:
        assert self._wake is not None
        wake_r = self._wake[0]
        while not self._stop.is_set():
            with self._lock:
                due = self._pending[0][0] if self._pending else None
                fds = [wake_r] + ([self._master] if self._master is not None else [])
            timeout = None if due is None else max(0.0, due - time.monotonic())
            ready, _, _ = select.select(fds, [], [], timeout)
            if self._stop.is_set():
                return
            if wake_r in ready:
                os.read(wake_r, 4096)
            with self._lock:
                if self._master is not None and self._master in ready:
                    try:
                        data = os.read(self._master, 4096)
                    except BlockingIOError:
                        data = b""
                    self._feed(data)
                self._send_due()

    def _feed(self, data: bytes) -> None:
        self.received += data
        for byte in data:
            if self.realtime and byte in self.realtime:
                self._command(chr(byte))
            elif byte == 0x0A:
                line = self._inbuf.decode("ascii", "replace").rstrip("\r")
                self._inbuf.clear()
                if line.strip():
                    self._command(line)
            else:
                self._inbuf.append(byte)
            if self._master is None:  # disconnected while handling a command
                return

    def _command(self, command: str) -> None:
        now = time.monotonic()
        self.commands.append(command)
        if self.disconnect_after is not None:
            if self.disconnect_after <= 0:
                self._disconnect()
                return
            self.disconnect_after -= 1
        drop = self._take("drop", command)
        garble = self._take("garble", command)
        replies = self.respond(command, now)
        if drop is not None:
            self.dropped.append(command)
            return
        for delay, text in replies:
            data = text.encode("ascii") + self.line_end
            if garble is not None:
                data = _garble(data[: -len(self.line_end)], garble.mode) + self.line_end
            self._schedule(now + self.delay_s + delay, data)

    def _take(self, kind: str, command: str) -> _Fault | None:
        faults = self._faults[kind]
        for fault in faults:
            if fault.applies(command):
                fault.remaining -= 1
                if fault.remaining <= 0:
                    faults.remove(fault)
                return fault
        return None

    def _send_due(self) -> None:
        now = time.monotonic()
        while self._pending and self._pending[0][0] <= now:
            _, _, data = heapq.heappop(self._pending)
            if self._master is None:
                continue
            try:
                os.write(self._master, data)
            except BlockingIOError:  # the host is not reading: lose it, as a UART overrun would
                pass

    def _disconnect(self) -> None:
        if self._master is not None:
            os.close(self._master)
            self._master = None
        self._pending.clear()
        self.connected = False


class FakeGrbl(PtyDevice):
    """A GRBL 1.1 controller with a rotary A axis (the subset documented in :mod:`acquire.turntable`).

    Parameters
    ----------
    identity : str
        The version string in the banner and in ``[VER:...]``, e.g. ``"0.9j.20160316"`` to play an
        old firmware.
    speed_deg_s : float
        Rapid rate of the A axis.
    home_s : float
        Duration of the homing cycle.
    requires_home : bool
        Start in alarm, locked until ``$H`` (GRBL with homing enabled).
    stop_short_deg : float
        Fault: every move ends this far short of its setpoint.
    travel_deg : (float, float)
        Machine travel; setpoints outside get ``error:15``.
    work_offset_deg : float
        A work offset (G92/G54) on A: reports give ``MPos`` = work position + offset, and ``WCO``.
    **knobs
        ``delay_s``, ``disconnect_after``: see :class:`PtyDevice`.
    """

    realtime = b"?"
    line_end = b"\r\n"
    _WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")

    def __init__(self, *, identity: str = "1.1h.20190830", speed_deg_s: float = 3600.0, home_s: float = 0.02,
                 requires_home: bool = True, stop_short_deg: float = 0.0,
                 travel_deg: tuple[float, float] = (-720.0, 720.0), work_offset_deg: float = 0.0, **knobs):
        super().__init__(**knobs)
        self.identity = identity
        self.speed_deg_s = float(speed_deg_s)
        self.home_s = float(home_s)
        self.stop_short_deg = float(stop_short_deg)
        self.travel_deg = travel_deg
        self.work_offset_deg = float(work_offset_deg)
        self.alarm = requires_home
        self.homing = False
        self._from_deg = 0.0
        self._to_deg = 0.0
        self._t0 = 0.0
        self._t1 = 0.0

    def on_start(self) -> None:
        version = re.sub(r"\.\d{8}.*$", "", self.identity)  # "1.1h.20190830" -> "1.1h"
        self.send_unsolicited(f"Grbl {version} ['$' for help]")

    def trigger_alarm(self, code: int = 1) -> None:
        """Fault: a limit switch trips: motion stops where it is, state ``Alarm``, ``ALARM:<code>`` sent."""
        with self._lock:
            now = time.monotonic()
            self._from_deg = self._to_deg = self._a_at(now)
            self._t0 = self._t1 = now
            self.alarm = True
        self.send_unsolicited(f"ALARM:{code}")

    def _a_at(self, now: float) -> float:
        if now >= self._t1:
            return self._to_deg
        frac = (now - self._t0) / (self._t1 - self._t0)
        return self._from_deg + frac * (self._to_deg - self._from_deg)

    def _start_motion(self, target: float, now: float, duration_s: float | None = None) -> None:
        start = self._a_at(now)
        self._from_deg, self._to_deg, self._t0 = start, target, now
        self._t1 = now + (abs(target - start) / self.speed_deg_s if duration_s is None else duration_s)

    def _state(self, now: float) -> str:
        if self.homing:
            if now < self._t1:
                return "Home"
            self.homing = False
            self.alarm = False
        if self.alarm:
            return "Alarm"
        return "Run" if now < self._t1 else "Idle"

    def respond(self, command: str, now: float) -> list[tuple[float, str]]:
        if command == "?":
            state = self._state(now)
            mpos = self._a_at(now) + self.work_offset_deg
            wco = f"|WCO:0.000,0.000,0.000,{self.work_offset_deg:.3f}" if self.work_offset_deg else ""
            return [(0.0, f"<{state}|MPos:0.000,0.000,0.000,{mpos:.3f}|FS:0,0{wco}>")]
        text = command.strip().upper().replace(" ", "")
        busy = self._state(now) in ("Run", "Home")
        if text == "$I":
            return [(0.0, f"[VER:{self.identity}:]"), (0.0, "[OPT:V,15,128]"), (0.0, "ok")]
        if text == "$H":
            if busy:
                return [(0.0, "error:8")]
            self.homing = True
            self._start_motion(0.0, now, self.home_s)
            return [(self.home_s, "ok")]
        if text == "$X":
            self.alarm = False
            return [(0.0, "[MSG:Caution: Unlocked]"), (0.0, "ok")]
        if text.startswith("$"):
            return [(0.0, "error:3")]
        words = self._WORD.findall(text)
        if not words or "".join(k + v for k, v in words) != text:
            return [(0.0, "error:1")]
        if self._state(now) == "Alarm":
            return [(0.0, "error:9")]
        target = None
        for key, value in words:
            if key == "G" and float(value) in (0.0, 90.0):
                continue
            if key == "A":
                target = float(value)
                continue
            return [(0.0, "error:20")]
        if target is None:
            return [(0.0, "ok")]
        if not self.travel_deg[0] <= target <= self.travel_deg[1]:
            return [(0.0, "error:15")]
        start = self._a_at(now)
        travel = target - start
        if abs(travel) > self.stop_short_deg:
            target -= math.copysign(self.stop_short_deg, travel)
        else:
            target = start
        self._start_motion(target, now)
        return [(0.0, "ok")]


class FakeLightController(PtyDevice):
    """A light controller speaking the protocol documented in :mod:`acquire.lightctl`.

    Parameters
    ----------
    identity : str
        The ``*IDN?`` reply.
    clamp_intensity : float or None
        Fault: the lamp cannot go above this; ``INT?`` reports what it reached.
    **knobs
        ``delay_s``, ``disconnect_after``: see :class:`PtyDevice`.
    """

    def __init__(self, *, identity: str = "CDRF,LIGHTCTL,0001,1.0", clamp_intensity: float | None = None, **knobs):
        super().__init__(**knobs)
        self.identity = identity
        self.clamp_intensity = clamp_intensity
        self.on = False
        self.intensity = 0.0

    def respond(self, command: str, now: float) -> list[tuple[float, str]]:
        head, _, arg = command.strip().upper().partition(" ")
        arg = arg.strip()
        if head == "*IDN?" and not arg:
            reply = self.identity
        elif head == "OUT?" and not arg:
            reply = "1" if self.on else "0"
        elif head == "INT?" and not arg:
            reached = self.intensity if self.clamp_intensity is None else min(self.intensity, self.clamp_intensity)
            reply = f"{reached:.3f}"
        elif head == "OUT":
            if arg in ("0", "1"):
                self.on = arg == "1"
                reply = "OK"
            else:
                reply = "ERR bad value"
        elif head == "INT":
            try:
                value = float(arg)
            except ValueError:
                value = math.nan
            if 0.0 <= value <= 1.0:
                self.intensity = round(value, 3)
                reply = "OK"
            else:
                reply = "ERR out of range"
        else:
            reply = "ERR unknown command"
        return [(0.0, reply)]
