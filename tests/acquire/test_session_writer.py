"""session.toml is written by tomli-w: whatever a Session holds reads back the same, a second TOML
reader (the standard library's tomllib, not the session reader) agrees, and nothing is lost."""
from __future__ import annotations

import datetime as dt
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from acquire.plan import plan_session
from acquire.session import read_session, session_to_toml, write_session

NAMES = ["wax\x01bell\x07", "tab\there", "new\nline", 'quote " and \\ backslash', "del \x7f", "nul \x00 byte",
         "ünïcödé 蝋", "line\u2028sep", "[not a table]", "# not a comment"]


@pytest.mark.parametrize("name", NAMES)
def test_any_session_name_round_trips(tmp_path, name):
    s = plan_session(tmp_path / "s", name=name, material=name[::-1], radii_mm=(20.0,), darks=1)
    write_session(s)
    text = (tmp_path / "s" / "session.toml").read_text(encoding="utf-8")
    assert tomllib.loads(text)["session"]["name"] == name            # a second reader
    back = read_session(tmp_path / "s")
    assert back.name == name and back.material == name[::-1] and back.shots == s.shots


def test_everything_a_session_holds_survives(tmp_path):
    s = plan_session(tmp_path / "s", radii_mm=(50.0, 15.0), exposures_s=(0.05, 1.0), turntable_deg=(0.0, 90.0),
                     polarizations=("cross", "parallel"), darks=2, light_angles_deg=(30.0, 90.0))
    s = replace(s, created="2026-12-12T10:00:00+00:00",
                simulation={"width_px": np.int64(320), "eta": np.float64(1.44), "sensor": {"gain_e_per_dn": 1.5},
                            "diffusion_length_mm": (12.0, 9.0, 7.0), "single_scatter": np.bool_(True)})
    write_session(s)
    doc = tomllib.loads((tmp_path / "s" / "session.toml").read_text())
    assert doc["format"] == "cdrf-session/1"
    assert doc["session"]["created"] == dt.datetime(2026, 12, 12, 10, tzinfo=dt.timezone.utc)   # a TOML datetime
    assert doc["simulation"] == {"width_px": 320, "eta": 1.44, "sensor": {"gain_e_per_dn": 1.5},
                                 "diffusion_length_mm": [12.0, 9.0, 7.0], "single_scatter": True}
    back = read_session(tmp_path / "s")
    assert back.spheres == s.spheres and back.camera == s.camera
    np.testing.assert_allclose(back.light.direction, s.light.direction, atol=1e-9)
    # the reader renormalises unit vectors (plan_session rounds them to 12 digits): equal within 1e-9
    assert [replace(b, light_direction=None) for b in back.shots] == [replace(a, light_direction=None) for a in s.shots]
    lit = [i for i, a in enumerate(s.shots) if a.light_direction is not None]
    assert len(lit) == 32 and all(back.shots[i].light_direction is None for i in range(len(s.shots)) if i not in lit)
    np.testing.assert_allclose([back.shots[i].light_direction for i in lit], [s.shots[i].light_direction for i in lit],
                               atol=1e-9)
    assert back.simulation == doc["simulation"] and back.created == "2026-12-12 10:00:00+00:00"
    write_session(back)                                             # stable: what was read writes the same
    assert read_session(tmp_path / "s").shots == back.shots


def test_non_finite_numbers_are_refused():
    s = plan_session("/nonexistent/s", radii_mm=(20.0,))
    with pytest.raises(ValueError, match="non-finite"):
        session_to_toml(replace(s, simulation={"eta": float("nan")}))
