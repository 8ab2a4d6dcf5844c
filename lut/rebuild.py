"""``lut build``'s work: the LUT rebuilt from a calib folder (summary.json + profiles.csv), without the
photographs, at a given size or the smallest within an error, with what each interpolation method
across curvature changes (build_report.json)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from core.errors import UserError
from core.fileio import write_json_atomic
from lut.build import (DEFAULT_METHOD, BuiltLut, anchor_eta_from, build_lut, compare_methods, default_size,
                       lut_function)
from lut.calibration import read_calibration
from lut.resolution import FULL_SIZE, choose_size
from lut.writers import write_lut_files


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
                             half: bool = False, extend=None) -> Rebuild:
    """Rebuild the LUT from ``calib_dir``'s summary.json + profiles.csv and write it into ``out_dir``.

    The size is ``size`` (width, height), or the smallest whose bilinear reconstruction stays within
    ``max_error`` of the full-resolution table (:func:`lut.resolution.choose_size`), or
    :func:`lut.build.default_size` (181 x 64 per 0.07 /mm of kappa range).
    Writes lut.exr + lut.json, lut_sigma.exr, lut_mask.png and build_report.json (the size search
    and what every interpolation method changes against ``knot-aware``).

    ``extend``: optional ``extend(built, calibration) -> (BuiltLut, dict)``, applied to the built LUT before
    it is written (``lut build --material``: the rows above the spheres from the fitted material, composed
    in app/lut_cli.py; the size search and the method comparison are of the table without it); its dict
    goes into build_report.json beside the rest (``material``: what calibrate --material writes into
    summary.json, so that ``lut export`` finds the fitted medium's engine profiles in either folder).
    """
    cal = read_calibration(calib_dir, channels=channels)
    gray = cal.channels == "gray"
    choice = None
    if max_error is not None:
        f = lut_function(cal.rows, method=method, gray=gray, anchor_eta=anchor_eta_from(cal.view_falloff),
                         flat_shape=cal.flat_shape)
        try:
            choice = choose_size(lambda w, h: f.grid(w, h, kappa_max_per_mm=kappa_max_per_mm), max_error=max_error,
                                 full_size=FULL_SIZE, quantize="float16" if half else None)
        except ValueError as exc:
            raise UserError("--max-error", str(exc).removeprefix("max_error: "),
                            hint="ask for a larger error, or drop --half") from None
        size = (choice.width, choice.height)
    width, height = size or default_size(kappa_max_per_mm)
    kw = dict(width=width, height=height, kappa_max_per_mm=kappa_max_per_mm, gray=gray,
              anchor_eta=anchor_eta_from(cal.view_falloff), flat_shape=cal.flat_shape)
    built = build_lut(cal.rows, method=method, view_falloff=cal.view_falloff, source=cal.source, **kw)
    extra: dict = {}
    if extend is not None:
        built, extra = extend(built, cal)
    comparison = compare_methods(cal.rows, **kw)
    files = write_lut_files(built, out_dir, half=half)
    # the calibration folder relative to the output (never a local absolute path: the pair may move together)
    report = {"format": "cdrf-lut-build/1",
              "calibration": os.path.relpath(Path(calib_dir).resolve(), Path(out_dir).resolve()),
              "channels": cal.channels,
              "size": [width, height], "report": built.report, "methods_vs_knot_aware": comparison, **extra}
    if choice is not None:
        report["size_search"] = {"max_error": choice.limit, "achieved": choice.max_error,
                                 "full_size": [choice.full_width, choice.full_height],
                                 "quantize": "float16" if half else None}
    write_json_atomic(Path(out_dir) / "build_report.json", report)
    files.append(Path(out_dir) / "build_report.json")
    return Rebuild(built=built, calibration=cal, size_choice=choice, comparison=comparison, files=files)
