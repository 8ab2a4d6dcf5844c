"""The capture engine: journal before the next step, resume without retaking, adopt orphans, end with a status.

The last test is issue 6's "done when": a 96-shot simulated session driven through the serial fake
devices is interrupted (Ctrl-C, a pulled cable), resumed, and calibrates to the same LUT as an
uninterrupted one, bit for bit.
"""
from __future__ import annotations

import functools
import json
import os
import signal
import threading

import numpy as np
import pytest

from acquire.engine import capture_status, run_capture, session_progress
from acquire.journal import read_journal
from acquire.plan import expand_plan, plan_session
from acquire.rig import Rig
from acquire.session import read_session, write_session
from acquire.sim.dng import write_dng
from acquire.sim.rig import SimConfig, make_sim_rig
from acquire.simdevices import SimLightController, SimTurntable


def _session(tmp_path, **plan):
    kw = dict(radii_mm=(20, 15), exposures_s=(0.1, 0.2), darks=1)
    kw.update(plan)
    s = plan_session(tmp_path, **kw)
    write_session(s)
    return read_session(tmp_path)


def test_plan_is_data():
    s = plan_session("x", radii_mm=(20, 15), turntable_deg=(0.0, 90.0), darks=1)
    steps = expand_plan(s)
    actions = [st.action for st in steps]
    assert actions.count("capture") == len(s.shots) == 5
    assert actions[:5] == ["home_turntable", "place_sphere", "set_polarization", "turn_table", "light"]
    assert steps[-2].action == "light" and steps[-2].params == {"on": False}    # darks with the light off
    assert "move_light" not in actions and "home_light_arm" not in actions       # no sweep, no light moves
    assert "home_turntable" not in [st.action for st in expand_plan(plan_session("x", radii_mm=(20,)))]


class StopAfter:
    def __init__(self, n):
        self.n, self.event = n, threading.Event()

    def __call__(self, ev):
        if ev.kind == "shot" and ev.done >= self.n:
            self.event.set()


def test_stop_and_resume_never_retakes(tmp_path):
    s = _session(tmp_path)
    rig = make_sim_rig(s, SimConfig(width_px=160, seed=3))
    stopper = StopAfter(2)
    res = run_capture(rig, s, progress=stopper, stop=stopper.event)
    assert res.status == "stopped" and res.shots_done == 2
    done, missing = capture_status(s)
    assert len(done) == 2 and len(missing) == 3
    first = {f: (tmp_path / f).stat().st_mtime_ns for f in done}
    res = run_capture(make_sim_rig(s, SimConfig(width_px=160, seed=3)), s)
    assert res.status == "complete" and res.shots_done == 5
    assert {f: (tmp_path / f).stat().st_mtime_ns for f in done} == first      # untouched
    recs = read_journal(tmp_path).records
    assert [r["file"] for r in recs] == [sh.file for sh in s.shots]


def test_orphan_file_is_adopted_and_torn_journal_line_ignored(tmp_path):
    s = _session(tmp_path)
    run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    lines = (tmp_path / "journal.jsonl").read_text().splitlines(keepends=True)
    # the run died after renaming the 4th file in but before journaling it, mid-way through the line
    (tmp_path / "journal.jsonl").write_text("".join(lines[:3]) + lines[3][:20])
    st = read_journal(tmp_path)
    assert len(st.records) == 3 and "incomplete" in st.warnings[0]
    res = run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert res.status == "complete"
    assert any("adopted" in w for w in res.warnings)
    recs = [json.loads(x) for x in (tmp_path / "journal.jsonl").read_text().splitlines()]
    assert len(recs) == 5 and recs[3]["status"] == "adopted"


def test_an_unterminated_last_line_is_never_a_record_even_if_it_parses(tmp_path):
    s = _session(tmp_path)
    run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    text = (tmp_path / "journal.jsonl").read_text()
    (tmp_path / "journal.jsonl").write_text(text[:-1])            # the last newline never reached the disk
    st = read_journal(tmp_path)
    assert len(st.records) == 4 and "line 5 is incomplete" in st.warnings[0]
    assert len(session_progress(s).missing) == 1                   # status and run agree


