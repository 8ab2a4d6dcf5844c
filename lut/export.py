"""``lut export``: a LUT as engine files, resampled to the axis, range and size asked for.

Writes into one folder, each file whole or not at all (the writers: :mod:`lut.writers`):

- ``lut.exr`` + ``lut.json`` exactly as docs/FORMATS.md section 7 (FLOAT, or HALF with ``half``);
- ``lut_sigma.exr`` (+ json) and ``lut_mask.png`` when they lie beside the input;
- ``lut.png`` (16-bit, linear, ``png16``) and ``lut.csv`` (one line per texel, ``csv``);
- ``lut.glsl`` and ``lut.hlsl`` from :mod:`lut.shaders` (the one source of shader code);
- ``lut_fit.json`` (the analytic fit, and for Unity the Burley diffusion profile) and
  ``IMPORT.md``: the preset's import settings, the axes, the fits with their errors.

Resampling (core, :func:`resample_lut`) reads the input exactly as a shader would
(:func:`lut.io.sample_lut`: texel centres, bilinear, clamp to edge) at the new texel centres.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.engine_profiles import EngineProfile
from core.errors import UserError
from core.fileio import write_json_atomic, write_text_atomic
from lut import fits, shaders
from lut.io import Lut, read_lut, sample_lut, u_from_theta, v_from_kappa, write_lut
from lut.presets import preset as get_preset
from lut.resolution import choose_size
from lut.scene import load_scene_curvature, scene_kappa_range
from lut.writers import (EXPORT_FILE_NAMES, MANIFEST, import_notes, lut_csv_text, mask_states, ndotl_error_text,
                         project_docs, read_manifest_names, remove_stale, unity_hlsl, write_manifest, write_mask_png,
                         write_png16)

# --------------------------------------------------------------------------- core
#: Error the scene-aware export keeps when none is asked for: half an 8-bit step.
DEFAULT_SCENE_ERROR = 0.5 / 255.0
#: lut.json keys this module writes itself (dropped from the input before writing anew).
_OWN_KEYS = ("companions", "export")


def target_lut(src: Lut, *, u_axis: str | None = None, kappa_range=None, width: int | None = None,
               height: int | None = None, scene_scale_mm_per_unit: float | None = None) -> Lut:
    """An all-zero LUT with ``src``'s metadata on the asked grid (the axes of :func:`resample_lut`)."""
    u_axis = u_axis or src.u_axis
    a, b = kappa_range if kappa_range is not None else (src.kappa_min_per_mm, src.kappa_max_per_mm)
    w = int(width or src.width)
    h = int(height or src.height)
    theta = (src.theta_min_deg, src.theta_max_deg) if (u_axis == "theta" and src.u_axis == "theta") else (0.0, 180.0)
    return Lut(values=np.zeros((h, w, 3), np.float32), u_axis=u_axis, theta_min_deg=theta[0], theta_max_deg=theta[1],
               kappa_min_per_mm=float(a), kappa_max_per_mm=float(b), view_falloff=dict(src.view_falloff),
               measured_kappa_per_mm=tuple(src.measured_kappa_per_mm),
               scene_scale_mm_per_unit=float(scene_scale_mm_per_unit or src.scene_scale_mm_per_unit),
               source=dict(src.source), extra={k: v for k, v in src.extra.items() if k not in _OWN_KEYS})


def _same_grid(a: Lut, b: Lut) -> bool:
    return (a.width, a.height, a.u_axis, a.kappa_min_per_mm, a.kappa_max_per_mm) == \
        (b.width, b.height, b.u_axis, b.kappa_min_per_mm, b.kappa_max_per_mm) and \
        (a.u_axis == "ndotl" or (a.theta_min_deg, a.theta_max_deg) == (b.theta_min_deg, b.theta_max_deg))


def resample_values(src_values: np.ndarray, src: Lut, grid: Lut) -> np.ndarray:
    """``src_values`` (on ``src``'s grid) read by the shader lookup at ``grid``'s texel centres, (H, W, 3)."""
    if _same_grid(src, grid):
        return np.asarray(src_values, dtype=np.float32).copy()
    carrier = replace(src, values=np.asarray(src_values, dtype=np.float32))
    theta = grid.theta_centres_rad()[None, :]
    kappa = grid.kappa_centres_per_mm()[:, None]
    return sample_lut(carrier, kappa, theta).astype(np.float32)


