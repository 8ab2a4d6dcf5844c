"""LUT comparison: pairs of LUTs whose difference is known exactly."""
from __future__ import annotations

import argparse
import math

import cv2
import numpy as np
import pytest

import app.lut_cli as lut_cli
import lut.compare as cmp
from lut.baselines import baseline_lut
from lut.compare import compare_luts, difference_image, format_comparison, write_difference_png
from lut.io import Lut, write_lut

RED, WHITE, BLUE = (202, 0, 32), (247, 247, 247), (5, 113, 176)


def _lut(values, **kw) -> Lut:
    return Lut(values=np.asarray(values, dtype=np.float32), **kw)


def test_identical_luts():
    a = baseline_lut("cdrf", width=20, height=6, l_d_mm=10.0)
    r = compare_luts(a, a)
    assert not r.resampled and r.notes == () and r.b_clamped_fraction == 0.0
    assert r.overall.max_abs == 0.0 and r.overall.rms == 0.0
    assert r.difference.shape == (6, 20, 3)


def test_single_cell_difference():
    h, w = 5, 8
    base = np.full((h, w, 3), 0.5)
    bumped = base.copy()
    bumped[3, 6, 1] += 0.25                       # exact in float32
    a, b = _lut(bumped), _lut(base)
    r = compare_luts(a, b)
    n = h * w * 3
    o = r.overall
    assert (o.n_values, o.max_abs, o.value_at_max, o.channel_at_max) == (n, 0.25, 0.25, "G")
    assert o.kappa_at_max_per_mm == pytest.approx(0.07 * 3.5 / h)
    assert o.theta_at_max_deg == pytest.approx(180 * 6.5 / w)
    assert o.rms == pytest.approx(0.25 / math.sqrt(n), rel=1e-12)
    assert o.mean == pytest.approx(0.25 / n, rel=1e-12)
    assert r.per_channel["R"].max_abs == 0 and r.per_channel["B"].max_abs == 0
    assert r.per_channel["G"].rms == pytest.approx(0.25 / math.sqrt(h * w), rel=1e-12)
    assert r.per_region["measured/theta>=90"].max_abs == 0.25
    assert r.per_region["measured/theta<90"].max_abs == 0
    # a - b is signed
    assert compare_luts(b, a).overall.value_at_max == -0.25


def test_regions_measured_extrapolated_theta():
    h, w = 8, 12                                  # kappa centres 0.004375 .. 0.065625; theta 7.5 .. 172.5
    a = _lut(np.ones((h, w, 3)), measured_kappa_per_mm=(0.02, 0.04))
    kappa = a.kappa_centres_per_mm()
    theta = np.degrees(a.theta_centres_rad())
    delta = np.empty((h, w))
    beyond = kappa > 0.04
    lit = theta < 90
    delta[np.ix_(~beyond, lit)] = 0.125
    delta[np.ix_(~beyond, ~lit)] = 0.25
    delta[np.ix_(beyond, lit)] = -0.5
    delta[np.ix_(beyond, ~lit)] = 0.75
    b = _lut(1.0 - np.repeat(delta[:, :, None], 3, axis=2), measured_kappa_per_mm=(0.02, 0.04))
    r = compare_luts(a, b)
    n_beyond, n_lit = int(beyond.sum()), int(lit.sum())
    expected = {"measured/theta<90": (0.125, (h - n_beyond) * n_lit),
                "measured/theta>=90": (0.25, (h - n_beyond) * (w - n_lit)),
                "extrapolated/theta<90": (-0.5, n_beyond * n_lit),
                "extrapolated/theta>=90": (0.75, n_beyond * (w - n_lit))}
    for key, (d, cells) in expected.items():
        s = r.per_region[key]
        assert s.n_values == 3 * cells
        assert (s.max_abs, s.rms, s.mean, s.value_at_max) == (abs(d), abs(d), d, d)
        assert (s.kappa_at_max_per_mm > 0.04) == key.startswith("extrapolated")
        assert (s.theta_at_max_deg < 90) == key.endswith("<90")
    assert r.overall.max_abs == 0.75