def test_a_corrupt_line_inside_the_journal_is_an_error_naming_it(tmp_path):
    from core.errors import UserError
    s = _session(tmp_path)
    run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    lines = (tmp_path / "journal.jsonl").read_text().splitlines(keepends=True)
    lines[1] = "{not json\n"
    (tmp_path / "journal.jsonl").write_text("".join(lines))
    with pytest.raises(UserError, match=r"journal.jsonl: line 2: not a journal record"):
        read_journal(tmp_path)
    res = run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert res.status == "failed" and "line 2" in res.reason


def test_retake_after_crash_is_identical(tmp_path):
    """Per-shot seeds: a shot retaken after a crash gives the same file as an uninterrupted run."""
    a, b = tmp_path / "a", tmp_path / "b"
    for f in (a, b):
        s = plan_session(f, radii_mm=(15,), darks=0)
        write_session(s)
    sa, sb = read_session(a), read_session(b)
    run_capture(make_sim_rig(sa, SimConfig(width_px=160)), sa)
    run_capture(make_sim_rig(sb, SimConfig(width_px=160)), sb)
    fa = (a / sa.shots[0].file).read_bytes()
    assert fa == (b / sb.shots[0].file).read_bytes()


def test_non_raw_orphan_is_refused_and_never_overwritten(tmp_path):
    s = _session(tmp_path)
    (tmp_path / "raw").mkdir()
    (tmp_path / s.shots[0].file).write_text("not a raw file")
    res = run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert res.status == "failed" and res.shots_done == 0
    assert "exists but is not in the journal and is not a readable RAW" in res.reason
    assert (tmp_path / s.shots[0].file).read_text() == "not a raw file"       # never overwritten
    assert not (tmp_path / "journal.jsonl").exists()


class Recorder:
    """An operator (and a log of device calls) that records every action in order."""

    def __init__(self, log):
        self.log = log

    def request(self, action, text, **params):
        self.log.append((action, text))


class LoggedTurntable(SimTurntable):
    def __init__(self, log, **kw):
        super().__init__(**kw)
        self.log = log

    def home(self):
        self.log.append(("home", self.name))
        super().home()

    def move_to(self, angle_deg):
        self.log.append(("move_to", angle_deg))
        return super().move_to(angle_deg)


class LoggedCamera:
    def __init__(self, inner, log):
        self.inner, self.log, self.name = inner, log, inner.name

    def capture(self, dest, *, exposure_s):
        self.log.append(("capture", dest.name))
        return self.inner.capture(dest, exposure_s=exposure_s)


def test_devices_are_homed_and_the_state_is_replayed_before_the_first_new_shot(tmp_path):
    s = _session(tmp_path, radii_mm=(20, 15), exposures_s=(0.1,), turntable_deg=(0.0, 90.0), darks=1)
    sim = make_sim_rig(s, SimConfig(width_px=160))

    def rig(log, stop_after=None):
        return Rig(camera=LoggedCamera(sim.camera, log), operator=Recorder(log),
                   turntable=LoggedTurntable(log, requires_home=True), light=SimLightController())

    log = []
    stopper = StopAfter(3)
    assert run_capture(rig(log), s, progress=stopper, stop=stopper.event).status == "stopped"
    assert log[0] == ("home", "simulated turntable")                 # a GRBL stage refuses moves before homing
    log = []
    res = run_capture(rig(log), s)
    assert res.status == "complete"
    # the 4th shot is r15 at 90 deg: home, place r15, polarizer, turn to 90, then the capture
    assert [a for a, *_ in log[:5]] == ["home", "place_sphere", "set_polarization", "move_to", "capture"]
    assert log[1][1] == "place sphere r15 (15 mm) on the turntable" and log[3] == ("move_to", 90.0)
    assert log[4] == ("capture", "r15_cross_tt090p0_100ms.dng")


