"""The LUT files of a calibration: build from a ``CalibrationResult`` and write every product whole.

This is where the ``calibrate`` command hands over from calibration (images to profiles) to the
LUT (profiles to tables to files); calibrate's own modules never import lut.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.fileio import atomic_path
from calibrate.outputs import write_summary
from calibrate.pipeline import CalibrationResult
from lut.build import DEFAULT_METHOD, BuiltLut, ProfileRow, anchor_eta_from, build_lut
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
                               stderr=p.stderr, measured=p.measured, theta_measured_deg=s.theta_measured_deg,
                               modelled=p.modelled, model_stderr=p.model_stderr))
    for t in getattr(result, "tiles", ()):       # a flat tile: the kappa = 0 row, measured (the builder's anchor)
        p = t.profile
        rows.insert(0, ProfileRow(kappa_per_mm=0.0, theta_deg=p.theta_deg, values=p.corrected, stderr=p.stderr,
                                  measured=p.measured, theta_measured_deg=t.theta_measured_deg, modelled=p.modelled,
                                  model_stderr=p.model_stderr))
    return rows


def build_products(result: CalibrationResult, *, width: int = 181, height: int = 64,
                   kappa_max_per_mm: float = 0.07, method: str = DEFAULT_METHOD) -> Products:
    rows = profile_rows(result)
    vf = {k: v for k, v in result.falloff.params.items()}
    built = build_lut(rows, width=width, height=height, kappa_max_per_mm=kappa_max_per_mm, method=method,
                      gray=result.options.channels != "rgb", view_falloff=vf, anchor_eta=anchor_eta_from(vf),
                      source={"session": result.session.name, "material": result.session.material})
    if getattr(result, "tiles", None):
        built.report["notes"].append(f"kappa = 0: measured on tile {', '.join(t.id for t in result.tiles)} "
                                     "(the flat limit is not derived from the spheres)")
    return Products(built=built, rows=rows)


def write_mask_png(mask: np.ndarray, path: Path) -> Path:
    """``lut_mask.png``: 8-bit gray, 0 measured, 128 filled, 255 extrapolated, 64 measured only obliquely
    (the value rests on the view model); same layout as the LUT."""
    import cv2

    img = np.choose(mask, [0, 128, 255, 64]).astype(np.uint8)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{path}: cannot write PNG")
    return Path(path)


def sigma_lut(built: BuiltLut) -> Lut:
    """``lut_sigma.exr``'s table: the per-cell standard error in the layout of ``built.lut``."""
    b = built.lut
    return Lut(values=built.sigma, u_axis=b.u_axis, theta_min_deg=b.theta_min_deg, theta_max_deg=b.theta_max_deg,
               kappa_min_per_mm=b.kappa_min_per_mm, kappa_max_per_mm=b.kappa_max_per_mm,
               view_falloff=b.view_falloff, measured_kappa_per_mm=b.measured_kappa_per_mm,
               scene_scale_mm_per_unit=b.scene_scale_mm_per_unit, source=b.source,
               extra={"content": "standard error of lut.exr"})


def write_lut_files(built: BuiltLut, out_dir: Path, *, half: bool = False) -> list[Path]:
    """Write lut.exr + lut.json, lut_sigma.exr (+ its json) and lut_mask.png into ``out_dir``, each whole."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [write_lut(built.lut, out_dir / "lut.exr", half=half), out_dir / "lut.json"]
    files.append(write_lut(sigma_lut(built), out_dir / "lut_sigma.exr", half=half))
    files.append(write_mask_png(built.mask, out_dir / "lut_mask.png"))
    return files


def write_products(result: CalibrationResult, products: Products, out_dir: Path, *, half: bool = False) -> list[Path]:
    """Write summary.json, profiles.csv, lut.exr + lut.json, lut_sigma.exr, lut_mask.png into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = write_summary(result, out_dir, lut_report=products.built.report)
    files += write_lut_files(products.built, out_dir, half=half)
    return files


# --------------------------------------------------------------------------- rebuild (lut build)
@dataclass(frozen=True)
class Rebuild:
    """What :func:`rebuild_from_calibration` did: the LUT, how its size was chosen, the method comparison."""
    built: BuiltLut
    calibration: object
    size_choice: object | None
    comparison: dict
    files: list


def rebuild_from_calibration(calib_dir, out_dir, *, size: tuple[int, int] | None = None,
                             max_error: float | None = None, method: str = DEFAULT_METHOD,
                             kappa_max_per_mm: float = 0.07, channels: str | None = None,
                             half: bool = False) -> Rebuild:
    """Rebuild the LUT from ``calib_dir``'s summary.json + profiles.csv and write it into ``out_dir``.

    The size is ``size`` (width, height), or the smallest whose bilinear reconstruction stays within
    ``max_error`` of the full-resolution table (:func:`lut.resolution.choose_size`), or 181 x 64.
    Writes lut.exr + lut.json, lut_sigma.exr, lut_mask.png and build_report.json (the size search
    and what every interpolation method changes against ``knot-aware``).
    """
    from core.errors import UserError
    from core.fileio import write_json_atomic
    from lut.build import anchor_eta_from, compare_methods, lut_function
    from lut.calibration import read_calibration
    from lut.resolution import FULL_SIZE, choose_size

    cal = read_calibration(calib_dir, channels=channels)
    gray = cal.channels == "gray"
    choice = None
    if max_error is not None:
        f = lut_function(cal.rows, method=method, gray=gray, anchor_eta=anchor_eta_from(cal.view_falloff))
        try:
            choice = choose_size(lambda w, h: f.grid(w, h, kappa_max_per_mm=kappa_max_per_mm), max_error=max_error,
                                 full_size=FULL_SIZE, quantize="float16" if half else None)
        except ValueError as exc:
            raise UserError("--max-error", str(exc).removeprefix("max_error: "),
                            hint="ask for a larger error, or drop --half") from None
        size = (choice.width, choice.height)
    width, height = size or (181, 64)
    kw = dict(width=width, height=height, kappa_max_per_mm=kappa_max_per_mm, gray=gray,
              anchor_eta=anchor_eta_from(cal.view_falloff))
    built = build_lut(cal.rows, method=method, view_falloff=cal.view_falloff, source=cal.source, **kw)
    comparison = compare_methods(cal.rows, **kw)
    files = write_lut_files(built, out_dir, half=half)
    import os
    # the calibration folder relative to the output (never a local absolute path: the pair may move together)
    report = {"format": "cdrf-lut-build/1",
              "calibration": os.path.relpath(Path(calib_dir).resolve(), Path(out_dir).resolve()),
              "channels": cal.channels,
              "size": [width, height], "report": built.report, "methods_vs_knot_aware": comparison}
    if choice is not None:
        report["size_search"] = {"max_error": choice.limit, "achieved": choice.max_error,
                                 "full_size": [choice.full_width, choice.full_height],
                                 "quantize": "float16" if half else None}
    write_json_atomic(Path(out_dir) / "build_report.json", report)
    files.append(Path(out_dir) / "build_report.json")
    return Rebuild(built=built, calibration=cal, size_choice=choice, comparison=comparison, files=files)