def test_no_measured_curvatures_means_no_extrapolated_region():
    r = compare_luts(_lut(np.ones((4, 6, 3))), _lut(np.zeros((4, 6, 3))))
    empty = r.per_region["extrapolated/theta<90"]
    assert empty.n_values == 0 and math.isnan(empty.max_abs) and empty.channel_at_max == ""
    assert r.per_region["measured/theta<90"].n_values == 4 * 3 * 3
    text = format_comparison(r)
    assert "extrapolated/theta<90" in text and " - " in text


def test_resampled_linear_function_is_exact():
    # bilinear sampling reproduces a function linear in (kappa, theta) between texel centres
    def f(kappa, theta_rad):
        return 0.25 + 2.0 * kappa + 0.1 * theta_rad

    fine = _lut(np.zeros((64, 361, 3)))
    k, t = np.meshgrid(fine.kappa_centres_per_mm(), fine.theta_centres_rad(), indexing="ij")
    b = _lut(np.repeat(f(k, t)[:, :, None], 3, axis=2))
    a0 = _lut(np.zeros((8, 19, 3)))
    ka, ta = np.meshgrid(a0.kappa_centres_per_mm(), a0.theta_centres_rad(), indexing="ij")
    pattern = 0.01 * np.sin(3 * ka / 0.07) * np.cos(ta)
    a = _lut(np.repeat((f(ka, ta) + pattern)[:, :, None], 3, axis=2))
    r = compare_luts(a, b)
    assert r.resampled and r.b_clamped_fraction == 0.0
    np.testing.assert_allclose(r.difference, np.repeat(pattern[:, :, None], 3, axis=2), rtol=0, atol=1e-6)
    j, i = np.unravel_index(np.argmax(np.abs(pattern)), pattern.shape)
    assert r.overall.kappa_at_max_per_mm == pytest.approx(ka[j, i])
    assert r.overall.theta_at_max_deg == pytest.approx(np.degrees(ta[j, i]))


def test_ndotl_against_theta_axis():
    # b = (1 + N.L) / 2 stored along N.L (linear in u); a = Lambert along theta
    wb = 512
    b0 = _lut(np.zeros((4, wb, 3)), u_axis="ndotl")
    ndotl = -1 + 2 * b0.u_centres()
    b = _lut(np.broadcast_to(((1 + ndotl) / 2)[None, :, None], (4, wb, 3)), u_axis="ndotl")
    a = baseline_lut("lambert", width=90, height=4)
    r = compare_luts(a, b)
    c = np.cos(a.theta_centres_rad())
    expected = np.maximum(c, 0) - (1 + c) / 2                 # = (|cos theta| - 1) / 2
    u = (c + 1) / 2
    inside = (u >= 0.5 / wb) & (u <= 1 - 0.5 / wb)
    got = r.difference[0, :, 0]
    np.testing.assert_allclose(got[inside], expected[inside], rtol=0, atol=2e-7)
    np.testing.assert_allclose(got[~inside], expected[~inside], rtol=0, atol=0.5 / wb)
    assert r.resampled and any("ndotl -> theta" in n for n in r.notes)


def test_b_smaller_domain_is_clamped_and_flagged():
    a = _lut(np.ones((7, 10, 3)))                          # kappa centres 0.005 .. 0.065
    b = _lut(np.ones((4, 10, 3)), kappa_max_per_mm=0.04)    # three of a's rows lie beyond 0.04
    r = compare_luts(a, b)
    assert r.b_clamped_fraction == pytest.approx(3 / 7)
    assert any("outside b's domain" in n for n in r.notes)
    assert r.overall.max_abs == 0


def test_view_falloff_difference_is_noted():
    a = _lut(np.ones((2, 3, 3)), view_falloff={"model": "gaussian", "c_deg": 93.3, "a": 0.0})
    r = compare_luts(a, _lut(np.ones((2, 3, 3))))
    assert any("view falloffs differ" in n for n in r.notes)