def test_journal_records_what_was_asked_and_what_was_reached(tmp_path):
    s = _session(tmp_path, radii_mm=(15,), exposures_s=(0.1,), turntable_deg=(45.0,), darks=1)
    sim = make_sim_rig(s, SimConfig(width_px=160))
    rig = Rig(camera=sim.camera, operator=sim.operator, turntable=SimTurntable(), light=SimLightController())
    assert run_capture(rig, s).status == "complete"
    light, dark = read_journal(tmp_path).records
    assert light["turntable_deg"] == 45.0 and light["turntable_deg_reached"] == 45.0
    assert light["light_direction"] == [-1.0, 0.0, 0.0] and light["light_angle_deg"] == 90.0
    assert light["exposure_s"] == 0.1 and light["exposure_s_raw"] == pytest.approx(0.1, rel=1e-6)
    assert light["status"] == "shot" and len(light["sha256"]) == 64 and "warnings" not in light
    assert dark["light_direction"] is None and "turntable_deg_reached" not in dark


class WrongExposureCamera:
    """A camera left at 1/60 s whatever the plan asks (a hot-folder technician's slip)."""
    name = "hot-folder camera (test)"

    def capture(self, dest, *, exposure_s):
        return write_dng(dest, np.full((120, 160), 900, np.uint16), black_level=512, white_level=16383,
                         exposure_s=1 / 60)


def test_a_raw_exposure_other_than_the_plans_is_recorded_and_warned(tmp_path):
    s = _session(tmp_path, radii_mm=(15,), exposures_s=(0.25,), darks=0)
    events = []
    res = run_capture(Rig(camera=WrongExposureCamera(), operator=Recorder([])), s, progress=events.append)
    assert res.status == "complete"
    (rec,) = read_journal(tmp_path).records
    assert rec["exposure_s"] == 0.25 and rec["exposure_s_raw"] == pytest.approx(1 / 60, rel=1e-6)
    assert "the RAW says the exposure was 0.0166667 s, the plan 0.25 s" in rec["warnings"][0]
    assert any(e.kind == "warning" and "0.0166667 s" in e.detail for e in events)
    assert any("0.0166667 s" in w for w in session_progress(s).warnings)     # and acquire status shows it


def test_simulated_and_real_images_are_never_mixed_in_one_session(tmp_path):
    s = _session(tmp_path, radii_mm=(15,), exposures_s=(0.25, 0.5), darks=0)
    stopper = StopAfter(1)
    run_capture(Rig(camera=WrongExposureCamera(), operator=Recorder([])), s, progress=stopper, stop=stopper.event)
    res = run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert res.status == "failed" and res.shots_done == 1
    assert "taken with a real camera; this run uses simulated camera" in res.reason


def test_a_recorded_file_that_went_missing_is_reported_not_retaken(tmp_path):
    s = _session(tmp_path, radii_mm=(15,), exposures_s=(0.25,), darks=0)
    run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    (tmp_path / s.shots[0].file).unlink()
    assert "recorded but missing on disk" in session_progress(s).warnings[0]
    assert run_capture(make_sim_rig(s, SimConfig(width_px=160)), s).status == "complete"
    assert not (tmp_path / s.shots[0].file).exists()


def test_two_runs_on_one_session_are_refused(tmp_path):
    from acquire.engine import session_lock
    s = _session(tmp_path, radii_mm=(15,), exposures_s=(0.25,), darks=0)
    with session_lock(tmp_path):                                   # as another process's run would hold it
        res = run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert res.status == "failed" and res.reason.startswith(f"{tmp_path}: another 'acquire run' is using this session")
    assert not (tmp_path / "raw").exists()
    assert run_capture(make_sim_rig(s, SimConfig(width_px=160)), s).status == "complete"


# --------------------------------------------------------------------------- done when (issue 6)

