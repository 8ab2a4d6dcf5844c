"""Rigs from options (sim, serial, manual; sim or hot-folder camera) and the technician at a real terminal."""
from __future__ import annotations

import io
import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.acquire_cli import main
from acquire.devsim import FakeGrbl, FakeLightController
from acquire.engine import run_capture
from core.errors import UserError
from acquire.journal import read_journal
from acquire.manual import TerminalOperator
from acquire.plan import plan_session
from acquire.rig import LightController, Rig, StopRequested, Turntable
from app.rigs import RigOptions, build_rig, check_rig_options, parse_camera
from acquire.session import read_session, write_session

ROOT = Path(__file__).resolve().parents[2]


def _session(folder, **kw):
    args = dict(radii_mm=(15,), exposures_s=(0.1,), darks=1)
    args.update(kw)
    write_session(plan_session(folder, **args))
    return read_session(folder)


def test_camera_names():
    assert parse_camera("sim") == ("sim", None)
    assert parse_camera("hotfolder:/srv/tether") == ("hotfolder", Path("/srv/tether"))
    with pytest.raises(UserError, match=r"unknown camera 'hotfolder'.*\n  hint: give the folder"):
        parse_camera("hotfolder")
    with pytest.raises(UserError, match=r"unknown camera 'simm'.*\n  hint: did you mean 'sim'\?"):
        parse_camera("simm")


def test_the_sim_rig_defaults_to_the_sim_camera_and_the_others_need_one():
    assert check_rig_options(RigOptions()).camera == "sim"
    for rig in ("serial", "manual"):
        with pytest.raises(UserError, match=rf"--camera: required with --rig {rig}"):
            check_rig_options(RigOptions(rig=rig, turntable="/dev/x" if rig == "serial" else None))


def test_the_simulated_scene_follows_the_real_light_controller_and_turntable(tmp_path):
    """Sim camera + serial fakes: a dark frame is dark because the light controller switched the light off."""
    import rawpy
    s = _session(tmp_path, turntable_deg=(30.0,))
    with FakeGrbl() as table, FakeLightController() as light:
        rig = build_rig(s, RigOptions(rig="sim", turntable=table, light=light, width_px=160))
        try:
            assert isinstance(rig.turntable, Turntable) and isinstance(rig.light, LightController)
            assert rig.turntable.name == f"turntable on {table}" and rig.light.identity.startswith("CDRF,LIGHTCTL")
            assert run_capture(rig, s).status == "complete"
            assert rig.camera.world.state["angle_deg"] == pytest.approx(30.0)
            assert rig.camera.world.state["on"] is False
        finally:
            rig.close()
    means = []
    for shot in s.shots:
        with rawpy.imread(str(s.shot_path(shot))) as raw:
            means.append(float(np.mean(raw.raw_image_visible)) - float(np.mean(raw.black_level_per_channel)))
    lit, dark = means
    assert dark < 0.1 * lit            # dark current only (the mirrored light is off), not the lit sphere


def test_a_device_that_fails_to_open_closes_those_already_open(tmp_path, monkeypatch):
    from acquire.turntable import GrblTurntable
    closed = []
    real_close = GrblTurntable.close
    monkeypatch.setattr(GrblTurntable, "close", lambda self: (closed.append(self.name), real_close(self)))
    s = _session(tmp_path)
    with FakeGrbl() as table, FakeGrbl() as not_a_light:
        with pytest.raises(UserError) as info:
            build_rig(s, RigOptions(rig="sim", turntable=table, light=not_a_light))
    msg = info.value.message()        # GRBL takes the '?' of '*IDN?' for a status request and answers one
    assert msg.startswith(f"light controller on {not_a_light}: identifies as '<Alarm|MPos:") and "\n" not in msg
    assert msg.endswith("expected '<maker>,LIGHTCTL,<serial>,<version>'; is this the right port?")
    assert closed == [f"turntable on {table}"]


# --------------------------------------------------------------------------- the terminal operator

