"""RAW decoding on real camera files and on simulated ones (values, levels, white balance)."""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import UserError
from acquire.sim.dng import write_dng
from calibrate.rawio import full_green, load_raw, open_raw, superpixels
from tests.conftest import REALDATA

CANON = REALDATA / "canon_eos60d_mlvapp_img.dng"
BMD = REALDATA / "blackmagic_pocket4k_12bit.dng"


@pytest.mark.skipif(not CANON.exists(), reason="shared/realdata not present")
def test_real_canon_dng_matches_published_values():
    f = load_raw(CANON)
    assert f.shape == (540, 960)
    # google/sandboxed-api's LibRaw test: first values after black subtraction (black 2048)
    assert f.signal_dn[:2, :4].tolist() == [[548, 1285, 554, 1253], [1290, 789, 1279, 788]]
    assert f.pattern.tolist() == [[0, 1], [1, 2]]
    assert f.white_dn == 15000 - 2048
    rgb, sat = superpixels(f)
    assert rgb.shape == (270, 480, 3) and np.isfinite(rgb[~sat]).all()


@pytest.mark.skipif(not BMD.exists(), reason="shared/realdata not present")
def test_real_blackmagic_dng_without_rgb_xyz_matrix():
    f = load_raw(BMD)
    assert f.shape[0] > 2000 and f.pattern.tolist() == [[0, 1], [1, 2]]
    assert np.all(f.wb > 0) and f.wb[1] == 1.0


@pytest.mark.skipif(not BMD.exists(), reason="shared/realdata not present")
def test_real_blackmagic_clips_at_its_linearization_tables_top():
    """Its LinearizationTable ends at 65472 below WhiteLevel 65535: a clipped photosite decodes to
    65472, so that is the white level a saturation test must use (else clipped pixels pass as light)."""
    mos = open_raw(BMD)
    assert mos.white_level == 65472 and int(mos.mosaic.max()) <= 65472
    assert np.array_equal(mos.frame().saturated, mos.mosaic >= 65472)


def test_linearized_dng_clips_at_the_tables_top(tmp_path):
    """The simulated camera's linearized DNG (the Blackmagic's table): a value above the table's
    last entry is stored as its last code and read back as saturated."""
    from acquire.sim.render import log_stops_12bit

    m = np.full((40, 60), 3000, np.uint16)
    m[2, 3] = 65535
    p = write_dng(tmp_path / "l.dng", m, black_level=512, white_level=65535, linearization=log_stops_12bit())
    mos = open_raw(p)
    assert mos.white_level == 65472 and mos.frame().saturated.sum() == 1 and mos.frame().saturated[2, 3]


@pytest.mark.skipif(not CANON.exists(), reason="shared/realdata not present")
@pytest.mark.parametrize("path", [CANON, BMD])
def test_cfa_tile_matches_libraw_per_photosite_colours(path):
    """The 2x2 tile taken from raw_pattern and the margins is LibRaw's colour of every visible photosite."""
    import rawpy
    with rawpy.imread(str(path)) as raw:
        colors = np.array(raw.raw_colors_visible)
        desc = raw.color_desc.decode()
    f = load_raw(path)
    expected = np.array(["RGB".index(ch) if ch in "RGB" else 1 for ch in desc[:4]])[colors]
    assert np.array_equal(f.channel, expected)


def test_window_is_the_same_as_the_whole_frame_cut(tmp_path):
    rng = np.random.default_rng(3)
    m = rng.integers(500, 16383, (40, 60)).astype(np.uint16)
    m[7, 9] = 16383
    write_dng(tmp_path / "a.dng", m, black_level=512, white_level=16383, as_shot_neutral=(0.5, 1.0, 0.8))
    mos = open_raw(tmp_path / "a.dng")
    assert mos.mosaic.dtype == np.uint16                       # held as the file's photosites, 2 bytes each
    whole, win = mos.frame(), mos.frame((6, 20, 8, 31))
    assert win.origin == (6, 8) and win.frame_shape == (40, 60) and whole.frame_shape == (40, 60)
    assert np.array_equal(win.signal_dn, whole.signal_dn[6:20, 8:31])
    assert np.array_equal(win.saturated, whole.saturated[6:20, 8:31]) and win.saturated[1, 1]
    assert np.array_equal(win.channel, whole.channel[6:20, 8:31])
    sub = whole.crop(6, 20, 8, 30)
    # centred, the window's edge quads resample R and B with their own photosites (the pipeline's
    # windows end in background); inside, the same values as the whole frame's
    assert np.array_equal(superpixels(sub)[0], superpixels(whole)[0][3:10, 4:15], equal_nan=True)
    centred = superpixels(sub, centre_rb=True)[0][1:-1, 1:-1]
    assert np.array_equal(centred, superpixels(whole, centre_rb=True)[0][4:9, 5:14], equal_nan=True)
    with pytest.raises(ValueError, match="even top-left"):
        mos.frame((5, 20, 8, 30))                              # an odd corner would shift the CFA pattern
    with pytest.raises(ValueError, match="inside"):
        whole.crop(0, 42, 0, 10)


