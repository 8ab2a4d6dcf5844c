"""The simulator's default physics is Monte Carlo (issue 13, item 1): ``acquire run --rig sim`` on a new
session, tables made on demand for radii the committed ones lack, their cache, and the dipole kept for
the sessions that were simulated with it."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from acquire.engine import run_capture
from acquire.plan import plan_session
from acquire.session import read_session, write_session
from acquire.sim import mccache
from acquire.sim.mccache import CACHE_FOLDER, DEFAULT_PHOTONS, TableSource, table_seed
from acquire.sim.mctable import read_tables, write_tables_atomic
from acquire.sim.rig import SIM_FILE, TRUTH_FILE, SimConfig, make_sim_rig
from app.acquire_cli import main as acquire
from app.calibrate_cli import main as calibrate
from tests.test_formats_spec import named, section

FIXTURE_SIM = Path(__file__).resolve().parents[2] / "fixtures" / "sample_session" / SIM_FILE
TINY = 2000                   # photons per channel in the cache tests: the format and the bookkeeping, not the physics


def _one_line(capsys, rc, *expected):
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 or (len(lines) == 2 and lines[1].startswith("  hint: ")), err   # the error, its hint
    for e in expected:
        assert e in lines[0], lines[0]
    return lines[0]


def _rows(folder):
    """profiles.csv's gray phi = 0 rows: {sphere_id: (theta_deg, radiance_corrected)}."""
    rows: dict[str, list] = {}
    with open(folder / "calib" / "profiles.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            if r["channel"] == "gray" and r["radiance_corrected"]:
                rows.setdefault(r["sphere_id"], []).append((float(r["theta_deg"]), float(r["radiance_corrected"])))
    return {k: tuple(np.array(c) for c in zip(*v)) for k, v in rows.items()}


def test_a_new_cli_session_is_monte_carlo_wax_and_calibrates_to_its_truth(tmp_path, capsys):
    """``acquire run --rig sim`` with no physics flag: Monte Carlo wax (committed radii 40, 25, 15 mm,
    640 px, one light at 90 deg); ``calibrate`` recovers truth.json's rows (the tables' phi = 0 rows).

    Measured: 2.2 / 2.7 / 4.6 % relative RMS (40 / 25 / 15 mm; one global scale, where the truth is
    >= 5 % of the row's maximum; 2026-12-18; 2.7 / 2.6 / 4.8 % on the bin-by-bin field), as
    bench/bench_mc_accuracy.py's 8-sphere session (worst 4.47 %). Asserted: every row within 6 %, 1.3 x
    the worst measured (the session is
    deterministic; the margin is for calibrate's changes that move a row by a few tenths), not the
    issue's 4 %, which this version does not reach with one light (README). The dipole simulator's
    sessions read 0.4-0.8 % (the dipole shares the calibration's model)."""
    folder = tmp_path / "s"
    assert acquire(["plan", str(folder), "--radii", "40", "25", "15", "--exposures", "0.25", "--darks", "1"]) == 0
    assert acquire(["run", str(folder), "--rig", "sim", "--width", "640"]) == 0
    err = capsys.readouterr().err
    assert "simulated physics: Monte Carlo light transport in wax" in err
    assert "tracing" not in err                                  # every radius is in the committed tables
    sim = json.loads((folder / SIM_FILE).read_text())
    assert (sim["physics"], sim["mc_medium"], sim["mc_photons"]) == ("mc", "wax", DEFAULT_PHOTONS)
    truth = json.loads((folder / TRUTH_FILE).read_text())
    assert truth["physics"] == "mc" and truth["medium"] == "wax"
    assert calibrate([str(folder), "-q"]) == 0
    got = _rows(folder)
    tt = np.asarray(truth["theta_deg"])
    pairs = []
    for sp in truth["spheres"]:
        th, v = got[sp["id"]]
        pairs.append((np.interp(th, tt, sp["profile_phi0"]["gray"]), v))
    strong = [t >= 0.05 * t.max() for t, _ in pairs]
    k = sum(float(np.dot(t[m], v[m])) for (t, v), m in zip(pairs, strong)) / \
        sum(float(np.dot(v[m], v[m])) for (_, v), m in zip(pairs, strong))
    errs = [float(np.sqrt(np.mean((k * v[m] - t[m]) ** 2) / np.mean(t[m] ** 2))) for (t, v), m in zip(pairs, strong)]
    assert max(errs) < 0.06, errs


def test_physics_dipole_and_the_medium_are_chosen_on_the_command_line(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for f in (a, b):
        assert acquire(["plan", str(f), "--radii", "15", "--exposures", "0.25", "--darks", "0"]) == 0
    assert acquire(["run", str(a), "--rig", "sim", "--width", "160", "--physics", "dipole"]) == 0
    sim = json.loads((a / SIM_FILE).read_text())
    assert sim["physics"] == "dipole" and "mc_photons" not in sim
    assert "physics" not in json.loads((a / TRUTH_FILE).read_text()) and not (a / CACHE_FOLDER).exists()
    assert "simulated physics: the dipole" in capsys.readouterr().err
    assert acquire(["run", str(b), "--rig", "sim", "--width", "160", "--physics", "mc", "--medium", "skin1"]) == 0
    sim = json.loads((b / SIM_FILE).read_text())
    assert (sim["physics"], sim["mc_medium"]) == ("mc", "skin1")
    assert json.loads((b / TRUTH_FILE).read_text())["medium"] == "skin1"
    # rig.json keeps the devices, not the world: a plain resume keeps simulation.json's physics
    rig = json.loads((b / "rig.json").read_text())
    assert rig["physics"] is None and rig["mc_medium"] is None
    # every key these files hold is in docs/FORMATS.md (sections 3 and 4)
    truth = json.loads((b / TRUTH_FILE).read_text())
    keys = set(sim) | set(truth) | set(truth["rows"][0]) | set(truth["spheres"][0])
    assert not sorted(keys - named(section(4))) and not sorted(set(rig) - named(section(3)))


def test_bad_physics_and_medium_are_one_line_naming_the_choices(tmp_path, capsys):
    folder = tmp_path / "s"
    assert acquire(["plan", str(folder), "--radii", "15", "--exposures", "0.25", "--darks", "0"]) == 0
    capsys.readouterr()
    line = _one_line(capsys, acquire(["run", str(folder), "--rig", "sim", "--medium", "jelly"]),
                     "--medium: unknown medium 'jelly'; expected one of", "wax", "skin1", "marble")
    assert "wax_forward" in line
    _one_line(capsys, acquire(["run", str(folder), "--rig", "sim", "--physics", "raytrace"]),
              "--physics: unknown physics 'raytrace'; expected one of mc, dipole")
    _one_line(capsys, acquire(["run", str(folder), "--rig", "sim", "--physics", "dipole", "--medium", "wax"]),
              "--medium: applies to --physics mc only")
    assert not (folder / SIM_FILE).exists() and not (folder / "raw").exists()      # refused before any write


def test_old_simulation_files_stay_dipole_and_resume_byte_identically(tmp_path, capsys):
    """A simulation.json without ``physics`` (the bundled sample's, made before Monte Carlo existed) is the
    dipole: the CLI's shots are byte for byte those of the dipole rig the older code built, and a shot lost
    before it was journaled is retaken identical; a --physics change once shots are recorded is refused."""
    old = json.loads(FIXTURE_SIM.read_text())
    assert "physics" not in old
    old.update(width_px=160, centres_mm={})
    ref, cli = tmp_path / "ref", tmp_path / "cli"
    for f in (ref, cli):
        write_session(plan_session(f, radii_mm=(25, 15), exposures_s=(0.25,), darks=1))
        (f / SIM_FILE).write_text(json.dumps(old))
    s = read_session(ref)
    assert run_capture(make_sim_rig(s, SimConfig.from_json(old)), s).status == "complete"
    assert acquire(["run", str(cli), "--rig", "sim"]) == 0
    assert "simulated physics: the dipole" in capsys.readouterr().err
    assert json.loads((cli / SIM_FILE).read_text())["physics"] == "dipole"
    assert not (cli / CACHE_FOLDER).exists()
    shots = sorted(p.name for p in (ref / "raw").glob("*.dng"))
    assert len(shots) == 3
    for name in shots:
        assert (cli / "raw" / name).read_bytes() == (ref / "raw" / name).read_bytes(), name
    # the power failed after the last shot was written, before it was journaled: the resume retakes it
    journal = cli / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    last = json.loads(lines[-1])["file"]
    journal.write_text("".join(lines[:-1]))
    (cli / last).unlink()
    assert acquire(["run", str(cli)]) == 0
    assert (cli / last).read_bytes() == (ref / last).read_bytes()
    # with a shot left to take, another physics is refused: the session keeps the world it was shot in
    journal.write_text("".join(lines[:-1]))
    (cli / last).unlink()
    capsys.readouterr()
    _one_line(capsys, acquire(["run", str(cli), "--physics", "mc", "-q"]),
              "--physics: mc differs from dipole that the recorded shots")


def _tiny_session(folder, radii=(22,)):
    write_session(plan_session(folder, radii_mm=radii, exposures_s=(0.25,), darks=0))
    return read_session(folder)


def test_an_uncommitted_radius_is_traced_once_then_read_from_the_cache(tmp_path):
    """22 mm is not in wax.npz: the first rig traces it (seeds from medium and radius) and keeps it in
    SESSION/mc_tables/wax.npz; a second rig of the session reads that file (the counters say which, the
    in-process copy forgotten), and a new session traces the same photons again (identical truth)."""
    cfg = SimConfig(width_px=320, seed=4, physics="mc", mc_medium="wax", mc_photons=TINY)
    a = _tiny_session(tmp_path / "a")
    mccache.clear_memory()
    before = dict(mccache.COUNTS)
    notes: list[str] = []
    make_sim_rig(a, cfg, note=notes.append)
    made = {k: mccache.COUNTS[k] - before.get(k, 0) for k in ("made", "cached", "memory")}
    assert made == {"made": 1, "cached": 0, "memory": 0}, made
    assert any("tracing it now" in n and "22 mm" in n for n in notes) and any("made in" in n for n in notes)
    header, arrays = read_tables(tmp_path / "a" / CACHE_FOLDER / "wax.npz")
    assert header["radii_mm"] == [22.0] and header["photons"] == TINY and header["medium"] == "wax"
    words = named(section(4))
    assert not sorted((set(header) | set(header["bins"]) | set(header["runs"]["r22_c0"])) - words)
    for suffix in {k.removeprefix("r22_c0") for k in arrays if k.startswith("r22_c0")}:
        assert suffix in words or "rNN_cC" + suffix in words, suffix
    assert header["runs"]["r22_c1"]["seed"] == table_seed("wax", 22, 1)
    truth_a = (tmp_path / "a" / TRUTH_FILE).read_bytes()
    mccache.clear_memory()
    before = dict(mccache.COUNTS)
    notes.clear()
    make_sim_rig(a, cfg, note=notes.append)
    assert mccache.COUNTS["made"] == before.get("made", 0) and mccache.COUNTS["cached"] == before.get("cached", 0) + 1
    assert notes == [] and (tmp_path / "a" / TRUTH_FILE).read_bytes() == truth_a
    # another session, nothing in memory: traced again, the very same table
    mccache.clear_memory()
    b = _tiny_session(tmp_path / "b")
    make_sim_rig(b, cfg, note=notes.append)
    _, arrays_b = read_tables(tmp_path / "b" / CACHE_FOLDER / "wax.npz")
    for key in ("r22_c0_phi0", "r22_c2_inner"):
        assert np.array_equal(arrays[key], arrays_b[key])
    assert json.loads((tmp_path / "b" / TRUTH_FILE).read_text())["spheres"] == \
        json.loads(truth_a)["spheres"]


def test_a_damaged_or_mismatched_cache_file_is_made_again(tmp_path):
    cfg = SimConfig(width_px=320, seed=4, physics="mc", mc_medium="wax", mc_photons=TINY)
    s = _tiny_session(tmp_path / "s")
    path = tmp_path / "s" / CACHE_FOLDER / "wax.npz"
    path.parent.mkdir()
    path.write_bytes(b"PK\x03\x04 not a zip at all")
    mccache.clear_memory()
    before = dict(mccache.COUNTS)
    notes: list[str] = []
    make_sim_rig(s, cfg, note=notes.append)
    assert mccache.COUNTS["remade"] == before.get("remade", 0) + 1
    assert any("not a readable table" in n for n in notes)
    header, good = read_tables(path)                          # replaced by a whole, valid file
    assert header["photons"] == TINY and header["radii_mm"] == [22.0]
    # a file whose header says another photon count (or medium, or code version) is not used
    for key, value in (("photons", 3 * TINY), ("version", "mc/0"), ("g", 0.8)):
        write_tables_atomic(path, {**header, key: value}, good)
        before = dict(mccache.COUNTS)
        notes.clear()
        model = TableSource("wax", cache_dir=path.parent, photons=TINY, say=notes.append).radiance(22)
        assert mccache.COUNTS["remade"] == before.get("remade", 0) + 1, key
        assert any(f"made by other settings ({key}" in n for n in notes), notes
        assert read_tables(path)[0][key] == header[key]
        np.testing.assert_array_equal(model.phi0[1], good["r22_c1_phi0"])     # the same seeds, the same table
    # committed radii never touch the cache; photons 0 means the old one-line error for a missing radius
    before = dict(mccache.COUNTS)
    TableSource("wax", cache_dir=path.parent, photons=TINY).radiance(15)
    assert mccache.COUNTS["committed"] == before.get("committed", 0) + 1
    with pytest.raises(Exception, match="no Monte Carlo table for a 22 mm sphere"):
        TableSource("wax", photons=0).radiance(22)
    with pytest.raises(Exception, match="mc_photons: expected 0"):
        TableSource("wax", photons=10)


def test_a_tile_on_monte_carlo_physics_renders_the_flat_limit_row(tmp_path):
    """A flat tile in a Monte Carlo session is rendered from the 500 mm sphere's table, the flat-limit
    row truth.json holds (it was the dipole's slab beside Monte Carlo spheres): its truth row is that
    row, and the face seen near its normal (turntable 0, light at 30 deg: theta 30, phi under 3 deg)
    reads it within 2 % (measured -0.19 %; sensor noise over 49 quads and the view factor at phi 3 deg)."""
    from calibrate.rawio import load_frame, superpixels
    from acquire.sim.rig import sim_camera_model
    from acquire.sim.tile import face_corners_mm

    s = plan_session(tmp_path / "s", radii_mm=(50,), tile_size_mm=30.0, tile_angles_deg=(0.0, 45.0),
                     light_direction=(-0.5, 0.0, -0.866025403784))
    write_session(s)
    s = read_session(s.folder)
    cfg = SimConfig(width_px=320, seed=3, physics="mc", mc_medium="wax")
    assert run_capture(make_sim_rig(s, cfg), s).status == "complete"
    truth = json.loads((s.folder / TRUTH_FILE).read_text())
    (t,) = truth["tiles"]
    flat = next(r for r in truth["rows"] if r["radius_mm"] == 500.0)
    assert t["profile_phi0"] == flat["profile_phi0"]
    shot = s.tile_shots("tile")[0]
    rgb, _ = superpixels(load_frame(s.shot_path(shot))[0])
    g = rgb[..., 1] / shot.exposure_s
    px = sim_camera_model(s, cfg).project(face_corners_mm(t["centre_mm"], 30.0, 0.0))
    cx, cy = (px[:, 0].mean() - 0.5) / 2, (px[:, 1].mean() - 0.5) / 2
    centre = g[int(cy) - 3:int(cy) + 4, int(cx) - 3:int(cx) + 4]
    true = np.interp(30.0, truth["theta_deg"], t["profile_phi0"]["G"])
    assert abs(centre.mean() / true - 1.0) < 0.02
