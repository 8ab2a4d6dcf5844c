"""Issue 14, part 3: every foreseeable failure of a command is one line on stderr, exit 1, no traceback.

Each case is what a careful user could type or have on disk (an extreme number in session.toml, an
option out of range, an output folder that is a file, an image claiming a huge size); each ran into a
traceback before. The commands are called in-process through their ``main`` (the same boundary,
``core.errors.run_cli``, as the console scripts); one subprocess case checks the real interpreter.
"""
from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_master(tmp_path_factory) -> Path:
    """One 96 px sphere, two exposures and a dark, captured by the simulated rig (read-only master)."""
    from tests.conftest import make_sim_session
    return make_sim_session(tmp_path_factory.mktemp("tiny") / "s", radii=(30,), width_px=96, exposures=(0.05, 0.25))


@pytest.fixture
def tiny(tiny_master, tmp_path) -> Path:
    dst = tmp_path / "s"
    shutil.copytree(tiny_master, dst)
    return dst


@pytest.fixture(scope="module")
def tiny_lut(tmp_path_factory) -> Path:
    """A small lambert baseline LUT (lut.exr + lut.json)."""
    from lut.baselines import baseline_lut
    from lut.io import write_lut
    out = tmp_path_factory.mktemp("lut") / "lut.exr"
    write_lut(baseline_lut("lambert", width=16, height=4), out)
    return out


def _edit_toml(folder: Path, old: str, new: str) -> None:
    p = folder / "session.toml"
    text = p.read_text()
    assert old in text, old
    p.write_text(text.replace(old, new, 1))


def _copy_lut(src: Path, dst_dir: Path, **meta_changes) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst_dir / "lut.exr")
    meta = json.loads(src.with_suffix(".json").read_text())
    meta.update(meta_changes)
    (dst_dir / "lut.json").write_text(json.dumps(meta))
    return dst_dir / "lut.exr"


def _huge_tiff(path: Path, width: int, height: int) -> None:
    """A baseline TIFF header claiming width x height RGB uint16 pixels, with almost no data."""
    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 16), (259, 3, 1, 1), (262, 3, 1, 2),
               (273, 4, 1, 8), (277, 3, 1, 3), (278, 4, 1, height), (279, 4, 1, 64),
               (284, 3, 1, 1)]
    ifd = struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        ifd += struct.pack("<HHI", tag, typ, count) + (struct.pack("<HH", value, 0) if typ == 3
                                                        else struct.pack("<I", value))
    ifd += struct.pack("<I", 0)
    data = b"\0" * 64
    path.write_bytes(b"II*\0" + struct.pack("<I", 8 + len(data)) + data + ifd)


def _calibrate(*argv):
    from app.calibrate_cli import main
    return main([*argv, "-q"])


def _acquire(*argv):
    from app.acquire_cli import main
    return main(list(argv))


def _lut(*argv):
    from app.lut_cli import main
    return main(list(argv))


def _viewer(*argv):
    from app.viewer_cli import main
    return main(list(argv))


def _case_session(old, new, expect):
    def run(s, tmp_path, lut):
        _edit_toml(s, old, new)
        return _calibrate(str(s), "--no-report"), expect
    return run


def _case_status(old, new, expect):
    def run(s, tmp_path, lut):
        _edit_toml(s, old, new)
        return _acquire("status", str(s)), expect
    return run


def _out_is_a_file(s, tmp_path, lut):
    (tmp_path / "afile").write_text("x")
    return _calibrate(str(s), "--no-report", "--out", str(tmp_path / "afile")), ("afile",)


def _out_under_a_file(s, tmp_path, lut):
    (tmp_path / "afile").write_text("x")
    return _calibrate(str(s), "--no-report", "--out", str(tmp_path / "afile" / "calib")), ("afile",)


def _huge_tiff_shot(s, tmp_path, lut):
    _huge_tiff(s / "raw" / "big.tif", 60000, 60000)
    _edit_toml(s, 'file = "raw/r30_cross_250ms.dng"', 'file = "raw/big.tif"')
    return _calibrate(str(s), "--no-report"), ("big.tif", "60000")


