"""session.toml: round trip, and every malformed input gives one clear error naming file and key."""
from __future__ import annotations

import pytest

from core.errors import UserError
from acquire.plan import plan_session
from acquire.session import read_session, session_to_toml, write_session

GOOD = """format = "cdrf-session/1"
[session]
name = "t"
[camera]
sensor_width_mm = 23.4
sensor_height_mm = 16.7
focal_length_mm = 34.0
[light]
direction = [-1.0, 0.0, 0.0]
[[spheres]]
id = "r50"
radius_mm = 50.0
[[shots]]
sphere = "r50"
file = "raw/a.dng"
"""


def write(tmp_path, text):
    (tmp_path / "session.toml").write_text(text)
    return tmp_path


def test_round_trip(tmp_path):
    s = plan_session(tmp_path, radii_mm=(50, 15), exposures_s=(0.1, 0.4), turntable_deg=(0.0, 90.0), darks=2,
                     polarizations=("cross", "parallel"))
    write_session(s)
    r = read_session(tmp_path)
    assert r.spheres == s.spheres
    assert r.shots == s.shots
    assert r.camera == s.camera
    assert r.light.direction == pytest.approx(s.light.direction)
    assert session_to_toml(r) == session_to_toml(s)
    assert len(r.shots) == 2 * 2 * 2 * 2 + 2


def test_minimal_defaults(tmp_path):
    s = read_session(write(tmp_path, GOOD))
    assert s.shots[0].kind == "light" and s.shots[0].polarization == "cross"
    assert s.lens_polarizer == "circular" and s.warnings == ()


@pytest.mark.parametrize("edit, key, expected", [
    (lambda t: t.replace('cdrf-session/1', 'cdrf-session/2'), "format", "unknown format version"),
    (lambda t: t.replace('format = "cdrf-session/1"\n', ''), "format", "missing"),
    (lambda t: t.replace('focal_length_mm = 34.0', 'focal_length_mm = "34"'), "camera.focal_length_mm", "finite number"),
    (lambda t: t.replace('focal_length_mm = 34.0', 'focal_length_mm = -3.0'), "camera.focal_length_mm", "positive"),
    (lambda t: t.replace('direction = [-1.0, 0.0, 0.0]', 'direction = [0.0, 0.0, 0.0]'), "light.direction", "zero vector"),
    (lambda t: t.replace('direction = [-1.0, 0.0, 0.0]', 'direction = [1.0, 0.0]'), "light.direction", "list of 3"),
    (lambda t: t.replace('radius_mm = 50.0', ''), "spheres[0].radius_mm", "missing"),
    (lambda t: t.replace('sphere = "r50"', 'sphere = "r55"'), "shots[0].sphere", "names no sphere"),
    (lambda t: t.replace('raw/a.dng', '../outside.dng'), "shots[0].file", "outside the session folder"),
    (lambda t: t.replace('raw/a.dng', '/etc/passwd'), "shots[0].file", "relative"),
    (lambda t: t + '[[shots]]\nsphere = "r50"\nfile = "b.dng"\nkind = "lite"\n', "shots[1].kind", "expected one of"),
])
def test_bad_keys(tmp_path, edit, key, expected):
    with pytest.raises(UserError) as e:
        read_session(write(tmp_path, edit(GOOD)))
    msg = e.value.message()
    assert str(tmp_path / "session.toml") in msg
    assert key in msg and expected in msg
    assert "\n" not in msg.split("\n  hint:")[0]          # one line (plus an optional hint line)


def test_malformed_toml_and_missing(tmp_path):
    with pytest.raises(UserError, match="malformed TOML"):
        read_session(write(tmp_path, GOOD + "[[shots\n"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UserError, match="session.toml: missing"):
        read_session(empty)
    with pytest.raises(UserError, match="not a session folder"):
        read_session(tmp_path / "no-such-folder")


def test_unknown_key_is_a_warning_with_hint(tmp_path):
    s = read_session(write(tmp_path, GOOD.replace("radius_mm = 50.0", "radius_mm = 50.0\nradius_m = 0.05")))
    assert len(s.warnings) == 1
    assert "spheres[0].radius_m" in s.warnings[0] and "did you mean 'radius_mm'" in s.warnings[0]


def test_numpy_scalars_are_written_as_plain_toml(tmp_path):
    import numpy as np
    from dataclasses import replace
    s = plan_session(tmp_path, radii_mm=(np.float64(30.0),), darks=0)
    s = replace(s, light=replace(s.light, direction=tuple(np.array([-0.6, 0.0, -0.8]))))
    write_session(s)
    assert "np.float64" not in (tmp_path / "session.toml").read_text()
    assert read_session(tmp_path).light.direction == pytest.approx((-0.6, 0.0, -0.8))
