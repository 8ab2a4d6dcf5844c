"""Write a Bayer mosaic as a minimal, valid DNG that LibRaw (rawpy) reads back exactly.

Tags from the DNG 1.4 specification: a single full-resolution CFA IFD (PhotometricInterpretation
32803), CFARepeatPatternDim / CFAPattern (RGGB), BlackLevel, WhiteLevel, ColorMatrix1 with
CalibrationIlluminant1 = D65, AsShotNeutral, and the EXIF exposure time and ISO (calibrate checks
each shot's plan against them).
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from acquire.fileio import atomic_path

# XYZ (D65) -> camera RGB, a plausible matrix of a typical APS-C sensor (rows R, G, B).
DEFAULT_COLOR_MATRIX = ((0.6722, -0.0635, -0.0963), (-0.4287, 1.2460, 0.2028), (-0.0908, 0.2162, 0.5668))


def _rationals(values, *, signed: bool, denominator: int = 10000) -> list[int]:
    out = []
    for v in values:
        f = Fraction(float(v)).limit_denominator(denominator)
        if not signed and f < 0:
            raise ValueError("negative value in an unsigned rational tag")
        out += [f.numerator, f.denominator]
    return out


def write_dng(path: str | Path, mosaic: np.ndarray, *, black_level: int, white_level: int,
              as_shot_neutral=(1.0, 1.0, 1.0), color_matrix=DEFAULT_COLOR_MATRIX, exposure_s: float | None = None,
              iso: int | None = None, camera_model: str = "cdrf-lab simulated camera") -> Path:
    """Write ``mosaic`` (rows, cols) uint16, RGGB, as an uncompressed DNG, whole or not at all."""
    import tifffile

    mosaic = np.ascontiguousarray(mosaic, dtype=np.uint16)
    if mosaic.ndim != 2 or mosaic.shape[0] % 2 or mosaic.shape[1] % 2:
        raise ValueError(f"mosaic: expected an even-sized 2-D array, got shape {mosaic.shape}")
    cm = [v for row in color_matrix for v in row]
    tags = [
        (254, 4, 1, 0, True),                                   # NewSubfileType: main image
        (33421, 3, 2, (2, 2), True),                            # CFARepeatPatternDim
        (33422, 1, 4, (0, 1, 1, 2), True),                      # CFAPattern: R G / G B
        (50706, 1, 4, (1, 4, 0, 0), True),                      # DNGVersion
        (50707, 1, 4, (1, 1, 0, 0), True),                      # DNGBackwardVersion
        (50708, 2, 0, camera_model, True),                      # UniqueCameraModel
        (50714, 4, 1, int(black_level), True),                  # BlackLevel
        (50717, 4, 1, int(white_level), True),                  # WhiteLevel
        (50721, 10, 9, tuple(_rationals(cm, signed=True)), True),  # ColorMatrix1
        (50728, 5, 3, tuple(_rationals(as_shot_neutral, signed=False)), True),  # AsShotNeutral
        (50778, 3, 1, 21, True),                                # CalibrationIlluminant1: D65
        (271, 2, 0, "cdrf-lab", True),                          # Make
        (272, 2, 0, "simulated", True),                         # Model
    ]
    if exposure_s is not None:
        tags.append((33434, 5, 1, tuple(_rationals([exposure_s], signed=False, denominator=1000000)), True))
    if iso is not None:
        tags.append((_EXIF_PLACEHOLDER, 4, 1, 0, True))         # becomes ExifIFD (34665) below
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, mosaic, photometric=32803, planarconfig=1, compression=None,
                         extratags=tags, software="cdrf-lab", metadata=None)
        if iso is not None:
            _append_exif_ifd(tmp, iso=int(iso), exposure_s=exposure_s)
    return Path(path)


#: tifffile writes no ExifIFD tag itself; an unused code just below it keeps IFD0 sorted, then is renamed
_EXIF_PLACEHOLDER = 34664


def _append_exif_ifd(path: Path, *, iso: int, exposure_s: float | None) -> None:
    """Append an EXIF IFD (ISOSpeedRatings, ExposureTime) to a little-endian classic TIFF and point
    IFD0's placeholder tag, renamed ExifIFD (34665), at it. LibRaw reads the ISO of a DNG from the EXIF IFD only."""
    import struct

    with open(path, "r+b") as fh:
        head = fh.read(8)
        if head[:4] != b"II*\0":
            raise ValueError(f"{path}: expected a little-endian classic TIFF")
        ifd0 = struct.unpack("<I", head[4:8])[0]
        fh.seek(ifd0)
        (n,) = struct.unpack("<H", fh.read(2))
        entries = fh.read(12 * n)
        at = next(ifd0 + 2 + 12 * i for i in range(n)
                  if struct.unpack("<H", entries[12 * i:12 * i + 2])[0] == _EXIF_PLACEHOLDER)
        end = fh.seek(0, 2)
        end += end % 2                                          # IFDs start on a word boundary
        items = [(34855, 3, 1, struct.pack("<HH", min(iso, 65535), 0))]
        extra = b""
        if exposure_s is not None:
            num, den = _rationals([exposure_s], signed=False, denominator=1000000)
            extra = struct.pack("<II", num, den)
            items.insert(0, (33434, 5, 1, struct.pack("<I", end + 2 + 12 * 2 + 4)))
        ifd = struct.pack("<H", len(items)) + b"".join(struct.pack("<HHI", t, ty, c) + v for t, ty, c, v in items)
        fh.seek(end)
        fh.write(ifd + struct.pack("<I", 0) + extra)
        fh.seek(at)
        fh.write(struct.pack("<HHII", 34665, 4, 1, end))