def resample_lut(src: Lut, **grid) -> Lut:
    """``src`` on a new grid (see :func:`target_lut` for the keywords), read as a shader reads it.

    On the same grid the values are copied exactly.

    Examples
    --------
    >>> import numpy as np
    >>> src = Lut(values=np.ones((4, 8, 3), np.float32))
    >>> resample_lut(src, u_axis="ndotl", width=5, height=2).values.shape
    (2, 5, 3)
    """
    out = target_lut(src, **grid)
    return replace(out, values=resample_values(src.values, src, out))


def resample_mask(mask: np.ndarray, src: Lut, grid: Lut) -> np.ndarray:
    """The mask (H, W) uint8 at ``grid``'s texel centres: the nearest ``src`` texel (no blending)."""
    u = np.clip(u_from_theta(src, grid.theta_centres_rad()), 0.0, 1.0)
    v = np.clip(v_from_kappa(src, grid.kappa_centres_per_mm()), 0.0, 1.0)
    i = np.clip(np.floor(u * src.width).astype(int), 0, src.width - 1)
    j = np.clip(np.floor(v * src.height).astype(int), 0, src.height - 1)
    return np.asarray(mask)[np.ix_(j, i)].astype(np.uint8)


def png16_full_scale(values: np.ndarray) -> float:
    """The value stored as 65535 in the 16-bit PNG: 1, or the largest value rounded up to 1/16."""
    top = float(np.max(values)) if np.size(values) else 0.0
    return 1.0 if top <= 1.0 else math.ceil(top * 16.0) / 16.0


