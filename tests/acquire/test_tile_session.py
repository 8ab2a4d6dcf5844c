"""The flat tile in session.toml, acquire plan and the simulated rig."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.acquire_cli import main
from core.errors import UserError
from acquire.plan import default_tile_shots, expand_plan, plan_session, tile_theta_phi_deg
from acquire.session import read_session, write_session
from tests.conftest import user_error_line

BASE = """format = "cdrf-session/1"
[camera]
sensor_width_mm = 23.4
sensor_height_mm = 16.7
focal_length_mm = 34.0
[light]
direction = [-1.0, 0.0, 0.0]
[[spheres]]
id = "r50"
radius_mm = 50
"""


def _read(tmp_path, extra: str):
    (tmp_path / "session.toml").write_text(BASE + extra)
    return read_session(tmp_path)


def test_a_tile_and_its_shots_read_back(tmp_path):
    s = _read(tmp_path, '[[tiles]]\nid = "flat"\nsize_mm = 30\nthickness_mm = 20\n'
                        '[[shots]]\ntile = "flat"\nfile = "raw/flat.dng"\nturntable_deg = 40\n')
    assert s.tiles[0].size_mm == 30.0 and s.tiles[0].thickness_mm == 20.0 and s.tiles[0].kappa_per_mm == 0.0
    (shot,) = s.tile_shots("flat")
    assert shot.sphere is None and shot.kind == "light" and shot.turntable_deg == 40.0
    write_session(s)
    again = read_session(tmp_path)
    assert again.tiles == s.tiles and again.shots == s.shots


@pytest.mark.parametrize("extra, expected", [
    ('[[tiles]]\nid = "t"\nsize_mm = -3\nthickness_mm = 20\n', "key 'tiles[0].size_mm': expected a positive number"),
    ('[[tiles]]\nid = "t"\nsize_mm = "big"\nthickness_mm = 20\n', "key 'tiles[0].size_mm': expected a finite number"),
    ('[[tiles]]\nid = "t"\nsize_mm = nan\nthickness_mm = 20\n', "key 'tiles[0].size_mm': expected a finite number"),
    ('[[tiles]]\nid = "t"\nsize_mm = 30\nthickness_mm = 5000\n', "key 'tiles[0].thickness_mm': 5000 mm is not a tile"),
    ('[[tiles]]\nid = "t"\nsize_mm = 30\n', "key 'tiles[0].thickness_mm': missing"),
    ('[[tiles]]\nid = "r50"\nsize_mm = 30\nthickness_mm = 20\n', "key 'tiles[0].id': duplicate sample id 'r50'"),
    ('[[shots]]\ntile = "flat"\nfile = "a.dng"\n', "key 'shots[0].tile': names no tile: 'flat' (the session has no"),
    ('[[tiles]]\nid = "t"\nsize_mm = 30\nthickness_mm = 20\n[[shots]]\ntile = "t"\nsphere = "r50"\nfile = "a.dng"\n',
     "give 'sphere' or 'tile', not both"),
    ('[[tiles]]\nid = "t"\nsize_mm = 30\nthickness_mm = 20\n[[shots]]\ntile = "t"\nkind = "dark"\nfile = "a.dng"\n',
     "only light shots show a tile"),
])
def test_bad_tile_keys_are_one_line_errors(tmp_path, extra, expected):
    with pytest.raises(UserError) as exc:
        _read(tmp_path, extra)
    first = exc.value.message().splitlines()[0]
    assert expected in first and "session.toml" in first, first


def test_tiles_must_be_an_array_of_tables(tmp_path):
    (tmp_path / "session.toml").write_text("tiles = 3\n" + BASE)
    with pytest.raises(UserError, match="key 'tiles': expected an array"):
        read_session(tmp_path)


def test_default_tile_angles_cover_theta_10_to_85_nearest_the_normal():
    pairs = default_tile_shots([90.0])
    assert [tt for tt, _ in pairs] == [80.0, 70.0, 60.0, 50.0, 40.0, 30.0, 20.0, 10.0, 5.0]
    assert [tile_theta_phi_deg(tt, la)[0] for tt, la in pairs] == [10, 20, 30, 40, 50, 60, 70, 80, 85]
    sweep = default_tile_shots([30.0, 60.0, 90.0])
    thetas = sorted(tile_theta_phi_deg(tt, la)[0] for tt, la in sweep)
    assert thetas == [10, 20, 30, 40, 50, 60, 70, 80, 85]
    assert max(tile_theta_phi_deg(tt, la)[1] for tt, la in sweep) <= 20.0      # a sweep sees them near the normal


def test_plan_places_the_tile_like_a_sphere_and_the_prompt_names_it(tmp_path):
    from acquire.engine import _Runner, _Stopper

    s = plan_session(tmp_path / "p", radii_mm=(50,), darks=1, tile_size_mm=30.0, exposures_s=(0.1, 0.4),
                     polarizations=("cross", "parallel"))
    steps = expand_plan(s)
    places = [st.params["sphere"] for st in steps if st.action == "place_sphere"]
    assert places == ["r50", "tile"]
    tile_shots = [st.shot for st in steps if st.action == "capture" and st.shot.tile == "tile"]
    assert len(tile_shots) == 9 * 2 and tile_shots[0].file == "raw/tile_cross_tt080p0_100ms.dng"
    assert {sh.polarization for sh in tile_shots} == {"cross"}       # calibrate reads the cross shots

    class Op:
        def __init__(self):
            self.asked = []

        def request(self, action, text, **params):
            self.asked.append((action, text, params))

    class R:
        operator = Op()
        turntable = light = light_arm = None

    r = _Runner(R(), s, _Stopper(None), lambda ev: None)
    r.apply(next(st for st in steps if st.action == "place_sphere" and st.params["sphere"] == "tile"))
    action, text, params = R.operator.asked[-1]
    assert action == "place_sphere" and "tile tile (30 mm square)" in text and params == {"sphere": "tile"}


def test_plan_cli_tile_options(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "a"), "--radii", "50", "--tile", "30", "-q"]) == 0
    assert "a 30 mm tile (9 shots)" in capsys.readouterr().out
    rc = main(["plan", str(tmp_path / "b"), "--tile-angles", "10"])
    user_error_line(rc, capsys, "--tile-angles", "without --tile")
    rc = main(["plan", str(tmp_path / "c"), "--tile", "30", "--tile-angles", "-10"])
    user_error_line(rc, capsys, "--tile-angles", "leaves the face unlit (theta 100 deg")
    rc = main(["plan", str(tmp_path / "d"), "--tile", "-30"])
    user_error_line(rc, capsys, "--tile", "expected a size in mm")


def test_simulated_tile_truth_is_the_spheres_flat_limit(tmp_path):
    """The tile's truth row is the limit of the spheres' truth: a 2000 mm sphere's phi = 0 row within
    0.01 % where theta <= 80 deg (a 500 mm sphere: 0.03 % to 60 deg, 0.12 % at 80; near 90 deg a
    sphere still leaks light past its terminator, a slab does not)."""
    from acquire.sim.rig import SimConfig, SimWorld
    from core.dipole import exitance_profile
    from core.radiance import SphereRadiance

    s = plan_session(tmp_path / "s", radii_mm=(50,), tile_size_mm=30.0)
    world = SimWorld(s, SimConfig(width_px=320))
    truth = world.truth()
    theta = np.array(truth["theta_deg"])
    tile = np.array(truth["tiles"][0]["profile_phi0"]["gray"]) / world.sensor.dn_per_radiance_s
    m = world.medium
    for radius, tol, upto in ((2000.0, 1e-4, 80.0), (500.0, 3e-4, 60.0), (500.0, 1.5e-3, 80.0)):
        t, ex = exitance_profile(radius, m)
        sphere = SphereRadiance(t, ex, m.eta, medium=m, g=world.config.phase_g).profile_phi0(np.radians(theta))
        sel = theta <= upto
        rel = np.abs(sphere.mean(axis=1)[sel] / tile[sel] - 1.0)
        assert rel.max() < tol, (radius, rel.max())
    assert np.all(tile[theta >= 90.0] < 1e-20)                   # cos(90 deg) in floating point


def test_simulated_tile_shot_is_a_uniform_face(tmp_path):
    from acquire.engine import run_capture
    from acquire.sim.rig import SimConfig, make_sim_rig, sim_camera_model
    from acquire.sim.tile import face_corners_mm
    from calibrate.rawio import load_frame, superpixels

    s = plan_session(tmp_path / "s", radii_mm=(50,), tile_size_mm=30.0, tile_angles_deg=(0.0, 45.0),
                     light_direction=(-0.5, 0.0, -0.866025403784))
    write_session(s)
    s = read_session(s.folder)
    assert run_capture(make_sim_rig(s, SimConfig(width_px=320, seed=3)), s).status == "complete"
    truth = json.loads((s.folder / "truth.json").read_text())
    (t,) = truth["tiles"]
    shot = s.tile_shots("tile")[0]                              # turntable 0: theta 30, phi about 0
    rgb, _ = superpixels(load_frame(s.shot_path(shot))[0])
    g = rgb[..., 1] / shot.exposure_s
    cam = sim_camera_model(s, SimConfig(width_px=320))
    px = cam.project(face_corners_mm(t["centre_mm"], 30.0, 0.0))
    cx, cy = (px[:, 0].mean() - 0.5) / 2, (px[:, 1].mean() - 0.5) / 2
    centre = g[int(cy) - 3:int(cy) + 4, int(cx) - 3:int(cx) + 4]
    true = np.interp(30.0, truth["theta_deg"], t["profile_phi0"]["G"])
    assert abs(centre.mean() / true - 1.0) < 0.01                # phi is under 3 deg there: V within 0.1 %
    assert g[2, 2] < 0.01 * true                                 # the background is dark
