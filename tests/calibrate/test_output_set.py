"""Issue 14, part 5: calib/ is replaced as a set. A calibrate killed anywhere leaves the old complete
set or the new one, never a new lut.exr beside an old lut.json; two at once cannot interleave; the
leftovers of a killed run are reported by ``acquire status`` and removed by the next calibrate; a
reader always gets a consistent lut.exr + lut.json pair."""
from __future__ import annotations

import hashlib
import json
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from app.calibrate_cli import main
from tests.conftest import user_error_line

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def master(tmp_path_factory) -> Path:
    """A tiny session calibrated once: calib/ holds the 'old' set."""
    from tests.conftest import make_sim_session
    s = make_sim_session(tmp_path_factory.mktemp("outset") / "s", radii=(30,), width_px=96, exposures=(0.25,))
    assert main([str(s), "-q", "--no-report"]) == 0
    return s


@pytest.fixture
def s(master, tmp_path) -> Path:
    dst = tmp_path / "s"
    shutil.copytree(master, dst)
    return dst


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _consistent(calib: Path) -> None:
    """lut.json is the one written with lut.exr (the EXR header carries the same metadata)."""
    from lut.io import read_lut
    import OpenEXR
    with OpenEXR.File(str(calib / "lut.exr"), header_only=True) as f:
        header_meta = json.loads(f.header()["cdrf.json"])
    meta = json.loads((calib / "lut.json").read_text())
    assert header_meta == meta
    read_lut(calib / "lut.exr")


def test_an_interrupted_calibrate_leaves_the_old_set_whole(s, monkeypatch, capsys):
    import lut.writers
    old = _digest(s / "calib")

    def killed(*a, **k):                    # after lut.exr, lut.json and lut_sigma.exr are written
        raise KeyboardInterrupt
    monkeypatch.setattr(lut.writers, "write_mask_png", killed)
    assert main([str(s), "-q", "--lut-size", "91x32"]) == 130
    assert _digest(s / "calib") == old
    assert not [p for p in s.iterdir() if p.name.startswith("calib.tmp-")]


