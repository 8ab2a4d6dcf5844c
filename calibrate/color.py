"""Colour of white-balanced camera RGB: CIE XYZ, luminance Y and chromaticity xy (core).

Where LibRaw knows the camera, its XYZ -> camera matrix is inverted (camera values are first
divided by the white-balance multipliers, back to raw camera space). Otherwise the white-balanced
camera RGB is read as linear sRGB primaries (colour-science's sRGB matrix), an approximation that
keeps the white point right: a neutral (illuminant-coloured) reflection maps to D65's xy either way.
"""
from __future__ import annotations

import numpy as np


def colour_science():
    """Import colour-science lazily, undoing its one global side effect.

    ``import colour`` switches numpy to its 1.13 print style for the whole process
    (``np.set_printoptions(legacy="1.13")``), which changes how every array prints afterwards;
    the options in force before the import are restored.
    """
    opts = np.get_printoptions()
    import colour
    np.set_printoptions(**opts)
    return colour


def camera_to_xyz_matrix(color_matrix: np.ndarray, wb: np.ndarray) -> np.ndarray:
    """3x3 matrix taking white-balanced camera RGB to CIE XYZ (Y of the white point = 1)."""
    colour = colour_science()
    srgb = colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ
    cm = np.asarray(color_matrix, dtype=np.float64)
    if cm.shape == (3, 3) and np.any(cm) and abs(np.linalg.det(cm)) > 1e-12:
        m = np.linalg.inv(cm) @ np.diag(1.0 / np.asarray(wb, dtype=np.float64))
        white = m @ np.ones(3)
        return m / white[1]
    return np.asarray(srgb, dtype=np.float64)


def luminance(rgb: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """CIE Y (..., 1) of white-balanced camera RGB (..., 3) (per-pixel work in numpy: colour is slow on images)."""
    return (np.asarray(rgb, dtype=np.float64) @ np.asarray(matrix)[1])[..., None]


def chromaticity(rgb, matrix: np.ndarray) -> np.ndarray:
    """CIE xy of a few white-balanced camera RGB triplets, via colour-science's XYZ_to_xy."""
    colour = colour_science()
    xyz = np.asarray(rgb, dtype=np.float64) @ np.asarray(matrix).T
    return np.asarray(colour.XYZ_to_xy(xyz))


def d65_xy() -> np.ndarray:
    colour = colour_science()
    return np.asarray(colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"], dtype=np.float64)