@pytest.fixture
def cached_physics(monkeypatch):
    """The simulator tabulates each sphere's exitance (about 1 s for r50) in every new rig; the
    tabulation is a pure function of (radius, medium), so tests that build many rigs share it."""
    import acquire.sim.rig as simrig

    cached = functools.lru_cache(maxsize=None)(simrig.exitance_profile)
    monkeypatch.setattr(simrig, "exitance_profile",
                        lambda r, m, **kw: tuple(np.copy(a) for a in cached(r, m, **kw)))


def _lut(folder):
    from calibrate.pipeline import calibrate_session
    from app.calibrate_job import build_products
    built = build_products(calibrate_session(folder)).built
    return built.lut.values, built.sigma


class Interrupting:
    """A fake device whose n-th command of a kind presses Ctrl-C (SIGINT to this process) or pulls the cable."""

    def __init__(self, fake, *, match, n, how):
        self.fake, self.match, self.left, self.how = fake, match, n, how
        respond = fake.respond

        def wrapped(command, now):
            if command.startswith(self.match) and self.left > 0:
                self.left -= 1
                if self.left == 0:
                    if self.how == "ctrl-c":
                        os.kill(os.getpid(), signal.SIGINT)
                    else:
                        fake.disconnect_after = 0        # the next command finds the cable gone
            return respond(command, now)
        fake.respond = wrapped


def test_96_shot_session_interrupted_twice_resumes_and_calibrates_to_the_same_lut(tmp_path, cached_physics, capsys):
    from app.acquire_cli import main
    from acquire.devsim import FakeGrbl, FakeLightController

    plan = ["--radii", "50", "45", "40", "35", "30", "25", "20", "15", "--turntable", "0", "120", "240",
            "--exposures", "0.1", "0.25", "--polarizations", "cross", "parallel", "--darks", "0"]
    ref, run = tmp_path / "uninterrupted", tmp_path / "interrupted"
    for folder in (ref, run):
        assert main(["plan", str(folder), *plan]) == 0
    assert len(read_session(ref).shots) == 96

    def acquire_run(folder, table, light):
        return main(["run", str(folder), "--rig", "sim", "--width", "240", "--seed", "7",
                     "--turntable", table, "--light", light])

    with FakeGrbl() as table, FakeLightController() as light:
        assert acquire_run(ref, table, light) == 0

    # 1. Ctrl-C while the turntable makes its 5th move: the run stops after that step, exit 130
    fake_table, fake_light = FakeGrbl(), FakeLightController()
    Interrupting(fake_table, match="G90", n=5, how="ctrl-c")
    with fake_table as table, fake_light as light:
        assert acquire_run(run, table, light) == 130
    stopped = len(read_journal(run).records)
    assert 8 <= stopped <= 20                                          # 4 table angles done (4 per angle)
    capsys.readouterr()
    assert main(["status", str(run)]) == 0
    assert f"{stopped} of 96 shots recorded, {96 - stopped} to take" in capsys.readouterr().out

    # 2. resumed; the turntable's cable is pulled at its 12th move: exit 1, every completed shot kept
    fake_table = FakeGrbl()
    Interrupting(fake_table, match="G90", n=12, how="cable")
    with fake_table as table, FakeLightController() as light:
        assert acquire_run(run, table, light) == 1
    err = capsys.readouterr().err
    assert f"failed: turntable on {table}: connection lost during" in err
    cut = len(read_journal(run).records)
    assert stopped < cut < 96

    # 3. plugged in again (a new port name), resumed to the end
    with FakeGrbl() as table, FakeLightController() as light:
        assert acquire_run(run, table, light) == 0
    recs = read_journal(run).records
    assert [r["file"] for r in recs] == [s.file for s in read_session(run).shots]   # each shot once, in order
    for shot in read_session(ref).shots:                               # the simulator seeds each shot by its name
        assert (ref / shot.file).read_bytes() == (run / shot.file).read_bytes(), shot.file

    lut_ref, sigma_ref = _lut(ref)
    lut_run, sigma_run = _lut(run)
    assert np.array_equal(lut_ref, lut_run) and np.array_equal(sigma_ref, sigma_run)
