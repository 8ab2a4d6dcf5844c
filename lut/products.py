"""The LUT files of a calibration: build from a ``CalibrationResult`` and write every product whole.

This is where the ``calibrate`` command hands over from calibration (images to profiles) to the
LUT (profiles to tables to files); calibrate's own modules never import lut.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquire.fileio import atomic_path
from calibrate.outputs import write_summary
from calibrate.pipeline import CalibrationResult
from lut.build import BuiltLut, ProfileRow, build_lut
from lut.io import Lut, write_lut


@dataclass(frozen=True)
class Products:
    built: BuiltLut
    rows: list


def profile_rows(result: CalibrationResult) -> list[ProfileRow]:
    rows = []
    for s in sorted(result.spheres, key=lambda s: 1.0 / s.spec.radius_mm):
        p = s.profile
        rows.append(ProfileRow(kappa_per_mm=1.0 / s.spec.radius_mm, theta_deg=p.theta_deg, values=p.corrected,
                               stderr=p.stderr, measured=p.measured, theta_measured_deg=s.theta_measured_deg))
    return rows


def build_products(result: CalibrationResult, *, width: int = 181, height: int = 64,
                   kappa_max_per_mm: float = 0.07, method: str = "knot-aware") -> Products:
    rows = profile_rows(result)
    vf = {k: v for k, v in result.falloff.params.items()}
    built = build_lut(rows, width=width, height=height, kappa_max_per_mm=kappa_max_per_mm, method=method,
                      gray=result.options.channels == "gray", view_falloff=vf,
                      source={"session": result.session.name, "material": result.session.material})
    return Products(built=built, rows=rows)


def write_mask_png(mask: np.ndarray, path: Path) -> Path:
    """``lut_mask.png``: 8-bit gray, 0 measured, 128 filled, 255 extrapolated (same layout as the LUT)."""
    import cv2

    img = np.choose(mask, [0, 128, 255]).astype(np.uint8)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{path}: cannot write PNG")
    return Path(path)


def write_products(result: CalibrationResult, products: Products, out_dir: Path, *, half: bool = False) -> list[Path]:
    """Write summary.json, profiles.csv, lut.exr + lut.json, lut_sigma.exr, lut_mask.png into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    b = products.built
    files = write_summary(result, out_dir, lut_report=b.report)
    files.append(write_lut(b.lut, out_dir / "lut.exr", half=half))
    files.append(out_dir / "lut.json")
    sigma = Lut(values=b.sigma, u_axis="theta", kappa_min_per_mm=b.lut.kappa_min_per_mm,
                kappa_max_per_mm=b.lut.kappa_max_per_mm, view_falloff=b.lut.view_falloff,
                measured_kappa_per_mm=b.lut.measured_kappa_per_mm, source=b.lut.source,
                extra={"content": "standard error of lut.exr"})
    files.append(write_lut(sigma, out_dir / "lut_sigma.exr", half=half))
    files.append(write_mask_png(b.mask, out_dir / "lut_mask.png"))
    return files
