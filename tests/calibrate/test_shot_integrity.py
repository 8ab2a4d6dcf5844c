"""Issue 14, part 1: every shot checked against what its file says and against the journal.

Each case gave a wrong LUT with exit status 0 before: one file for two exposures, an exposure_s that
contradicts the RAW's ExposureTime, 4 KiB of flipped bytes mid-file, BlackLevel = WhiteLevel, NaN in
an EXR shot. Now each is one line naming the file and both values, exit 1; RAW files are unchanged.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.calibrate_cli import main
from tests.conftest import user_error_line


@pytest.fixture(scope="module")
def master(tmp_path_factory) -> Path:
    from tests.conftest import make_sim_session
    return make_sim_session(tmp_path_factory.mktemp("integrity") / "s", radii=(30,), width_px=96,
                            exposures=(0.05, 0.25))


@pytest.fixture
def s(master, tmp_path) -> Path:
    dst = tmp_path / "s"
    shutil.copytree(master, dst)
    return dst


def _hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((folder / "raw").iterdir())}


def _edit(folder: Path, old: str, new: str) -> None:
    p = folder / "session.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def _calibrate(folder: Path, *extra) -> int:
    return main([str(folder), "--no-report", "-q", *extra])


def test_the_simulated_dng_says_its_exposure_and_iso(s):
    from calibrate.rawio import shot_metadata
    meta = shot_metadata(s / "raw" / "r30_cross_50ms.dng")
    assert (meta.width_px, meta.height_px, meta.iso) == (96, 68, 100)
    assert meta.exposure_s == pytest.approx(0.05, rel=1e-6)


def test_a_clean_session_calibrates_and_waives_nothing(s, capsys):
    before = _hashes(s)
    assert _calibrate(s) == 0
    summary = json.loads((s / "calib" / "summary.json").read_text())
    assert summary["waived_checks"] == [] and summary["options"]["accept_metadata_mismatch"] is False
    assert _hashes(s) == before


def test_one_file_for_two_shots_is_refused(s, capsys):
    _edit(s, 'file = "raw/r30_cross_250ms.dng"', 'file = "raw/./r30_cross_50ms.dng"')
    assert _calibrate(s) == 1
    user_error_line(1, capsys, "shots[1].file", "also the file of shots[0]")


def test_exposure_contradicting_the_journal(s, capsys):
    _edit(s, "exposure_s = 0.25", "exposure_s = 0.57")
    rc = _calibrate(s)
    user_error_line(rc, capsys, "exposure_s 0.57 s", "journal.jsonl recorded 0.25 s")


def test_exposure_contradicting_the_raw_and_accepting_it(s, capsys):
    (s / "journal.jsonl").unlink()              # a session copied without its journal: the RAW still says
    _edit(s, "exposure_s = 0.25", "exposure_s = 0.57")
    rc = _calibrate(s)
    line = user_error_line(rc, capsys, "r30_cross_250ms.dng", "ExposureTime is 0.25 s", "exposure_s 0.57 s")
    assert "+" not in line.split("(")[-1][:1] and "-1.19 stops" in line
    before = _hashes(s)
    assert _calibrate(s, "--accept-metadata-mismatch") == 0
    summary = json.loads((s / "calib" / "summary.json").read_text())
    (w,) = summary["waived_checks"]
    assert w["check"] == "metadata_mismatch" and w["accepted_by"] == "--accept-metadata-mismatch"
    assert "0.25 s" in w["what"] and "0.57 s" in w["what"]
    assert any("accepted by --accept-metadata-mismatch" in x for x in summary["warnings"])
    assert _hashes(s) == before


def test_rounding_of_the_camera_is_not_a_contradiction(s, capsys):
    (s / "journal.jsonl").unlink()
    _edit(s, "exposure_s = 0.25", "exposure_s = 0.27")      # +0.11 stop: inside the camera's rounding
    assert _calibrate(s) == 0


def test_flipped_bytes_mid_file_are_caught_by_the_sha256(s, capsys):
    p = s / "raw" / "r30_cross_250ms.dng"
    original = p.read_bytes()
    data = bytearray(original)
    mid = len(data) // 2
    data[mid - 2048:mid + 2048] = bytes(b ^ 0xFF for b in data[mid - 2048:mid + 2048])
    p.write_bytes(bytes(data))
    before = _hashes(s)
    rc = _calibrate(s)
    user_error_line(rc, capsys, "r30_cross_250ms.dng", "sha256", "journal.jsonl recorded")
    assert _hashes(s) == before and not (s / "calib").exists()
    # waived, a file with a few changed bytes is used (4 KiB of garbage across the sphere leaves too few
    # usable pixels since hot and clipped photosites are left out: a refusal of its own); 64 bytes in the
    # last rows (background) change the hash as surely
    p.write_bytes(original)
    tail = bytearray(original)
    tail[-4096:-4032] = bytes(b ^ 0xFF for b in tail[-4096:-4032])
    p.write_bytes(bytes(tail))
    assert _calibrate(s) == 1
    capsys.readouterr()
    assert _calibrate(s, "--accept-changed-files") == 0
    summary = json.loads((s / "calib" / "summary.json").read_text())
    assert [w["check"] for w in summary["waived_checks"]] == ["changed_file"]


def test_a_truncated_raw_is_refused_by_its_size(s, capsys):
    p = s / "raw" / "r30_cross_50ms.dng"
    size = p.stat().st_size
    p.write_bytes(p.read_bytes()[:size - 100])
    rc = _calibrate(s)
    user_error_line(rc, capsys, "r30_cross_50ms.dng", f"{size - 100} bytes on disk, {size}")


def _rewrite_dng(path: Path, **kw) -> None:
    import rawpy

    from acquire.sim.dng import write_dng
    with rawpy.imread(str(path)) as raw:
        mosaic = raw.raw_image_visible.copy()
    args = dict(black_level=512, white_level=16383, exposure_s=0.25, iso=100)
    args.update(kw)
    path.unlink()
    write_dng(path, mosaic, **args)


def test_black_level_at_the_white_level_is_refused(s, capsys):
    (s / "journal.jsonl").unlink()
    _rewrite_dng(s / "raw" / "r30_cross_250ms.dng", black_level=16383)
    rc = _calibrate(s)
    user_error_line(rc, capsys, "r30_cross_250ms.dng", "BlackLevel 16383 is not below WhiteLevel 16383")


def test_shots_at_two_isos_are_refused(s, capsys):
    (s / "journal.jsonl").unlink()
    _rewrite_dng(s / "raw" / "r30_cross_250ms.dng", iso=400)
    rc = _calibrate(s)
    user_error_line(rc, capsys, "r30_cross_250ms.dng", "ISO 400", "ISO 100")


def test_nan_in_an_exr_shot_is_refused(s, capsys):
    import OpenEXR

    from calibrate.rawio import load_raw
    frame = load_raw(s / "raw" / "r30_cross_250ms.dng")
    rgb = np.repeat(frame.signal_dn[..., None], 3, axis=2).astype(np.float32)
    rgb[10, 10, 1] = np.nan
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {c: np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}).write(str(s / "raw" / "x.exr"))
    _edit(s, 'file = "raw/r30_cross_250ms.dng"', 'file = "raw/x.exr"')
    rc = _calibrate(s)
    user_error_line(rc, capsys, "x.exr", "1 NaN or Inf values")


def test_nan_in_an_exr_shot_is_accepted_on_request_and_recorded(s, capsys):
    test_nan_in_an_exr_shot_is_refused(s, capsys)
    assert _calibrate(s, "--accept-nonfinite-pixels") == 0
    summary = json.loads((s / "calib" / "summary.json").read_text())
    (w,) = summary["waived_checks"]
    assert w["check"] == "nonfinite_pixels" and w["where"].endswith("x.exr") and "1 NaN or Inf" in w["what"]