def test_terminal_operator_waits_for_enter_and_stops_on_q():
    out = io.StringIO()
    op = TerminalOperator(io.StringIO("\nwhat?\n\nq\n"), out, prefix=lambda: "[  3/10] ")
    op.request("turn_table", "turn the sphere to 90 deg", angle_deg=90.0)
    assert out.getvalue() == "[  3/10] turn the sphere to 90 deg, press Enter (q to stop): "
    op.request("light", "switch the light on", on=True)
    assert "(press Enter when it is done, or type q to stop)" in out.getvalue()
    with pytest.raises(StopRequested):
        op.request("light", "switch the light off", on=False)
    assert op.log == [("turn_table", "turn the sphere to 90 deg"), ("light", "switch the light on")]


@pytest.mark.parametrize("stdin", ["closed", "none", "eof"])
def test_terminal_operator_with_no_one_at_the_terminal_fails_in_one_line(monkeypatch, stdin):
    stream = {"closed": io.StringIO(), "none": None, "eof": io.StringIO("")}[stdin]
    if stdin == "closed":
        stream.close()
    monkeypatch.setattr(sys, "stdin", stream)
    with pytest.raises(UserError) as info:
        TerminalOperator(output=io.StringIO()).request("place_sphere", "place sphere r50 (50 mm) on the turntable")
    first, hint = info.value.message().split("\n")
    assert first.startswith("manual rig: no one to confirm 'place sphere r50 (50 mm) on the turntable': ")
    assert hint.startswith("  hint: run 'acquire run' in a terminal")


def test_manual_rig_with_no_stdin_fails_cleanly(tmp_path):
    folder = tmp_path / "s"
    _session(folder)
    res = subprocess.run([sys.executable, "-m", "app.acquire_cli", "run", str(folder), "--rig", "manual",
                          "--camera", "sim", "--width", "160"], cwd=ROOT, stdin=subprocess.DEVNULL,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert ("failed: manual rig: no one to confirm 'place sphere r15 (15 mm) on the turntable': standard input "
            "is closed (end of file)") in res.stderr
    assert "Traceback" not in res.stderr and not (folder / "journal.jsonl").exists()


class Terminal:
    """A child process on a real pseudo-terminal (its stdin, stdout and stderr), driven like a person would."""

    def __init__(self, argv):
        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdin=slave, stdout=slave, stderr=slave)
        os.close(slave)
        self.text = ""

    def expect(self, pattern: str, timeout: float = 60.0) -> str:
        """Read until ``pattern`` appears after what was already consumed; return the text up to it."""
        deadline = time.monotonic() + timeout
        while pattern not in self.text:
            left = deadline - time.monotonic()
            assert left > 0, f"timed out waiting for {pattern!r}; got {self.text!r}"
            ready, _, _ = select.select([self.master], [], [], left)
            if ready:
                try:
                    chunk = os.read(self.master, 4096).decode(errors="replace")
                except OSError:        # the child exited: EIO on Linux
                    chunk = ""
                if not chunk:
                    assert pattern in self.text, f"child ended before {pattern!r}; got {self.text!r}"
                self.text += chunk
        before, _, self.text = self.text.partition(pattern)
        return before

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def finish(self, timeout: float = 60.0) -> tuple[int, str]:
        rest = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.master], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(self.master, 4096)
                except OSError:
                    break
                if not chunk:
                    break
                rest.append(chunk.decode(errors="replace"))
            elif self.proc.poll() is not None:
                break
        rc = self.proc.wait(timeout=max(deadline - time.monotonic(), 1))
        os.close(self.master)
        return rc, self.text + "".join(rest)


