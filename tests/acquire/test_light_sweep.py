"""Light-angle sweeps (issue 8, capture): the angle convention, the plan, moving the light, the journal."""
from __future__ import annotations

import doctest
import io
import math

import numpy as np
import pytest

import acquire.plan
from app.acquire_cli import main
from acquire.devsim import FakeGrbl
from acquire.engine import run_capture
from acquire.journal import read_journal
from acquire.plan import expand_plan, light_angle_from_direction, light_direction_from_angle, plan_session
from app.rigs import RigOptions, build_rig
from acquire.session import read_session, session_to_toml, write_session

ANGLES = ["30", "60", "90", "120", "150"]


def test_the_convention_is_documented_and_doctested():
    assert doctest.testmod(acquire.plan).failed == 0
    assert "light_direction(a) = [-sin a, 0, -cos a]" in acquire.plan.__doc__


@pytest.mark.parametrize("angle, direction", [
    (0.0, (0.0, 0.0, -1.0)),                        # beside the camera: towards the camera is [0, 0, -1]
    (30.0, (-0.5, 0.0, -math.sqrt(3) / 2)),         # docs/FORMATS.md's example
    (90.0, (-1.0, 0.0, 0.0)),                       # the paper's rig, the default [light] direction
    (150.0, (-0.5, 0.0, math.sqrt(3) / 2)),         # behind the sphere, still on the camera's left
    (180.0, (0.0, 0.0, 1.0)),
    (-90.0, (1.0, 0.0, 0.0)),                       # negative: on the camera's right
])
def test_light_angle_convention(angle, direction):
    d = light_direction_from_angle(angle)
    assert d == pytest.approx(direction, abs=1e-11)
    assert math.hypot(*d) == pytest.approx(1.0, abs=1e-11)
    assert math.degrees(math.acos(-d[2])) == pytest.approx(abs(angle), abs=1e-6)   # angle to [0, 0, -1]
    assert light_angle_from_direction(d) == pytest.approx(angle, abs=1e-9)


def test_directions_out_of_the_x_z_plane_have_no_light_angle():
    assert light_angle_from_direction((-0.7, 0.1, -0.7)) is None
    assert light_angle_from_direction((0.0, 0.0, 0.0)) is None


def test_plan_with_light_angles_gives_each_shot_its_light_direction(tmp_path, capsys):
    folder = tmp_path / "sweep"
    assert main(["plan", str(folder), "--radii", "20", "15", "--exposures", "0.1", "0.2", "--polarizations",
                 "cross", "parallel", "--darks", "1", "--light-angles", *ANGLES]) == 0
    assert "2 spheres, 41 shots planned, 5 light angles (30 60 90 120 150 deg)" in capsys.readouterr().out
    s = read_session(folder)
    light = [sh for sh in s.shots if sh.kind == "light"]
    assert len(light) == 2 * 5 * 2 * 2 and len({sh.file for sh in s.shots}) == len(s.shots)
    assert s.light.direction == pytest.approx(light_direction_from_angle(30.0))       # [light]: the first angle
    for sh in light:
        angle = float(sh.file.split("_la")[1][:5].replace("p", "."))
        assert sh.light_direction == pytest.approx(light_direction_from_angle(angle), abs=1e-9)
    assert [sh.file for sh in light[:5]] == ["raw/r20_cross_la030p0_100ms.dng", "raw/r20_cross_la030p0_200ms.dng",
                                             "raw/r20_parallel_la030p0_100ms.dng", "raw/r20_parallel_la030p0_200ms.dng",
                                             "raw/r20_cross_la060p0_100ms.dng"]   # both polarizations per placement
    dark = s.shots[-1]
    assert dark.kind == "dark" and dark.light_direction is None
    assert 'light_direction = [-0.5, 0.0, -0.866025403784]' in (folder / "session.toml").read_text()


def test_expand_plan_moves_the_light_before_each_angles_shots():
    s = plan_session("x", radii_mm=(20,), turntable_deg=(0.0, 90.0), light_angles_deg=(30, 150), darks=1)
    steps = expand_plan(s)
    assert [st.action for st in steps[:2]] == ["home_turntable", "home_light_arm"]
    moves = [st for st in steps if st.action == "move_light"]
    assert [m.params["light_angle_deg"] for m in moves] == [30.0, 150.0, 30.0, 150.0]
    for i, st in enumerate(steps):
        if st.action == "capture" and st.shot.kind == "light":
            last = [m for m in steps[:i] if m.action == "move_light"][-1]
            assert last.params["light_direction"] == st.shot.light_direction
    assert not [st for st in expand_plan(plan_session("x", radii_mm=(20,))) if "light_arm" in st.action
                or st.action == "move_light"]