def test_a_sigkilled_calibrate_leaves_the_old_set_and_its_leftover_is_reported_then_removed(s, capsys):
    old = _digest(s / "calib")
    code = ("import os, signal, sys\n"
            "import lut.writers\n"
            "def die(*a, **k):\n    os.kill(os.getpid(), signal.SIGKILL)\n"
            "lut.writers.write_mask_png = die\n"
            "from app.calibrate_cli import main\n"
            f"main([{str(s)!r}, '-q', '--lut-size', '91x32'])\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert _digest(s / "calib") == old                          # the old set, whole
    (left,) = [p for p in s.iterdir() if p.name.startswith("calib.tmp-")]
    assert {p.name for p in left.iterdir()} >= {"lut.exr", "lut.json"}   # the half-written new set, beside

    from app.acquire_cli import main as acquire_main
    assert acquire_main(["status", str(s)]) == 0
    assert f"warning: {left}: leftover of an interrupted calibrate" in capsys.readouterr().err  # a warning: stderr

    assert main([str(s), "-q", "--lut-size", "91x32", "--no-report"]) == 0
    assert f"removed a leftover of an interrupted calibrate: {left}" in capsys.readouterr().err
    assert not left.exists()
    assert json.loads((s / "calib" / "lut.json").read_text())["width"] == 91    # the new set, whole
    assert set(_digest(s / "calib")) == set(old) - {"report.html"}
    _consistent(s / "calib")


def test_a_second_calibrate_of_the_same_folder_is_refused(s, capsys):
    from calibrate.outputs import output_set
    old = _digest(s / "calib")
    with pytest.raises(KeyboardInterrupt):
        with output_set(s / "calib"):                           # as a running calibrate holds it
            rc = main([str(s), "-q"])
            raise KeyboardInterrupt                             # (and is then stopped: no swap)
    user_error_line(rc, capsys, str(s / "calib"), f"another 'calibrate' (or an 'acquire run') is using {s}")
    assert _digest(s / "calib") == old


def test_an_output_folder_with_other_files_is_not_replaced(s, tmp_path, capsys):
    out = tmp_path / "desk"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    rc = main([str(s), "-q", "--out", str(out)])
    user_error_line(rc, capsys, str(out), "notes.txt")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_readers_get_a_consistent_pair_while_the_folder_is_swapped(tmp_path):
    """A reader racing 300 swaps of calib/ between two sets of different sizes gets one set or the
    other, never the EXR of one with the JSON of the other."""
    from calibrate.outputs import _rename_exchange, _swap_in
    from lut.io import Lut, read_lut, write_lut
    (tmp_path / "p1").mkdir()
    (tmp_path / "p2").mkdir()
    if not _rename_exchange(tmp_path / "p1", tmp_path / "p2"):
        pytest.skip("no renameat2(RENAME_EXCHANGE) on this file system: the two-rename swap has a window "
                    "in which calib/ is missing (never mixed)")
    calib = tmp_path / "calib"
    write_lut(Lut(values=np.full((2, 4, 3), 1.0, np.float32)), calib / "lut.exr")
    other = tmp_path / "calib.tmp-1-x"
    write_lut(Lut(values=np.full((3, 6, 3), 2.0, np.float32)), other / "lut.exr")
    stop = threading.Event()

    def swapper():
        while not stop.is_set():
            _swap_in(other, calib)          # exchange: `other` then holds the previous set

    t = threading.Thread(target=swapper)
    t.start()
    try:
        shapes = set()
        for _ in range(300):
            lut = read_lut(calib / "lut.exr")
            assert float(lut.values[0, 0, 0]) == {(2, 4): 1.0, (3, 6): 2.0}[lut.values.shape[:2]]
            shapes.add(lut.values.shape[:2])
    finally:
        stop.set()
        t.join()
    assert shapes <= {(2, 4), (3, 6)}


def test_a_lut_json_of_another_write_is_refused(tmp_path):
    """Outside calib/ (lut export, lut build write lut.exr then lut.json): a kill between the two renames
    leaves a new EXR beside the old JSON; the pair id written into both tells the reader."""
    from core.errors import UserError
    from lut.io import Lut, read_lut, write_lut
    old, new = tmp_path / "old" / "lut.exr", tmp_path / "new" / "lut.exr"
    write_lut(Lut(values=np.full((2, 4, 3), 1.0, np.float32)), old)
    write_lut(Lut(values=np.full((2, 4, 3), 2.0, np.float32)), new)
    shutil.copy(new, old)                              # the EXR of the new write, its JSON not yet renamed
    with pytest.raises(UserError) as info:
        read_lut(old)
    assert info.value.message().startswith(f"{old.with_suffix('.json')}: key 'pair_id'")
    shutil.copy(new.with_suffix(".json"), old.with_suffix(".json"))
    assert float(read_lut(old).values[0, 0, 0]) == 2.0


def test_a_calib_symlinked_to_another_disk_stays_a_link(s, tmp_path, capsys):
    elsewhere = tmp_path / "disk2" / "calib"
    elsewhere.parent.mkdir()
    shutil.move(s / "calib", elsewhere)
    (s / "calib").symlink_to(elsewhere)
    assert main([str(s), "-q", "--no-report", "--lut-size", "91x32"]) == 0
    assert (s / "calib").is_symlink() and json.loads((elsewhere / "lut.json").read_text())["width"] == 91
    assert sorted(p.name for p in elsewhere.parent.iterdir()) == ["calib"]


def test_a_missing_session_folder_is_not_created(tmp_path, capsys):
    rc = main([str(tmp_path / "nowhere"), "-q"])
    user_error_line(rc, capsys, str(tmp_path / "nowhere"), "not a session folder")
    assert not (tmp_path / "nowhere").exists()


def test_the_same_lut_is_written_as_the_same_bytes(tmp_path):
    """The pair id is a digest of the content: two writes of one LUT are identical files (reproducible
    outputs), two LUTs that differ in one texel get different ids."""
    from lut.io import Lut, write_lut
    vals = np.linspace(0.0, 1.0, 24, dtype=np.float32).reshape(2, 4, 3)
    a, b, c = (tmp_path / n / "lut.exr" for n in "abc")
    write_lut(Lut(values=vals), a)
    write_lut(Lut(values=vals.copy()), b)
    other = vals.copy()
    other[1, 3, 2] += 1e-3
    write_lut(Lut(values=other), c)
    assert a.read_bytes() == b.read_bytes() and a.with_suffix(".json").read_bytes() == b.with_suffix(".json").read_bytes()
    ids = [json.loads(p.with_suffix(".json").read_text())["pair_id"] for p in (a, c)]
    assert ids[0] != ids[1]