def test_superpixels_put_r_and_b_at_the_quad_centre():
    """A ramp along x and y: R (up-left photosite) and B (down-right) are read at the quad centre,
    where the greens' mean is, not half a pixel off it."""
    from calibrate.rawio import RawFrame
    from pathlib import Path
    yy, xx = np.mgrid[0:12, 0:16].astype(np.float32)
    ramp = 100 + 3 * xx + 5 * yy                             # the same scene in every channel
    channel = np.ones((12, 16), np.int8)
    channel[0::2, 0::2], channel[1::2, 1::2] = 0, 2
    f = RawFrame(signal_dn=ramp, channel=channel, saturated=np.zeros((12, 16), bool), wb=np.ones(3),
                 pattern=channel[:2, :2].copy(), white_dn=16000.0, color_matrix=np.zeros((3, 3)), path=Path("x"))
    rgb, sat = superpixels(f, centre_rb=True)
    centre = 100 + 3 * (2 * np.arange(8) + 0.5)[None, :] + 5 * (2 * np.arange(6) + 0.5)[:, None]
    inner = (slice(1, -1), slice(1, -1))
    for c in range(3):
        assert np.allclose(rgb[..., c][inner], centre[inner], atol=1e-4), c
    assert not sat.any()


@pytest.mark.parametrize("pattern", [[[0, 1], [1, 2]], [[1, 0], [2, 1]], [[2, 1], [1, 0]], [[1, 1], [0, 2]]])
@pytest.mark.parametrize("shape", [(3, 3), (7, 9), (8, 8), (31, 17)])
def test_full_green_is_the_normalised_convolution(pattern, shape):
    """The Bayer shortcut (weight 4 inside, the border redone) gives exactly what the normalised
    convolution gives, borders included; a CFA with both greens in one row takes the general path."""
    import cv2
    from pathlib import Path
    from calibrate.rawio import RawFrame
    pat = np.array(pattern, np.int8)
    h, w = shape
    ch = np.tile(pat, ((h + 1) // 2, (w + 1) // 2))[:h, :w]
    sig = np.random.default_rng(1).normal(100, 10, shape).astype(np.float32)
    f = RawFrame(signal_dn=sig, channel=ch, saturated=np.zeros(shape, bool), wb=np.ones(3), pattern=pat,
                 white_dn=16000.0, color_matrix=np.zeros((3, 3)), path=Path("x"))
    k = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], dtype=np.float32)
    m = (ch == 1).astype(np.float32)
    ref = cv2.filter2D(sig * m, -1, k, borderType=cv2.BORDER_REFLECT) / \
        np.maximum(cv2.filter2D(m, -1, k, borderType=cv2.BORDER_REFLECT), np.float32(1e-6))
    assert np.array_equal(full_green(f), ref)


def test_simulated_values_and_clipping(tmp_path):
    m = np.full((32, 32), 1000, np.uint16)
    m[0, 0] = 16383                                      # a clipped red photosite
    write_dng(tmp_path / "a.dng", m, black_level=512, white_level=16383, as_shot_neutral=(0.5, 1.0, 0.8))
    f = load_raw(tmp_path / "a.dng")
    assert np.all(f.signal_dn[1:, 1:] == 488)
    assert f.saturated[0, 0] and f.saturated.sum() == 1
    rgb, sat = superpixels(f)
    assert np.isnan(rgb[0, 0]).all() and sat.sum() == 1
    assert rgb[1, 1] == pytest.approx([488 * 2.0, 488.0, 488 * 1.25], rel=1e-4)
    g = full_green(f)
    assert np.isnan(g[0, 0]) and np.isnan(g[1, 1])            # the clipped photosite and its neighbours
    assert g[4, 4] == pytest.approx(488.0) and g[5, 4] == pytest.approx(488.0)


@pytest.mark.parametrize("content, expected", [
    (b"", "empty file"),
    (b"hello, I am a text file" * 100, "not a RAW file"),
])
def test_not_raw(tmp_path, content, expected):
    p = tmp_path / "x.dng"
    p.write_bytes(content)
    with pytest.raises(UserError, match=expected):
        load_raw(p)


def test_truncated_raw(tmp_path):
    m = np.full((64, 64), 1000, np.uint16)
    write_dng(tmp_path / "a.dng", m, black_level=512, white_level=16383)
    data = (tmp_path / "a.dng").read_bytes()
    (tmp_path / "b.dng").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError) as e:
        load_raw(tmp_path / "b.dng")
    assert "b.dng" in str(e.value) and ("corrupt" in str(e.value) or "not a RAW" in str(e.value))


def test_missing(tmp_path):
    with pytest.raises(UserError, match="missing"):
        load_raw(tmp_path / "nope.dng")