def test_format_comparison_table():
    bumped = np.full((4, 6, 3), 0.5)
    bumped[0, 0, 2] = 1.0
    text = format_comparison(compare_luts(_lut(bumped), _lut(np.full((4, 6, 3), 0.5))), labels=("meas", "cdrf"))
    lines = text.splitlines()
    assert lines[0].startswith("meas - cdrf: max |diff| 0.5 (at kappa 0.00875 /mm, theta 15.0 deg, B)")
    assert any(line.startswith("channel B") and "0.5" in line for line in lines)
    assert len(lines) == 3 + 1 + 3 + 4   # title, header, rule; all; 3 channels; 4 regions



# --------------------------------------------------------------------------- the picture
def _known_pair():
    vals = np.zeros((3, 4, 3))
    vals[0, 1, 0] = 0.5          # + full scale in R
    vals[2, 3, 2] = -0.5         # - full scale in B
    vals[1, 2, 1] = 0.25         # half scale in G
    return compare_luts(_lut(vals), _lut(np.zeros((3, 4, 3))))


def test_difference_image_colours():
    img, limit = difference_image(_known_pair(), scale=2)
    assert limit == 0.5 and img.dtype == np.uint8
    assert img.shape == (3 * 2, 3 * 4 * 2 + 2 * 2, 3)
    panel = 4 * 2 + 2
    assert tuple(img[0, 1 * 2]) == RED                       # R panel, row 0, column 1
    assert tuple(img[2 * 2, 2 * panel + 3 * 2]) == BLUE      # B panel, row 2, column 3
    assert tuple(img[0, 0]) == WHITE
    half = tuple(img[1 * 2, panel + 2 * 2])                  # +0.25 of 0.5: halfway white -> red
    assert half == (244, 165, 130)
    assert tuple(img[0, 4 * 2]) == (128, 128, 128)           # the gap


def test_write_difference_png(tmp_path):
    path = tmp_path / "diff.png"
    path.write_bytes(b"old")
    limit = write_difference_png(_known_pair(), path, limit=1.0, scale=3)
    assert limit == 1.0
    back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint8 and back.shape == (9, 3 * 12 + 4, 3)
    rgb = back[:, :, ::-1]
    assert tuple(rgb[0, 3]) == (244, 165, 130)               # 0.5 of limit 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["diff.png"]   # no temporary file left
    with pytest.raises(ValueError, match="limit"):
        write_difference_png(_known_pair(), path, limit=0.0)


def test_diverging_colours_endpoints():
    c = cmp.diverging_colours(np.array([-2.0, -1.0, 0.0, 1.0, 3.0]))
    assert [tuple(x) for x in c] == [BLUE, BLUE, WHITE, RED, RED]


# --------------------------------------------------------------------------- CLI
def _parser():
    parser = argparse.ArgumentParser(prog="lut")
    sub = parser.add_subparsers(dest="command", required=True)
    lut_cli.add_compare_command(sub)
    return parser


def test_cli_compare(tmp_path, capsys):
    a = write_lut(baseline_lut("cdrf", width=40, height=8, l_d_mm=10.0), tmp_path / "a.exr")
    b = write_lut(baseline_lut("lambert", width=30, height=4), tmp_path / "b.exr")
    diff = tmp_path / "out" / "diff.png"
    args = _parser().parse_args(["compare", str(a), str(b), "--diff", str(diff)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "max |diff|" in out and "channel R" in out and "wrote" in out
    assert cv2.imread(str(diff)) is not None


def test_cli_compare_corrupt_file(tmp_path, capsys):
    a = write_lut(baseline_lut("lambert", width=8, height=2), tmp_path / "a.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01" + b"\0" * 40)
    args = _parser().parse_args(["compare", str(a), str(bad)])
    assert args.func(args) == 1
    err = capsys.readouterr().err
    assert "bad.exr: not a readable OpenEXR file" in err and "Traceback" not in err
