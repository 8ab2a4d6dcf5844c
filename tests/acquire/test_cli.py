"""``acquire plan | run | status``: what a person types and reads, exit statuses, one-line errors."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.acquire_cli import main
from acquire.devsim import FakeGrbl, FakeLightController
from acquire.journal import read_journal

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--radii", "15", "10", "--exposures", "0.1", "--darks", "1"]


def plan(tmp_path, *extra) -> Path:
    folder = tmp_path / "s"
    assert main(["plan", str(folder), *SMALL, *extra]) == 0
    return folder


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_help_is_instant_it_imports_nothing_heavy():
    code = ("import sys\nfrom app.acquire_cli import main\n"
            "for argv in (['--help'], ['plan', '--help'], ['run', '--help'], ['status', '--help']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "print('heavy:', sorted(m for m in ('numpy', 'rawpy', 'serial', 'tifffile', 'scipy', 'cv2', 'colour')"
            " if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.strip().splitlines()[-1] == "heavy: []"
    assert "--rig {sim,serial,manual}" in res.stdout and "hotfolder:DIR" in res.stdout


def test_plan_run_status_on_the_simulated_rig(tmp_path, capsys):
    folder = plan(tmp_path)
    assert "2 spheres, 3 shots planned" in capsys.readouterr().out
    assert main(["run", str(folder), "--rig", "sim", "--width", "160"]) == 0
    out, err = capsys.readouterr()                  # progress on stderr, the result on stdout
    assert "s: 3 shots planned, 0 recorded, 3 to take; rig: --rig sim --camera sim" in err
    assert "[  1/3] shot    raw/r15_cross_100ms.dng" in err and out == "complete: 3 of 3 shots recorded\n"
    assert main(["status", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "s: 3 of 3 shots recorded, 0 to take" in out and "r15 1/1  r10 1/1  darks 1/1" in out
    assert main(["run", str(folder)]) == 0
    assert "all 3 shots are recorded; nothing to do" in capsys.readouterr().out


def test_status_says_what_is_left_and_shows_the_journals_warnings(tmp_path, capsys):
    folder = plan(tmp_path)
    assert main(["run", str(folder), "--rig", "sim", "--width", "160"]) == 0
    journal = folder / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    journal.write_text(lines[0] + lines[1][:25])                  # power cut while appending the 2nd record
    (folder / "raw" / "dark_100ms_00.dng").unlink()
    capsys.readouterr()
    assert main(["status", str(folder)]) == 0
    out, err = capsys.readouterr()                  # warnings on stderr
    assert "s: 1 of 3 shots recorded, 2 to take" in out
    assert "  to take: raw/r10_cross_100ms.dng\n  to take: raw/dark_100ms_00.dng" in out
    assert "warning: " in err and "journal.jsonl: line 2 is incomplete (interrupted write); ignored" in err
    assert ("warning: raw/r10_cross_100ms.dng: on disk but not in the journal; the next 'acquire run' checks it "
            "and adopts it") in err and "warning" not in out
    assert main(["status", str(folder), "--json"]) == 0
    out, err = capsys.readouterr()
    status = json.loads(out)
    assert status["recorded"] == 1 and status["total"] == 3 and status["complete"] is False
    assert status["to_take"] == ["raw/r10_cross_100ms.dng", "raw/dark_100ms_00.dng"]
    assert status["groups"]["r15"] == {"recorded": 1, "planned": 1}
    assert any("line 2 is incomplete" in w for w in status["warnings"])
    assert main(["run", str(folder), "--rig", "sim", "--width", "160"]) == 0
    err = capsys.readouterr().err
    assert "[  2/3] adopted raw/r10_cross_100ms.dng" in err and "[  3/3] shot    raw/dark_100ms_00.dng" in err


def test_a_port_that_does_not_exist_is_one_line_and_exit_1(tmp_path, capsys):
    folder = plan(tmp_path)
    assert main(["run", str(folder), "--rig", "serial", "--camera", "sim", "--turntable", "/dev/ttyNOPE7"]) == 1
    assert one_line(capsys.readouterr().err) == ("turntable on /dev/ttyNOPE7: cannot open the port: no such port; "
                                                 "check the cable and the port name")
    assert not (folder / "journal.jsonl").exists() and not (folder / "rig.json").exists()


@pytest.mark.parametrize("option, fake, expected", [
    ("--turntable", FakeLightController, "turntable on {port}: does not identify as Grbl 1.1: reply to '$I' was "
                                         "'ERR unknown command'; is this the right port?"),
    ("--turntable", lambda: FakeGrbl(identity="0.9j.20160316"),
     "turntable on {port}: identifies as Grbl 0.9j.20160316, expected Grbl 1.1"),
    ("--light", lambda: FakeLightController(identity="ACME,PSU3000,17,2.1"),
     "light controller on {port}: identifies as 'ACME,PSU3000,17,2.1', expected '<maker>,LIGHTCTL,<serial>,"
     "<version>'; is this the right port?"),
    ("--light-arm", FakeLightController, "light arm on {port}: does not identify as Grbl 1.1: reply to '$I' was "
                                         "'ERR unknown command'; is this the right port?"),
])
def test_a_device_that_identifies_as_something_else_is_one_line_and_exit_1(tmp_path, capsys, option, fake, expected):
    folder = plan(tmp_path)
    with fake() as port:
        assert main(["run", str(folder), "--rig", "sim", option, port]) == 1
    assert one_line(capsys.readouterr().err) == expected.format(port=port)
    assert not (folder / "journal.jsonl").exists()


@pytest.mark.parametrize("argv, expected", [
    (["--rig", "serial", "--camera", "sim"], "--rig serial: no device given"),
    (["--rig", "manual"], "--camera: required with --rig manual"),
    (["--rig", "sim", "--camera", "gphoto2"], "--camera: unknown camera 'gphoto2'; expected sim or hotfolder:DIR"),
    (["--rig", "sim", "--turntable", "/dev/ttyA", "--light", "/dev/ttyA"],
     "--light: /dev/ttyA is also given to --turntable; each device has its own port"),
    (["--rig", "manual", "--camera", "hotfolder:/no/such/folder"], "hot folder /no/such/folder: not an existing folder"),
    (["--rig", "sim", "--camera", "hotfolder:."], "--rig sim: simulates the camera too; got --camera hotfolder:."),
    (["--rig", "manual", "--camera", "hotfolder:.", "--width", "160"],
     "--width: applies to the simulated camera only (--camera sim)"),
])
def test_rig_option_mistakes_are_user_errors(tmp_path, capsys, argv, expected):
    folder = plan(tmp_path)
    assert main(["run", str(folder), *argv]) == 1
    assert capsys.readouterr().err.splitlines()[0] == expected


def test_the_last_runs_rig_is_reused_and_its_ports_can_be_replaced(tmp_path, capsys):
    folder = plan(tmp_path, "--turntable", "0", "90")
    light = FakeLightController()
    light_respond = light.respond

    def pull_at_the_darks(command, now):                 # the light's cable is pulled before the dark frame
        if command == "OUT 0":
            light.disconnect_after = 0
        return light_respond(command, now)
    light.respond = pull_at_the_darks
    with FakeGrbl() as table, light:
        assert main(["run", str(folder), "--rig", "sim", "--turntable", table, "--light", light.port,
                     "--width", "160"]) == 1
    saved = json.loads((folder / "rig.json").read_text())
    assert saved["rig"] == "sim" and saved["turntable"] == table and saved["light"] == light.port
    assert saved["width_px"] is None                      # the simulator keeps its own settings (simulation.json)

    saved.update(turntable="/dev/ttyGONE0")               # the USB adapter came back under another name
    (folder / "rig.json").write_text(json.dumps(saved))
    capsys.readouterr()
    assert main(["run", str(folder)]) == 1
    out, err = capsys.readouterr()
    note, error = err.strip().splitlines()          # the progress line, then the one-line error
    assert f"rig as in the last run ({folder / 'rig.json'}): --rig sim --camera sim --turntable /dev/ttyGONE0" in note
    assert one_line(error).startswith("turntable on /dev/ttyGONE0: cannot open the port: no such port")

    with FakeGrbl() as table, FakeLightController() as light:
        assert main(["run", str(folder), "--turntable", table, "--light", light]) == 0
    assert "complete: 5 of 5 shots recorded" in capsys.readouterr().out
    assert json.loads((folder / "rig.json").read_text())["turntable"] == table
    assert len(read_journal(folder).records) == 5


def test_plan_refuses_to_replace_a_session_with_data(tmp_path, capsys):
    folder = plan(tmp_path)
    assert main(["plan", str(folder), *SMALL]) == 1
    assert "session.toml: already exists" in capsys.readouterr().err
    assert main(["run", str(folder), "--rig", "sim", "--width", "160"]) == 0
    assert main(["plan", str(folder), *SMALL, "--force"]) == 1
    assert "shots are already recorded; a plan with data is kept" in capsys.readouterr().err
