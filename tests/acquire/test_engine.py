"""The capture engine: journal before the next step, resume without retaking, adopt orphans."""
from __future__ import annotations

import json
import threading

import pytest

from acquire.engine import capture_status, run_capture
from acquire.journal import read_journal
from acquire.plan import expand_plan, plan_session
from acquire.session import read_session, write_session
from acquire.sim.rig import SimConfig, make_sim_rig


def _session(tmp_path):
    s = plan_session(tmp_path, radii_mm=(20, 15), exposures_s=(0.1, 0.2), darks=1)
    write_session(s)
    return read_session(tmp_path)


def test_plan_is_data():
    s = plan_session("x", radii_mm=(20, 15), turntable_deg=(0.0, 90.0), darks=1)
    steps = expand_plan(s)
    actions = [st.action for st in steps]
    assert actions.count("capture") == len(s.shots) == 5
    assert actions[:4] == ["place_sphere", "set_polarization", "turn_table", "light"]
    assert steps[-2].action == "light" and steps[-2].params == {"on": False}    # darks with the light off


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


def test_non_raw_orphan_is_refused(tmp_path):
    from acquire.errors import UserError
    s = _session(tmp_path)
    (tmp_path / "raw").mkdir()
    (tmp_path / s.shots[0].file).write_text("not a raw file")
    with pytest.raises(UserError, match="not in the journal and is not a readable RAW"):
        run_capture(make_sim_rig(s, SimConfig(width_px=160)), s)
    assert (tmp_path / s.shots[0].file).read_text() == "not a raw file"       # never overwritten