def _huge_exr_shot(s, tmp_path, lut):
    import OpenEXR
    path = s / "raw" / "big.exr"
    z = np.zeros((4, 4), np.float32)
    OpenEXR.File({"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"R": z, "G": z, "B": z}).write(str(path))
    data = bytearray(path.read_bytes())
    # dataWindow is box2i (xmin, ymin, xmax, ymax) after its name, type and size fields
    at = data.index(b"dataWindow\0box2i\0") + len(b"dataWindow\0box2i\0") + 4
    data[at:at + 16] = struct.pack("<iiii", 0, 0, 59999, 59999)
    path.write_bytes(bytes(data))
    _edit_toml(s, 'file = "raw/r30_cross_250ms.dng"', 'file = "raw/big.exr"')
    return _calibrate(str(s), "--no-report"), ("big.exr",)


def _export_bogus_model(s, tmp_path, lut):
    src = _copy_lut(lut, tmp_path / "in", view_falloff={"model": "bogus"})
    return _lut("export", str(src), "--out", str(tmp_path / "out")), ("lut.json", "view_falloff")


def _export_bogus_number(s, tmp_path, lut):
    src = _copy_lut(lut, tmp_path / "in", view_falloff={"model": "gaussian", "c_deg": "x", "a": 0})
    return _lut("export", str(src), "--out", str(tmp_path / "out")), ("lut.json", "c_deg")


def _export_half_overflow(s, tmp_path, lut):
    from lut.io import Lut, write_lut
    src = tmp_path / "in" / "lut.exr"
    write_lut(Lut(values=np.full((2, 4, 3), 1e5, np.float32)), src)
    return _lut("export", str(src), "--out", str(tmp_path / "out"), "--half"), ("65504",)


def _baseline_wide(s, tmp_path, lut):
    return _lut("baseline", "lambert", "--out", str(tmp_path / "b.exr"), "--width", "100000000"), ("--width",)


def _baseline_out_is_dir(s, tmp_path, lut):
    return _lut("baseline", "lambert", "--out", str(tmp_path)), (str(tmp_path),)


def _viewer_ev(s, tmp_path, lut):
    return _viewer("builtin:sphere", "--exposure-ev", "1e308", "--out", str(tmp_path / "v.png")), ("--exposure-ev",)


def _plan(*opts, expect):
    def run(s, tmp_path, lut):
        return _acquire("plan", str(tmp_path / "new"), *opts), expect
    return run


def _run_opt(*opts, expect):
    def run(s, tmp_path, lut):
        assert _acquire("plan", str(tmp_path / "new"), "--radii", "30", "--exposures", "0.1", "--darks", "0") == 0
        return _acquire("run", str(tmp_path / "new"), "--rig", "sim", *opts), expect
    return run


BIG_INT = "1" + "0" * 400

CASES = {
    "radius 1e308": _case_session("radius_mm = 30.0", "radius_mm = 1e308", ("radius_mm",)),
    "radius of 400 digits": _case_session("radius_mm = 30.0", f"radius_mm = {BIG_INT}", ("radius_mm",)),
    "light direction 1e308": _case_session("direction = [-1.0, 0.0, 0.0]", "direction = [1e308, 0.0, 0.0]",
                                           ("light.direction",)),
    "focal length 1e308": _case_session("focal_length_mm = 34.0", "focal_length_mm = 1e308", ("focal_length_mm",)),
    "focal length of 400 digits": _case_status("focal_length_mm = 34.0", f"focal_length_mm = {BIG_INT}",
                                               ("focal_length_mm",)),
    "sensor width 1e-300": _case_session("sensor_width_mm = 23.4", "sensor_width_mm = 1e-300", ("sensor_width_mm",)),
    "exposure 1e308": _case_session("exposure_s = 0.25", "exposure_s = 1e308", ("exposure_s",)),
    "turntable of 400 digits": _case_status('exposure_s = 0.25', f'exposure_s = 0.25\nturntable_deg = -{BIG_INT}',
                                            ("turntable_deg",)),
    "distance 1e308": _case_session("nominal_distance_mm = 300.0", "nominal_distance_mm = 1e308",
                                    ("nominal_distance_mm",)),
    "--out is a file": _out_is_a_file,
    "--out under a file": _out_under_a_file,
    "TIFF shot 60000 x 60000": _huge_tiff_shot,
    "EXR shot 60000 x 60000": _huge_exr_shot,
    "lut export bogus view_falloff model": _export_bogus_model,
    "lut export bogus view_falloff number": _export_bogus_number,
    "lut export --half above 65504": _export_half_overflow,
    "lut baseline --width 1e8": _baseline_wide,
    "lut baseline --out a folder": _baseline_out_is_dir,
    "viewer --exposure-ev 1e308": _viewer_ev,
    "plan --radii nan": _plan("--radii", "nan", expect=("--radii",)),
    "plan --radii 1e308": _plan("--radii", "1e308", expect=("--radii",)),
    "plan --exposures inf": _plan("--exposures", "inf", expect=("--exposures",)),
    "plan --darks -1": _plan("--darks", "-1", expect=("--darks",)),
    "plan --turntable nan": _plan("--turntable", "nan", expect=("--turntable",)),
    "plan --light-direction inf": _plan("--light-direction", "inf", "0", "0", expect=("--light-direction",)),
    "run --serial-timeout inf": _run_opt("--serial-timeout", "inf", expect=("--serial-timeout",)),
    "run --camera-timeout nan": _run_opt("--camera-timeout", "nan", expect=("--camera-timeout",)),
    "run --width 100000000": _run_opt("--width", "100000000", expect=("--width",)),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_one_line_exit_1_no_traceback(case, tiny, tmp_path, tiny_lut, capsys):
    rc, expect = CASES[case](tiny, tmp_path, tiny_lut)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert rc == 1, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("  hint: ") and not ln.startswith("warning: ")]
    assert len(lines) == 1, err
    for e in expect:
        assert e in lines[0], lines[0]


def test_usage_errors_keep_exit_2(tmp_path, capsys):
    """argparse's own errors (a word where a number belongs) stay its usage errors: exit status 2."""
    with pytest.raises(SystemExit) as exc:
        _lut("baseline", "lambert", "--out", str(tmp_path / "b.exr"), "--width", "1e8")
    assert exc.value.code == 2
    assert "--width" in capsys.readouterr().err


def test_the_console_script_prints_no_traceback(tiny):
    """The real interpreter: an extreme number in session.toml through ``python -m app.calibrate_cli``."""
    _edit_toml(tiny, "radius_mm = 30.0", f"radius_mm = {BIG_INT}")
    res = subprocess.run([sys.executable, "-m", "app.calibrate_cli", str(tiny)], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert re.match(r".*session\.toml: key 'spheres\[0\]\.radius_mm'", res.stderr.splitlines()[0])


def test_a_huge_tiff_header_is_refused_before_any_allocation(tiny):
    """Under a 6 GiB address-space limit (a machine without overcommit), the 60000 x 60000 claim would
    be a MemoryError in the middle of the decoder; the header is checked first instead."""
    import resource
    _huge_tiff(tiny / "raw" / "big.tif", 60000, 60000)
    _edit_toml(tiny, 'file = "raw/r30_cross_250ms.dng"', 'file = "raw/big.tif"')
    (tiny / "journal.jsonl").unlink()

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))
    res = subprocess.run([sys.executable, "-m", "app.calibrate_cli", str(tiny), "-q", "--check-only"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, preexec_fn=limit)
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith(f"{tiny / 'raw' / 'big.tif'}: the header claims 60000 x 60000 px"), res.stderr


@pytest.fixture
def immutable(tmp_path):
    """An immutable folder (chattr +i: not even root writes into it), removed again after the test."""
    folder = tmp_path / "immutable"
    folder.mkdir()
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here (not root, or not ext2/3/4)")
    try:
        yield folder
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=True)


@pytest.mark.parametrize("command", ["calibrate", "lut export", "lut baseline", "acquire plan"])
def test_an_immutable_output_folder_is_one_line(command, immutable, tiny, tiny_lut, capsys):
    out = immutable / "out"
    rc = {"calibrate": lambda: _calibrate(str(tiny), "--no-report", "--out", str(out)),
          "lut export": lambda: _lut("export", str(tiny_lut), "--out", str(out)),
          "lut baseline": lambda: _lut("baseline", "lambert", "--out", str(out / "b.exr")),
          "acquire plan": lambda: _acquire("plan", str(out), "--radii", "30")}[command]()
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith(("  hint: ", "warning: "))]
    assert len(lines) == 1 and str(immutable) in lines[0] and "Operation not permitted" in lines[0], err
    assert not list(immutable.iterdir())


def test_acquire_run_on_an_immutable_session_is_one_line_and_writes_nothing(tmp_path, capsys):
    folder = tmp_path / "s"
    assert _acquire("plan", str(folder), "--radii", "30", "--exposures", "0.1", "--darks", "0") == 0
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here")
    try:
        capsys.readouterr()
        rc = _acquire("run", str(folder), "--rig", "sim", "--width", "64")
        err = capsys.readouterr().err
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=True)
    assert rc == 1 and "Traceback" not in err, err
    assert err.strip().splitlines()[0].startswith(str(folder)) and "Operation not permitted" in err
    assert sorted(p.name for p in folder.iterdir()) == ["session.toml"]