def test_plan_refuses_bad_light_angles(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "a"), "--light-angles", "30", "200"]) == 1
    assert capsys.readouterr().err.strip() == "acquire plan: light_angles_deg: 200 deg is outside -180..180 deg"
    assert main(["plan", str(tmp_path / "b"), "--light-angles", "30", "30"]) == 1
    assert "duplicate angle" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["plan", str(tmp_path / "c"), "--light-angles", "30", "--light-direction", "-1", "0", "0"])
    assert info.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def _sweep(tmp_path, angles=(30.0, 90.0, 150.0)):
    s = plan_session(tmp_path / "s", radii_mm=(15,), exposures_s=(0.1,), light_angles_deg=angles, darks=0)
    write_session(s)
    return read_session(tmp_path / "s")


class CheckingCamera:
    """Before each shot, asks the light arm where it is: the light must be where the shot says."""

    def __init__(self, rig, session):
        self.rig, self.inner, self.name = rig, rig.camera, rig.camera.name
        self.shots = {session.shot_path(s): s for s in session.shots}
        self.seen = []

    def capture(self, dest, *, exposure_s):
        shot = self.shots[dest]
        angle = light_angle_from_direction(shot.light_direction)
        position = self.rig.light_arm.position()
        self.seen.append((angle, position))
        assert position == pytest.approx(angle - self.rig.light_arm_zero_deg, abs=0.05)
        return self.inner.capture(dest, exposure_s=exposure_s)


def test_a_light_arm_on_a_second_grbl_axis_moves_the_light_before_each_shot(tmp_path):
    s = _sweep(tmp_path)
    with FakeGrbl() as arm:
        rig = build_rig(s, RigOptions(rig="sim", light_arm=arm, light_arm_zero_deg=90.0, width_px=160))
        rig.camera = camera = CheckingCamera(rig, s)
        try:
            res = run_capture(rig, s)
        finally:
            rig.close()
    assert res.status == "complete", res.reason
    assert camera.seen == [(30.0, pytest.approx(-60.0)), (90.0, pytest.approx(0.0)), (150.0, pytest.approx(60.0))]
    recs = read_journal(s.folder).records
    assert [r["light_angle_deg"] for r in recs] == [30.0, 90.0, 150.0]
    assert [r["light_angle_deg_reached"] for r in recs] == pytest.approx([30.0, 90.0, 150.0])
    for r, shot in zip(recs, s.shots):
        assert r["light_direction"] == pytest.approx(shot.light_direction)


def test_without_a_light_arm_the_technician_is_asked_to_move_the_light(tmp_path):
    s = _sweep(tmp_path, angles=(60.0, -45.0))
    out = io.StringIO()
    rig = build_rig(s, RigOptions(rig="manual", camera="sim", width_px=160), input=io.StringIO("\n" * 20),
                    output=out)
    res = run_capture(rig, s)
    assert res.status == "complete"
    prompts = [p for p in out.getvalue().split(": ") if p]
    texts = [p.split(", press Enter")[0] for p in prompts]
    assert texts == ["place sphere r15 (15 mm) on the turntable", "set the lens polarizer to cross",
                     "move the light to 60 deg from the camera axis (on the camera's left)", "switch the light on",
                     "move the light to 45 deg from the camera axis (on the camera's right)"]
    assert [r["light_angle_deg"] for r in read_journal(s.folder).records] == [60.0, -45.0]


def test_a_light_arm_refuses_a_direction_out_of_its_plane_before_anything_moves(tmp_path):
    s = _sweep(tmp_path)
    odd = s.shots[1].__class__(**{**s.shots[1].__dict__, "light_direction": (-0.7, 0.1, -0.707)})
    s = s.with_shots([s.shots[0], odd, s.shots[2]])
    write_session(s)
    s = read_session(s.folder)
    with FakeGrbl() as arm_port:
        rig = build_rig(s, RigOptions(rig="sim", light_arm=arm_port, width_px=160))
        try:
            res = run_capture(rig, s)
        finally:
            rig.close()
    assert res.status == "failed" and res.shots_done == 0
    assert "leaves the x-z plane; the light arm only moves in it" in res.reason
    assert not (s.folder / "journal.jsonl").exists()


def test_the_simulated_sphere_is_lit_from_where_the_shot_says(tmp_path):
    import rawpy
    s = _sweep(tmp_path)
    assert run_capture(build_rig(s, RigOptions(rig="sim", width_px=160)), s).status == "complete"
    means = []
    for shot in s.shots:
        with rawpy.imread(str(s.shot_path(shot))) as raw:
            means.append(float(np.mean(raw.raw_image_visible)))
    assert means[0] > means[1] > means[2]          # frontal light shows the most lit surface, back light the least


def test_a_sweep_session_round_trips(tmp_path):
    s = plan_session(tmp_path, radii_mm=(15,), light_angles_deg=(30, 150), turntable_deg=(0.0, 90.0), darks=1)
    write_session(s)
    r = read_session(tmp_path)
    assert [sh.file for sh in r.shots] == [sh.file for sh in s.shots]
    assert session_to_toml(r).count("light_direction") == 4
