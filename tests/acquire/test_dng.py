"""Simulated DNGs read back through rawpy exactly: mosaic, levels, pattern, white balance."""
from __future__ import annotations

import numpy as np
import rawpy

from acquire.sim.dng import write_dng


def test_rawpy_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(3)
    mosaic = rng.integers(0, 16384, size=(120, 160), dtype=np.uint16)
    p = write_dng(tmp_path / "x.dng", mosaic, black_level=512, white_level=16383,
                  as_shot_neutral=(0.55, 1.0, 0.75), exposure_s=0.125)
    with rawpy.imread(str(p)) as raw:
        assert np.array_equal(raw.raw_image_visible, mosaic)
        assert list(raw.black_level_per_channel) == [512] * 4
        assert raw.white_level == 16383
        assert raw.raw_pattern.tolist() == [[0, 1], [3, 2]] and raw.color_desc == b"RGBG"
        wb = np.array(raw.camera_whitebalance[:3])
        assert wb / wb[1] == __import__("pytest").approx([1 / 0.55, 1.0, 1 / 0.75], rel=1e-3)
    assert not list(tmp_path.glob(".*part*"))           # no temporary file left behind