def test_manual_rig_on_a_real_terminal_prompts_each_step_and_ctrl_c_at_a_prompt_stops(tmp_path):
    folder = tmp_path / "s"
    s = _session(folder, turntable_deg=(0.0, 90.0), darks=0)
    argv = [sys.executable, "-m", "app.acquire_cli", "run", str(folder), "--rig", "manual", "--camera", "sim",
            "--width", "160"]
    term = Terminal(argv)
    term.expect("place sphere r15 (15 mm) on the turntable, press Enter (q to stop): ")
    term.type(b"\r")                                            # Enter on a terminal sends CR; the tty makes it NL
    term.expect("set the lens polarizer to cross, press Enter")
    term.type(b"\r")
    term.expect("turn the sphere to 0 deg, press Enter")
    term.type(b"\r")
    term.expect("switch the light on, press Enter")
    term.type(b"\r")
    term.expect("shot    raw/r15_cross_tt000p0_100ms.dng")
    term.expect("turn the sphere to 90 deg, press Enter")
    term.proc.send_signal(signal.SIGINT)                        # Ctrl-C while the technician is prompted
    rc, rest = term.finish()
    assert rc == 130, rest
    assert "stopped: stopped by the user at a prompt; 1 of 2 shots recorded" in rest
    assert [r["file"] for r in read_journal(folder).records] == [s.shots[0].file]

    term = Terminal(argv)                                       # resumed: the state is set up again
    for prompt in ("place sphere r15", "set the lens polarizer to cross", "turn the sphere to 90 deg",
                   "switch the light on"):
        term.expect(prompt)
        term.expect("press Enter (q to stop): ")
        term.type(b"\r")
    rc, rest = term.finish()
    assert rc == 0 and "complete: 2 of 2 shots recorded" in rest
    assert len(read_journal(folder).records) == 2


def _dng(path: Path, level: int) -> None:
    from acquire.sim.dng import write_dng
    write_dng(path, np.full((120, 160), level, np.uint16), black_level=512, white_level=16383, exposure_s=0.1)


def test_manual_rig_with_a_hot_folder_camera_takes_each_photo_the_tethering_software_saves(tmp_path):
    folder, hot = tmp_path / "s", tmp_path / "hot"
    hot.mkdir()
    _session(folder, exposures_s=(0.1, 0.2), darks=0)
    proc = subprocess.Popen([sys.executable, "-m", "app.acquire_cli", "run", str(folder), "--rig", "manual",
                             "--camera", f"hotfolder:{hot}", "--camera-settle", "0.05", "--camera-timeout", "30"],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with proc:
        proc.stdin.write("\n" * 3)
        proc.stdin.flush()
        photos = 0
        for line in proc.stdout:
            if "take the photo now" in line:
                photos += 1
                assert f"take the photo now ({'0.1' if photos == 1 else '0.2'} s); waiting for it in {hot}" in line
                _dng(hot / f"IMG_{photos:04d}.DNG", 1000 * photos)
            if photos == 2:
                break
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "complete: 2 of 2 shots recorded" in out
    recs = read_journal(folder).records
    assert [r["camera"] for r in recs] == [f"hot-folder camera ({hot})"] * 2
    assert [r["exposure_s_raw"] for r in recs] == pytest.approx([0.1, 0.1])
    assert "warnings" in recs[1] and "the RAW says the exposure was 0.1 s, the plan 0.2 s" in recs[1]["warnings"][0]
    assert "the RAW says the exposure was 0.1 s" in err                     # shown at once, on stderr
    assert not list(hot.iterdir())                                          # moved into the session


def test_rig_close_closes_every_device_even_if_one_fails():
    calls = []

    class Dev:
        def __init__(self, name, fail=False):
            self.name, self.fail = name, fail

        def close(self):
            calls.append(self.name)
            if self.fail:
                raise OSError("gone")

    rig = Rig(camera=Dev("camera"), operator=None, turntable=Dev("table", fail=True), light=Dev("light"),
              light_arm=Dev("arm"))
    with pytest.raises(OSError, match="gone"):
        rig.close()
    assert calls == ["table", "light", "arm", "camera"]


def test_cli_manual_rig_refuses_ports_and_serial_needs_one(tmp_path, capsys):
    folder = tmp_path / "s"
    _session(folder)
    assert main(["run", str(folder), "--rig", "manual", "--camera", "sim", "--turntable", "/dev/ttyUSB0"]) == 1
    assert "--rig manual: takes no devices, got --turntable" in capsys.readouterr().err
    assert main(["run", str(folder), "--rig", "serial", "--camera", "sim"]) == 1
    assert "--rig serial: no device given" in capsys.readouterr().err