# --------------------------------------------------------------------------- orchestration
@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_lut` wrote and decided."""
    lut: Lut
    files: list
    size_choice: object | None = None
    scene: object | None = None
    analytic: object | None = None
    burley: object | None = None
    warnings: list = field(default_factory=list)
    removed: list = field(default_factory=list)
    ndotl_error: tuple | None = None


#: The N.L axis' loss is a warning from this many 8-bit steps (it is always in IMPORT.md).
NDOTL_NOTE_STEPS = 0.5


def ndotl_axis_error(src: Lut, out: Lut) -> tuple[float, float]:
    """How far ``out`` (an N.L axis) read by the shader strays from ``src`` (a theta axis) read the same way.

    Both are read at ``out``'s row centres (so only the u axis differs) and at theta every 0.1 deg;
    returns (the largest difference over channels, the N.L where it is).
    """
    theta = np.radians(np.linspace(0.0, 180.0, 1801))[None, :]
    kappa = out.kappa_centres_per_mm()[:, None]
    err = np.abs(sample_lut(out, kappa, theta) - sample_lut(src, kappa, theta)).max(axis=-1)
    j, i = np.unravel_index(int(np.argmax(err)), err.shape)
    return float(err[j, i]), float(np.cos(theta[0, i]))


def export_lut(lut_path, out_dir, *, half: bool = False, u_axis: str | None = None, png16: bool = False,
               csv: bool = False, preset: str = "raw", kappa_range=None, scene=(),
               scene_scale_mm_per_unit: float | None = None, max_error: float | None = None,
               size: tuple[int, int] | None = None, on_size_tried=None) -> ExportResult:
    """Read ``lut_path`` (and its sigma and mask beside it), resample, and write every file into ``out_dir``.

    Size: ``size``; else the smallest within ``max_error`` of the input as read by a shader (for
    ``scene``, ``max_error`` defaults to half an 8-bit step); else the input's size.
    ``on_size_tried()`` is called for every size the search tries (a progress hook).

    Raises
    ------
    UserError
        Unreadable input, a bad range or scale, an error below what the storage allows, unwritable output.
    """
    lut_path, out_dir = Path(lut_path), Path(out_dir)
    on_size_tried = on_size_tried or (lambda: None)
    src = read_lut(lut_path)
    try:
        p = get_preset(preset)
    except ValueError as exc:
        raise UserError("--preset", str(exc).removeprefix("preset: ")) from None
    u_axis = u_axis or p.u_axis or src.u_axis
    warnings = []
    scale = float(scene_scale_mm_per_unit) if scene_scale_mm_per_unit is not None else p.scene_scale_mm_per_unit
    scene_range = None
    if scene:
        if kappa_range is not None:
            raise UserError("--scene", "choose the kappa range from the scene or give --kappa-range, not both")
        if scene_scale_mm_per_unit is None and p.name == "raw":
            raise UserError("--scene", "needs --scene-scale-mm-per-unit with --preset raw (millimetres per mesh "
                            "unit: 1000 for metres, 10 for centimetres, 1 for millimetres)",
                            hint="or name the engine: --preset unreal (cm), unity or godot (m)")
        meshes = load_scene_curvature(scene, scale_mm_per_unit=scale)
        for m in meshes:
            warnings += [f"{m.name}: {w}" for w in m.warnings]
        measured_top = max(src.measured_kappa_per_mm) if src.measured_kappa_per_mm else src.kappa_max_per_mm
        measured_bottom = min(src.measured_kappa_per_mm) if src.measured_kappa_per_mm else src.kappa_min_per_mm
        scene_range = scene_kappa_range(meshes, lut_kappa_min_per_mm=src.kappa_min_per_mm,
                                        lut_kappa_max_per_mm=src.kappa_max_per_mm, measured_max_per_mm=measured_top,
                                        measured_min_per_mm=measured_bottom)
        warnings += scene_range.warnings
        kappa_range = (scene_range.kappa_min_per_mm, scene_range.kappa_max_per_mm)
        if max_error is None and size is None:
            max_error = DEFAULT_SCENE_ERROR
    if kappa_range is not None:
        a, b = (float(v) for v in kappa_range)
        if not (math.isfinite(a) and math.isfinite(b) and b > a >= 0):
            raise UserError("--kappa-range", f"expected 0 <= A < B, got {a:g} {b:g}")
        if a < src.kappa_min_per_mm or b > src.kappa_max_per_mm:
            warnings.append(f"--kappa-range {a:g}..{b:g} /mm reaches past {lut_path}'s {src.kappa_min_per_mm:g}.."
                            f"{src.kappa_max_per_mm:g} /mm: those rows repeat the LUT's edge row")
        kappa_range = (a, b)
    grid_kw = dict(u_axis=u_axis, kappa_range=kappa_range, scene_scale_mm_per_unit=scale)
    choice = None
    if size is None and max_error is not None:
        def table(w, h):
            on_size_tried()
            g = target_lut(src, width=w, height=h, **grid_kw)
            return resample_values(src.values, src, g)
        full = (max(720, 4 * src.width), max(280, 4 * src.height))
        probe = target_lut(src, width=src.width, height=src.height, **grid_kw)
        same_u = probe.u_axis == src.u_axis and (src.u_axis == "ndotl" or (probe.theta_min_deg, probe.theta_max_deg)
                                                 == (src.theta_min_deg, src.theta_max_deg))
        same_v = (probe.kappa_min_per_mm, probe.kappa_max_per_mm) == (src.kappa_min_per_mm, src.kappa_max_per_mm)
        try:
            choice = choose_size(table, max_error=max_error, full_size=full, quantize="float16" if half else None,
                                 widths=(src.width,) if same_u else (), heights=(src.height,) if same_v else ())
        except ValueError as exc:
            raise UserError("--max-error", str(exc).removeprefix("max_error: "),
                            hint="ask for a larger error, or drop --half") from None
        size = (choice.width, choice.height)
    width, height = size or (None, None)
    out = resample_lut(src, width=width, height=height, **grid_kw)
    out = replace(out, source={**out.source, "exported_from": lut_path.name, "preset": p.name})
    # the fits (on the exported table: the range the target uses)
    mask_path = lut_path.with_name("lut_mask.png")
    sigma_path = lut_path.with_name("lut_sigma.exr")
    mask = resample_mask(_read_mask(mask_path, src), src, out) if mask_path.is_file() else None
    measured = None if mask is None else mask < 64
    analytic = fits.fit_analytic(out, report_mask=measured)
    burley = fits.fit_burley(out, report_mask=measured) if p.name == "unity" else None
    medium, medium_ld = _medium_profile(lut_path, warnings)
    out_dir.mkdir(parents=True, exist_ok=True)
    files, companions = [], {}
    png_scale = png16_full_scale(out.values) if png16 else None
    names = ["lut.exr", "lut.json"]
    if sigma_path.is_file():
        names += ["lut_sigma.exr", "lut_sigma.json"]
        companions["sigma"] = "lut_sigma.exr"
    if mask_path.is_file():
        names.append("lut_mask.png")
        companions["mask"] = "lut_mask.png"
    if png16:
        names.append("lut.png")
        companions["png16"] = {"file": "lut.png", "full_scale": png_scale}
    if csv:
        names.append("lut.csv")
        companions["csv"] = "lut.csv"
    docs, missing = project_docs()
    if missing:
        warnings.append(f"{', '.join(missing)} not found beside the package (an installed copy without docs/): "
                        "the export's IMPORT.md names the format but cannot carry its spec")
    names += ["lut.glsl", "lut.hlsl", "lut_fit.json", *docs, "IMPORT.md", MANIFEST]
    companions.update({"glsl": "lut.glsl", "hlsl": "lut.hlsl", "fit": "lut_fit.json", "notes": "IMPORT.md",
                       "manifest": MANIFEST})
    companions.update({k: n for k, n in (("format_spec", "FORMATS.md"), ("method", "METHOD.md")) if n in docs})
    had_manifest = (out_dir / MANIFEST).is_file()
    previous = read_manifest_names(out_dir, warnings)
    axis_error = ndotl_axis_error(src, out) if out.u_axis == "ndotl" and src.u_axis == "theta" else None
    if axis_error is not None and axis_error[0] * 255.0 >= NDOTL_NOTE_STEPS:
        warnings.append(ndotl_error_text(axis_error))
    export_meta = {"preset": p.name, "from": lut_path.name}
    if choice is not None:
        export_meta["max_error"] = choice.limit
        export_meta["reconstruction_error"] = choice.max_error
    if scene_range is not None:
        export_meta["scene"] = {"meshes": [Path(m["name"]).name for m in scene_range.per_mesh],
                                "scene_scale_mm_per_unit": scale,
                                "area_below_fraction": scene_range.below_fraction,
                                "area_above_fraction": scene_range.above_fraction,
                                "measured_kappa_range_per_mm": [scene_range.measured_min_per_mm,
                                                                scene_range.measured_max_per_mm],
                                "area_above_measured_fraction": scene_range.above_measured_fraction,
                                "area_below_measured_fraction": scene_range.below_measured_fraction,
                                "per_mesh": [{"name": Path(m["name"]).name, "area_mm2": m["area_mm2"],
                                              "above_measured_fraction": m["beyond_measured"],
                                              "below_measured_fraction": m["below_measured"]}
                                             for m in scene_range.per_mesh]}
    out = replace(out, extra={**out.extra, "companions": companions, "export": export_meta})
    try:
        files.append(write_lut(out, out_dir / "lut.exr", half=half))
        files.append(out_dir / "lut.json")
        if sigma_path.is_file():
            sig_src = read_lut(sigma_path)
            sig = replace(out, values=resample_values(sig_src.values, sig_src, out),
                          extra={"content": "standard error of lut.exr"})
            files.append(write_lut(sig, out_dir / "lut_sigma.exr", half=half))
            files.append(out_dir / "lut_sigma.json")
        if mask_path.is_file():
            files.append(write_mask_png(mask_states(mask), out_dir / "lut_mask.png"))
        if png16:
            files.append(write_png16(out, out_dir / "lut.png", full_scale=png_scale))
        if csv:
            write_text_atomic(out_dir / "lut.csv", lut_csv_text(out))
            files.append(out_dir / "lut.csv")
        unit = p.unit_name if scale == p.scene_scale_mm_per_unit else None
        glsl = shaders.glsl_snippet(out, unit=unit) + "\n" + analytic.shader("glsl") + shaders.fit_shade_lines("glsl")
        hlsl = shaders.hlsl_snippet(out, unit=unit)
        hlsl = ((unity_hlsl(hlsl) if p.v_origin == "bottom" else hlsl) + "\n" + analytic.shader("hlsl")
                + shaders.fit_shade_lines("hlsl"))
        write_text_atomic(out_dir / "lut.glsl", glsl)
        write_text_atomic(out_dir / "lut.hlsl", hlsl)
        files += [out_dir / "lut.glsl", out_dir / "lut.hlsl"]
        fit_doc = {"format": "cdrf-lut-fit/1", "formula": fits.ANALYTIC_FORMULA,
                   "coefficient_names": list(fits.ANALYTIC_COEFFICIENTS),
                   "analytic": {"coefficients": {c: list(v) for c, v in zip("RGB", analytic.coefficients)},
                                "kappa_top_per_mm": analytic.kappa_top_per_mm,
                                "max_error": list(analytic.max_error), "rms_error": list(analytic.rms_error)}}
        if burley is not None:
            fit_doc["burley"] = {**burley.hdrp(scale), "max_error": list(burley.max_error),
                                 "rms_error": list(burley.rms_error), "kappa_top_per_mm": burley.kappa_top_per_mm}
        write_json_atomic(out_dir / "lut_fit.json", fit_doc)
        files.append(out_dir / "lut_fit.json")
        for name, text in docs.items():
            write_text_atomic(out_dir / name, text)
            files.append(out_dir / name)
        text = import_notes(out, p, files=[out_dir / n for n in names], analytic=analytic, burley=burley,
                            scene=scene_range, size_choice=choice, png16_scale=png_scale, half=half,
                            ndotl_error=axis_error, docs=tuple(docs), medium=medium, diffusion_length_mm=medium_ld)
        write_text_atomic(out_dir / "IMPORT.md", text)
        files.append(out_dir / "IMPORT.md")
        removed = remove_stale(out_dir, previous, {f.name for f in files})
        if not had_manifest:
            left = [n for n in EXPORT_FILE_NAMES if n not in {f.name for f in files} and (out_dir / n).is_file()]
            if left:
                warnings.append(f"{out_dir}: {', '.join(left)} left as they are: no manifest.json says an export "
                                "wrote them (an export of an older version?); delete them if they are stale")
        files.append(write_manifest(out_dir, files, preset=p.name))
    except OSError as exc:
        raise UserError(str(out_dir), f"cannot write ({exc.strerror or exc})",
                        hint="check that the folder is writable and has space") from None
    return ExportResult(lut=out, files=files, size_choice=choice, scene=scene_range, analytic=analytic,
                        burley=burley, warnings=warnings, removed=removed, ndotl_error=axis_error)


def _medium_profile(lut_path: Path, warnings: list):
    """The engine profile of the material fitted to the spheres, and its diffusion length per channel, from
    the LUT's folder: summary.json's ``material`` (``calibrate --material``) or, in a ``lut build --material``
    folder, build_report.json's (``material.engine_profiles.medium``); (None, None) without one. An
    unreadable one is a warning, not a failure: the LUT is exported anyway."""
    for path in (lut_path.with_name("summary.json"), lut_path.with_name("build_report.json")):
        if not path.is_file():
            continue
        try:
            mat = json.loads(path.read_text(encoding="utf-8")).get("material") or {}
            doc = (mat.get("engine_profiles") or {}).get("medium")
            if doc is None:
                continue
            ld = {ch: float(v["value"]) for ch, v in (mat.get("diffusion_length_mm") or {}).items()}
            return EngineProfile.from_summary(doc), ld
        except (OSError, ValueError, AttributeError, TypeError, KeyError, UnicodeDecodeError) as exc:
            warnings.append(f"{path}: material.engine_profiles not read ({exc}); IMPORT.md leaves the profile "
                            "from the fitted material out")
            return None, None
    return None, None


def _read_mask(path: Path, src: Lut) -> np.ndarray:
    """``lut_mask.png`` as 0 measured / 128 filled / 255 extrapolated gray, checked against the LUT's size."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise UserError(str(path), "not a readable PNG")
    if img.shape != (src.height, src.width):
        raise UserError(str(path), f"{img.shape[1]}x{img.shape[0]} but the LUT is {src.width}x{src.height}")
    return img
