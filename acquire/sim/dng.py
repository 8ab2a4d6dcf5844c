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

from core.fileio import atomic_path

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


def _black_tags(black_level) -> list[tuple]:
    levels = np.atleast_1d(np.asarray(black_level, dtype=np.float64)).ravel()
    if levels.size == 1:
        return [(50714, 4, 1, int(levels[0]), True)]
    if levels.size != 4:
        raise ValueError(f"black_level: expected one level or four (a 2x2 tile), got {levels.size}")
    return [(50713, 3, 2, (2, 2), True), (50714, 4, 4, tuple(int(v) for v in levels), True)]


def write_dng(path: str | Path, mosaic: np.ndarray, *, black_level: int, white_level: int,
              as_shot_neutral=(1.0, 1.0, 1.0), color_matrix=DEFAULT_COLOR_MATRIX, exposure_s: float | None = None,
              iso: int | None = None, camera_model: str = "cdrf-lab simulated camera", cfa: str = "RGGB",
              masked_px: tuple[int, int] = (0, 0), linearization: np.ndarray | None = None) -> Path:
    """Write ``mosaic`` (rows, cols) uint16 as an uncompressed DNG, whole or not at all.

    ``cfa``: the 2x2 tile row by row (RGGB, BGGR, GRBG, GBRG). ``black_level``: one level, or four
    (one per photosite of the tile, row by row: BlackLevelRepeatDim 2x2, as real cameras write it).
    ``masked_px`` = (top, left): rows and columns of masked (optically black) photosites written
    before the image, at the black level, with ActiveArea naming the image; ``cfa`` is the tile at
    the image's corner (the file's CFAPattern, at the masked border's corner, is shifted to match).
    ``linearization``: a LinearizationTable (increasing uint16, the linear value of each stored
    code); ``mosaic`` holds linear values and each is stored as the code whose table value is the
    nearest above or equal (a companded file: LibRaw applies the table when it decodes).
    ``exposure_s`` and ``iso`` go into an EXIF block, as a camera writes them.
    """
    import tifffile

    mosaic = np.ascontiguousarray(mosaic, dtype=np.uint16)
    if mosaic.ndim != 2 or mosaic.shape[0] % 2 or mosaic.shape[1] % 2:
        raise ValueError(f"mosaic: expected an even-sized 2-D array, got shape {mosaic.shape}")
    top, left = (int(v) for v in masked_px)
    if top % 2 or left % 2 or top < 0 or left < 0:
        raise ValueError(f"masked_px: expected even margins >= 0 (whole CFA tiles), got {masked_px}")
    rows, cols = mosaic.shape
    if top or left:
        levels = np.atleast_1d(np.asarray(black_level, dtype=np.float64)).ravel()
        tile = np.broadcast_to(levels, (4,)).reshape(2, 2) if levels.size in (1, 4) else np.zeros((2, 2))
        full = np.tile(np.rint(tile).astype(np.uint16), ((rows + top) // 2 + 1, (cols + left) // 2 + 1))
        full = np.roll(full, (top, left), axis=(0, 1))[:rows + top, :cols + left].copy()
        full[top:, left:] = mosaic
        cfa = "".join(np.roll(np.array(list(cfa)).reshape(2, 2), (top, left), axis=(0, 1)).ravel())
        mosaic = np.ascontiguousarray(full)
    # the masked border holds the black level as linear values too: both are stored through the table
    lin_tags = []
    if linearization is not None:
        table = np.asarray(linearization, dtype=np.uint16)
        if table.ndim != 1 or table.size < 2 or np.any(np.diff(table.astype(np.int64)) <= 0):
            raise ValueError("linearization: expected an increasing 1-D table of uint16")
        mosaic = np.minimum(np.searchsorted(table, mosaic), table.size - 1).astype(np.uint16)
        lin_tags = [(50712, 3, int(table.size), tuple(int(v) for v in table), True)]
    cm = [v for row in color_matrix for v in row]
    tags = [
        (254, 4, 1, 0, True),                                   # NewSubfileType: main image
        (33421, 3, 2, (2, 2), True),                            # CFARepeatPatternDim
        (33422, 1, 4, tuple("RGB".index(c) for c in cfa), True),    # CFAPattern: 0 R, 1 G, 2 B
        (50706, 1, 4, (1, 4, 0, 0), True),                      # DNGVersion
        (50707, 1, 4, (1, 1, 0, 0), True),                      # DNGBackwardVersion
        (50708, 2, 0, camera_model, True),                      # UniqueCameraModel
        *_black_tags(black_level),                              # BlackLevel (and its repeat)
        (50717, 4, 1, int(white_level), True),                  # WhiteLevel
        (50721, 10, 9, tuple(_rationals(cm, signed=True)), True),  # ColorMatrix1
        (50728, 5, 3, tuple(_rationals(as_shot_neutral, signed=False)), True),  # AsShotNeutral
        (50778, 3, 1, 21, True),                                # CalibrationIlluminant1: D65
        *([(50829, 4, 4, (top, left, top + rows, left + cols), True)] if top or left else []),  # ActiveArea
        *lin_tags,                                              # LinearizationTable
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
