"""The ``lut`` command: build from a calib folder, export, bad input, and an instant ``--help``."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from app.lut_cli import main
from lut.io import Lut, read_lut, sample_lut
from tests.conftest import user_error_line


@pytest.fixture
def calib(sample_calib_folder):
    return sample_calib_folder


def _copy(calib, tmp_path):
    dst = tmp_path / "calib"
    shutil.copytree(calib, dst)
    return dst


def _fails(capsys, argv, *expected):
    return user_error_line(main([str(a) for a in argv]), capsys, *expected)


# --------------------------------------------------------------------------- help
def test_help_is_instant_and_imports_nothing_heavy():
    code = ("import sys, app.lut_cli\n"
            "p = app.lut_cli.build_parser()\n"
            "heavy = [m for m in ('cv2', 'OpenEXR', 'scipy', 'moderngl', 'trimesh', 'matplotlib', 'skimage') "
            "if m in sys.modules]\n"
            "print(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    for sub in ([], ["build"], ["export"], ["baseline"], ["compare"]):
        r = subprocess.run([sys.executable, "-m", "app.lut_cli", *sub, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage: lut" in r.stdout


def test_unknown_command_suggests_the_nearest(capsys):
    assert main(["biuld"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'biuld'" in err and "did you mean 'build'?" in err


# --------------------------------------------------------------------------- build
def test_build_reproduces_the_calibration_lut(calib, tmp_path, capsys):
    out = tmp_path / "rebuilt"
    assert main(["build", str(calib), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in ("lut.exr", "lut.json", "lut_sigma.exr", "lut_mask.png", "build_report.json"):
        assert (out / name).is_file() and str(out / name) in text
    assert not list(out.glob(".*part*"))
    a, b = read_lut(calib / "lut.exr"), read_lut(out / "lut.exr")
    assert (b.width, b.height) == (181, 64)
    np.testing.assert_allclose(b.values, a.values, atol=2e-5)         # profiles.csv keeps 6 digits
    assert b.view_falloff == a.view_falloff and b.measured_kappa_per_mm == a.measured_kappa_per_mm
    # the interpolation term of the budget is the difference of two splines through values kept to 6
    # digits: it carries their rounding (measured 1.7e-6 at most), the other terms agree to 1e-3
    np.testing.assert_allclose(read_lut(out / "lut_sigma.exr").values, read_lut(calib / "lut_sigma.exr").values,
                               rtol=1e-3, atol=5e-6)
    assert "interpolation methods against knot-aware" in text and "pchip" in text
    report = json.loads((out / "build_report.json").read_text())
    assert set(report["methods_vs_knot_aware"]) == {"knot-aware", "uniform", "centripetal", "pchip"}


def test_build_max_error_chooses_and_says_the_size(calib, tmp_path, capsys):
    out = tmp_path / "small"
    limit = 0.004
    assert main(["build", str(calib), "--out", str(out), "--max-error", str(limit), "--method", "pchip"]) == 0
    text = capsys.readouterr().out
    small = read_lut(out / "lut.exr")
    assert f"size: chose {small.width}x{small.height}" in text
    # the claim, checked with the shader's lookup against a full 720 x 280 build
    full_dir = tmp_path / "full"
    assert main(["build", str(calib), "--out", str(full_dir), "--size", "720x280", "--method", "pchip"]) == 0
    full = read_lut(full_dir / "lut.exr")
    err = np.abs(sample_lut(small, full.kappa_centres_per_mm()[:, None], full.theta_centres_rad()[None, :])
                 - full.values).max()
    assert err <= limit + 1e-6
    assert small.width * small.height < 720 * 280 / 4


def test_build_rgb_from_a_gray_calibration_is_refused(calib, tmp_path, capsys):
    _fails(capsys, ["build", calib, "--out", tmp_path / "o", "--channels", "rgb"],
           "profiles.csv", "column 'channel'", "R, G and B")


@pytest.mark.parametrize("edit, expected", [
    (lambda s: s.update(format="cdrf-calibration/2"), ("summary.json", "key 'format'", "cdrf-calibration/1")),
    (lambda s: s["spheres"][0].pop("theta_measured_deg"), ("summary.json", "spheres[0].theta_measured_deg", "missing")),
    (lambda s: s["view_falloff"].update(model="cosine"), ("summary.json", "view_falloff.model", "gaussian")),
])
def test_build_bad_summary(calib, tmp_path, capsys, edit, expected):
    folder = _copy(calib, tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    edit(summary)
    (folder / "summary.json").write_text(json.dumps(summary))
    _fails(capsys, ["build", folder, "--out", tmp_path / "o"], *expected)
    assert not (tmp_path / "o").exists()


def test_build_bad_profiles_csv(calib, tmp_path, capsys):
    folder = _copy(calib, tmp_path)
    lines = (folder / "profiles.csv").read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[5], "abc")
    (folder / "profiles.csv").write_text("\n".join(lines) + "\n")
    _fails(capsys, ["build", folder, "--out", tmp_path / "o"], "profiles.csv", "line 6", "column 'stderr'", "'abc'")
    (folder / "profiles.csv").unlink()
    _fails(capsys, ["build", folder, "--out", tmp_path / "o"], "profiles.csv", "no such file")
    _fails(capsys, ["build", tmp_path / "nowhere", "--out", tmp_path / "o"], "nowhere", "no such folder")


def test_build_size_and_max_error_exclude_each_other(calib, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["build", str(calib), "--out", str(tmp_path), "--size", "9x9", "--max-error", "0.01"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_baseline_and_compare_are_wired(tmp_path, capsys):
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    assert main(["baseline", "lambert", "--out", str(a), "--width", "32", "--height", "4"]) == 0
    assert main(["baseline", "wrap", "--out", str(b), "--width", "32", "--height", "4", "--param", "w=0.5"]) == 0
    assert main(["compare", str(a), str(b)]) == 0
    assert "max |diff|" in capsys.readouterr().out
    assert isinstance(read_lut(a), Lut)


PER_CHANNEL = {"R": {"eta": 1.44, "eta_stderr": 0.01}, "G": {"eta": 1.38}, "B": {"eta": 1.29, "rms_log": 0.03}}


def _with_per_channel(calib, tmp_path, edit=None):
    """A copy of ``calib`` whose summary's view falloff is fresnel per channel, then ``edit``-ed."""
    folder = _copy(calib, tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    summary["view_falloff"].update(model="fresnel", eta=1.41, per_channel=json.loads(json.dumps(PER_CHANNEL)))
    if edit:
        edit(summary["view_falloff"])
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_build_keeps_the_per_channel_falloff(chromatic_calibration, tmp_path, capsys):
    """summary.json -> lut build -> lut.json: the per-channel parameters, their statistics dropped."""
    from lut.calibration import read_calibration
    from app.calibrate_job import build_products, write_products

    write_products(chromatic_calibration, build_products(chromatic_calibration), tmp_path / "calib")
    summary = json.loads((tmp_path / "calib" / "summary.json").read_text())["view_falloff"]
    fits = chromatic_calibration.falloff.channels
    assert summary["per_channel"] == {ch: {"eta": f.params["eta"], "eta_stderr": f.stderr["eta_stderr"],
                                           "rms_log": round(f.rms_log, 5)} for ch, f in zip("RGB", fits)}
    assert summary["channel_spread_sigma"]["eta"] > 3
    cal = read_calibration(tmp_path / "calib")
    assert cal.view_falloff == chromatic_calibration.falloff.params
    assert set(cal.view_falloff["per_channel"]["B"]) == {"eta"}
    assert main(["build", str(tmp_path / "calib"), "--out", str(tmp_path / "o")]) == 0
    assert "per channel R eta=" in capsys.readouterr().out
    assert read_lut(tmp_path / "o" / "lut.exr").view_falloff == cal.view_falloff
    assert read_lut(tmp_path / "calib" / "lut.exr").view_falloff == cal.view_falloff
    gray = read_calibration(tmp_path / "calib", channels="gray")        # a gray LUT: the averaged falloff
    assert gray.view_falloff == {k: v for k, v in cal.view_falloff.items() if k != "per_channel"}
    assert any("channel-averaged" in w for w in gray.warnings)


@pytest.mark.parametrize("edit, expected", [
    (lambda f: f["per_channel"].pop("B"), ("view_falloff.per_channel'", "R, G and B", "['G', 'R']")),
    (lambda f: f.update(per_channel=[1.44, 1.38, 1.29]), ("view_falloff.per_channel'", "R, G and B")),
    (lambda f: f["per_channel"].update(G=1.38), ("view_falloff.per_channel.G'", "expected an object")),
    (lambda f: f["per_channel"]["G"].update(eta="1.38"), ("view_falloff.per_channel.G.eta'", "finite number")),
    (lambda f: f["per_channel"]["G"].update(eta=None), ("view_falloff.per_channel.G.eta'", "finite number")),
    (lambda f: f["per_channel"]["B"].pop("eta"), ("view_falloff.per_channel.B.eta'", "missing", "fresnel")),
    (lambda f: f["per_channel"]["R"].update(eta=5.0), ("view_falloff'", "per_channel.R.eta must be in (1, 4)")),
    (lambda f: f["per_channel"]["R"].update(model="gaussian"), ("view_falloff.per_channel.R.model'", "one model")),
    (lambda f: f.update(model="none"), ("view_falloff.per_channel'", "none model")),
])
def test_build_bad_per_channel_falloff(calib, tmp_path, capsys, edit, expected):
    folder = _with_per_channel(calib, tmp_path, edit)
    _fails(capsys, ["build", folder, "--out", tmp_path / "o"], "summary.json", *expected)
    assert not (tmp_path / "o").exists()
