"""``lut export``: a LUT as engine files, resampled to the axis, range and size asked for.

Writes into one folder, each file whole or not at all (:func:`core.fileio.atomic_path`):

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

import argparse
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core import SOFTWARE
from core.errors import UserError, run_cli
from lut.io import Lut

#: Error the scene-aware export keeps when none is asked for: half an 8-bit step.
DEFAULT_SCENE_ERROR = 0.5 / 255.0
#: lut.json keys this module writes itself (dropped from the input before writing anew).
_OWN_KEYS = ("companions", "export")


# --------------------------------------------------------------------------- core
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
    from lut.io import sample_lut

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
    from lut.io import u_from_theta, v_from_kappa

    u = np.clip(u_from_theta(src, grid.theta_centres_rad()), 0.0, 1.0)
    v = np.clip(v_from_kappa(src, grid.kappa_centres_per_mm()), 0.0, 1.0)
    i = np.clip(np.floor(u * src.width).astype(int), 0, src.width - 1)
    j = np.clip(np.floor(v * src.height).astype(int), 0, src.height - 1)
    return np.asarray(mask)[np.ix_(j, i)].astype(np.uint8)


def png16_full_scale(values: np.ndarray) -> float:
    """The value stored as 65535 in the 16-bit PNG: 1, or the largest value rounded up to 1/16."""
    top = float(np.max(values)) if np.size(values) else 0.0
    return 1.0 if top <= 1.0 else math.ceil(top * 16.0) / 16.0


# --------------------------------------------------------------------------- writers (IO)
#: PNG chunks that tag an image linear: gAMA = 1.0 (PNG 1.2: 100000 / 100000) and cICP (PNG third
#: edition: BT.709 primaries 1, linear transfer 8, identity matrix 0, full range 1).
PNG_LINEAR_CHUNKS = ((b"gAMA", (100000).to_bytes(4, "big")), (b"cICP", bytes([1, 8, 0, 1])))


def png_chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC-32 of type + data."""
    import zlib

    return len(data).to_bytes(4, "big") + kind + data + (zlib.crc32(kind + data) & 0xFFFFFFFF).to_bytes(4, "big")


def tag_png_linear(png: bytes) -> bytes:
    """``png`` with :data:`PNG_LINEAR_CHUNKS` right after IHDR (before any PLTE or IDAT, as both must be),
    and any sRGB, iCCP, gAMA or cICP chunk it had dropped.

    Raises
    ------
    ValueError
        Not a PNG beginning with IHDR.
    """
    sig = b"\x89PNG\r\n\x1a\n"
    if not png.startswith(sig) or png[12:16] != b"IHDR":
        raise ValueError("png: expected a PNG stream starting with IHDR")
    pos, chunks = len(sig), []
    while pos < len(png):
        n = int.from_bytes(png[pos:pos + 4], "big")
        chunks.append((png[pos + 4:pos + 8], png[pos:pos + 12 + n]))
        pos += 12 + n
    drop = {b"sRGB", b"iCCP", b"gAMA", b"cICP"}
    out = [sig, chunks[0][1]] + [png_chunk(k, d) for k, d in PNG_LINEAR_CHUNKS]
    out += [raw for kind, raw in chunks[1:] if kind not in drop]
    return b"".join(out)


def write_png16(lut: Lut, path, *, full_scale: float) -> Path:
    """``lut.png``: 16-bit RGB, linear, value * 65535 / full_scale, row 0 = kappa_min at the top,
    tagged linear (:func:`tag_png_linear`)."""
    import cv2

    from core.fileio import write_bytes_atomic

    q = np.clip(np.rint(lut.values.astype(np.float64) / full_scale * 65535.0), 0, 65535).astype(np.uint16)
    bgr = np.ascontiguousarray(q[:, :, ::-1])          # OpenCV's channel order, swapped here only
    ok, data = cv2.imencode(".png", bgr)
    if not ok:
        raise OSError(f"{path}: cannot encode PNG")
    write_bytes_atomic(path, tag_png_linear(data.tobytes()))
    return Path(path)


def lut_csv_text(lut: Lut) -> str:
    """``lut.csv``: one line per texel (row-major from row 0), with its kappa, theta, N.L and R, G, B."""
    import io

    kappa = lut.kappa_centres_per_mm()
    theta = np.degrees(lut.theta_centres_rad())
    ndotl = np.cos(lut.theta_centres_rad())
    u, v = lut.u_centres(), lut.v_centres()
    buf = io.StringIO()
    buf.write("row,col,u,v,kappa_per_mm,theta_deg,ndotl,R,G,B\n")
    vals = lut.values
    for j in range(lut.height):
        for i in range(lut.width):
            r, g, b = vals[j, i]
            buf.write(f"{j},{i},{u[i]:.9g},{v[j]:.9g},{kappa[j]:.9g},{theta[i]:.9g},{ndotl[i]:.9g},"
                      f"{r:.9g},{g:.9g},{b:.9g}\n")
    return buf.getvalue()


_UNITY_SAMPLE = "lut.SampleLevel(lut_sampler, cdrf_lut_uv(kappa_per_mm, cos_theta), 0.0)"
_UNITY_UV = """// Unity: texture v = 0 is the bottom row of the image, so the file's top row (kappa_min) is at v = 1;
// this copy of the snippet flips v where it samples (cdrf_unity_uv): call cdrf_shade as usual.
float2 cdrf_unity_uv(float2 uv) {
    return float2(uv.x, 1.0 - uv.y);
}

"""


def unity_hlsl(hlsl: str) -> str:
    """:func:`lut.shaders.hlsl_snippet` for Unity: the one texture read flips v (Unity's v = 0 is the bottom row).

    Raises
    ------
    ValueError
        The snippet no longer samples the way this edit expects (then this function needs updating).
    """
    from lut.shaders import ROW_ORDER_NOTE

    if hlsl.count(_UNITY_SAMPLE) != 1 or "float3 cdrf_lut_value(" not in hlsl or ROW_ORDER_NOTE not in hlsl:
        raise ValueError("hlsl: the snippet's texture read changed; update lut.export.unity_hlsl")
    from lut.shaders import ROW_ORDER_NOTE

    hlsl = hlsl.replace(_UNITY_SAMPLE, _UNITY_SAMPLE.replace("cdrf_lut_uv(kappa_per_mm, cos_theta)",
                                                             "cdrf_unity_uv(cdrf_lut_uv(kappa_per_mm, cos_theta))"))
    hlsl = hlsl.replace(ROW_ORDER_NOTE, _UNITY_ROW_ORDER_NOTE, 1)
    return hlsl.replace("float3 cdrf_lut_value(", _UNITY_UV + "float3 cdrf_lut_value(", 1)


#: What Unity's copy of the header says about rows (the generic header's line would contradict its code).
_UNITY_ROW_ORDER_NOTE = ("//     // no sRGB decode, imported as it is (no flip): Unity's v = 0 is the image's bottom row, so EXR\n"
                         "//     // row 0 (kappa_min) lies at v = 1, and this copy flips v where it samples (cdrf_unity_uv).")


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


def _steps(x: float) -> str:
    return f"{x:.3g} ({x * 255:.2f} 8-bit steps)"


def import_notes(lut: Lut, preset, *, files, analytic=None, burley=None, scene=None, size_choice=None,
                 png16_scale=None, half=False, ndotl_error=None, docs=()) -> str:
    """``IMPORT.md``: one screen on getting the files into ``preset``'s engine."""
    u_text = ("u = 0.5 * N.L + 0.5 (N.L = -1 at u = 0, +1 at u = 1), the pre-integrated skin convention"
              if lut.u_axis == "ndotl" else
              f"u = (theta - {lut.theta_min_deg:g} deg) / ({lut.theta_max_deg:g} - {lut.theta_min_deg:g} deg), "
              "theta = acos(N.L)")
    lines = [f"# cdrf LUT for {preset.title}", "",
             f"Curvature-dependent reflectance measured on translucent spheres "
             f"(session {lut.source.get('session', '-')}), format `cdrf-lut/1` (lut.json says it all"
             + ("; the spec: [FORMATS.md](FORMATS.md), section 7 the LUT, section 10 this folder, a copy of the one "
                f"{SOFTWARE} follows; the method: [METHOD.md](METHOD.md))." if "FORMATS.md" in docs else ")."), "",
             "## The texture", "",
             f"- `lut.exr`: {lut.width} x {lut.height} texels, RGB, linear, {'HALF' if half else 'FLOAT'} "
             "(no transfer function).",
             f"- u (columns): {u_text}.",
             f"- v (rows): kappa = {lut.kappa_min_per_mm:g} + v * ({lut.kappa_max_per_mm:g} - "
             f"{lut.kappa_min_per_mm:g}) per mm; row 0 (top of the image) is kappa_min.",
             "- Texel centres: column i holds u = (i + 0.5) / W, row j holds v = (j + 0.5) / H.",
             "- Scale: kappa = 0, N.L = 1 reads 1; multiply by albedo and light colour.",
             f"- Curvature: per-vertex mean curvature in 1/scene unit, "
             + (f"the engine's unit, {preset.unit_name}: " if lut.scene_scale_mm_per_unit == preset.scene_scale_mm_per_unit
                else f"a unit of {lut.scene_scale_mm_per_unit:g} mm (set by --scene-scale-mm-per-unit; {preset.title}'s "
                     f"own is {preset.scene_scale_mm_per_unit:g} mm): ")
             + f"the snippets divide it by {lut.scene_scale_mm_per_unit:g} mm per scene unit once "
             "(`cdrf_kappa_per_mm`, `CDRF_SCALE_MM_PER_UNIT`); pass it as the mesh gives it. "
             f"A 20 mm sphere has kappa = {1.0 / 20.0 * lut.scene_scale_mm_per_unit:g} per unit.",
             (f"- Measured spheres: kappa {min(lut.measured_kappa_per_mm):.4g}..{max(lut.measured_kappa_per_mm):.4g} "
              "/mm; above, the LUT holds the most curved sphere's row (extrapolated)."
              if lut.measured_kappa_per_mm else "- Measured spheres: none (a formula LUT)."),
             f"- View falloff: {_falloff_text(lut.view_falloff)} (the snippets' `cdrf_view_falloff`).", "",
             f"## Import settings ({preset.title})", "",
             "Linear (not sRGB), clamp (not repeat), bilinear, no mipmaps, float format: "
             f"{preset.float_format}.", ""]
    lines += [f"1. {s}" for s in preset.steps]
    lines += ["", "## Shader", ""] + [f"- {s}" for s in preset.shader]
    if preset.v_origin == "bottom":
        lines += ["- v origin: this engine's v = 0 is the image's bottom row; this lut.hlsl flips v where it samples "
                  "(`cdrf_unity_uv`). Do not also flip the image on import."]
    if ndotl_error is not None:
        lines += ["", "## Precision of the N.L axis", "", f"- {ndotl_error_text(ndotl_error)}.",
                  "- `--u-axis theta` keeps the theta axis (the snippet then takes acos of N.L)."]
    if size_choice is not None:
        lines += ["", "## Size", "", f"Chosen by error: {size_choice.describe()}."]
    if scene is not None:
        lines += ["", "## Scene", ""] + [f"- {t.strip()}" for t in scene.describe()] + [f"- warning: {w}" for w in scene.warnings]
    if burley is not None:
        h = burley.hdrp(lut.scene_scale_mm_per_unit)
        lines += ["", "## Unity HDRP diffusion profile (Burley normalized diffusion fitted to this LUT)", "",
                  "HDRP's Subsurface Scattering takes a Diffusion Profile; the profile whose response on spheres "
                  "of curvature kappa matches this LUT best (least squares over the measured rows):", "",
                  f"- Scattering Distance d (R, G, B): {', '.join(f'{v:.4g}' for v in h['scattering_distance_mm'])} mm",
                  f"- HDRP 14+: Scattering Color = ({', '.join(f'{v:.4f}' for v in h['scattering_color'])}), "
                  f"Multiplier = {h['multiplier_mm']:.4g} (mm); older HDRP: Scattering Distance colour = d.",
                  f"- World Scale = {h['world_scale_m_per_unit']:g} m per unit; HDRP then shows Max Radius about "
                  f"{h['max_radius_mm']:.3g} mm.",
                  f"- Fit error against the LUT, R G B: max {', '.join(_steps(e) for e in burley.max_error)}; "
                  f"RMS {', '.join(_steps(e) for e in burley.rms_error)}"
                  + (f"; on the measured cells only, max {', '.join(_steps(e) for e in burley.max_error_measured)}."
                     if burley.max_error_measured is not None else "."),
                  "- Transmission, thickness and IOR are separate settings; this fit covers reflection only."]
    if analytic is not None:
        lines += ["", "## Analytic fit (for a target without a texture slot)", "",
                  preset.fit_use, "",
                  "```", _formula_text(), "```", "",
                  "| channel | a1 | a2 | s1 | s2 | m1 | max error | RMS |", "|---|---|---|---|---|---|---|---|"]
        for name, c, mx, rms in zip("RGB", analytic.coefficients, analytic.max_error, analytic.rms_error):
            lines.append(f"| {name} | " + " | ".join(f"{v:.6g}" for v in c) + f" | {_steps(mx)} | {_steps(rms)} |")
        if analytic.max_error_measured is not None:
            lines += ["", "Max error on the measured cells only (lut_mask.png), R G B: "
                      + ", ".join(_steps(e) for e in analytic.max_error_measured)
                      + "; the rest is filled (angles the camera could not see) or extrapolated."]
        lines += ["", f"kappa_top_per_mm = {analytic.kappa_top_per_mm:.6g}. GLSL and HLSL: `cdrf_fit_rgb` at the end "
                  "of lut.glsl / lut.hlsl; coefficients in lut_fit.json. Multiply by the view falloff as for the LUT."]
    if png16_scale is not None:
        lines += ["", f"`lut.png`: 16-bit linear copy, value = pixel / 65535 * {png16_scale:g} (not sRGB). It is "
                  "tagged linear (a gAMA chunk of 1.0 and a cICP chunk: BT.709 primaries, linear transfer) and has no "
                  "sRGB chunk; engines go by their import setting, so turn sRGB off there too"
                  + (". Godot keeps 8 bits of a PNG: use lut.exr." if preset.name == "godot" else ".")]
    lines += ["", "## Files", ""] + [f"- `{Path(f).name}`" for f in files] + [""]
    return "\n".join(lines)


def _falloff_text(vf: dict) -> str:
    """``fresnel (eta = 1.41)``; with ``per_channel`` the R, G, B parameters the snippets use."""
    def numbers(d):
        return ", ".join(f"{k} = {v:.4g}" for k, v in d.items() if k != "model" and isinstance(v, (int, float)))
    per = vf.get("per_channel")
    if per:
        return (f"{vf.get('model')} per channel, " + "; ".join(f"{ch}: {numbers(per[ch])}" for ch in "RGB")
                + f": one V per channel, each of the LUT's R, G, B times its own (lut.json keeps the "
                f"channel-averaged fit, {numbers(vf)}, beside `per_channel` for older readers)")
    params = numbers(vf)
    return f"{vf.get('model')}" + (f" ({params})" if params else "")


def _formula_text() -> str:
    from lut.fits import ANALYTIC_FORMULA
    return ANALYTIC_FORMULA


#: The export's manifest (written last) and its format.
MANIFEST = "manifest.json"
MANIFEST_FORMAT = "cdrf-export/1"
#: Every file name an export may write (to flag leftovers in a folder that has no manifest).
EXPORT_FILE_NAMES = ("lut.exr", "lut.json", "lut_sigma.exr", "lut_sigma.json", "lut_mask.png", "lut.png", "lut.csv",
                     "lut.glsl", "lut.hlsl", "lut_fit.json", "IMPORT.md", "FORMATS.md", "METHOD.md")
#: The N.L axis' loss is a warning from this many 8-bit steps (it is always in IMPORT.md).
NDOTL_NOTE_STEPS = 0.5


def ndotl_axis_error(src: Lut, out: Lut) -> tuple[float, float]:
    """How far ``out`` (an N.L axis) read by the shader strays from ``src`` (a theta axis) read the same way.

    Both are read at ``out``'s row centres (so only the u axis differs) and at theta every 0.1 deg;
    returns (the largest difference over channels, the N.L where it is).
    """
    from lut.io import sample_lut

    theta = np.radians(np.linspace(0.0, 180.0, 1801))[None, :]
    kappa = out.kappa_centres_per_mm()[:, None]
    err = np.abs(sample_lut(out, kappa, theta) - sample_lut(src, kappa, theta)).max(axis=-1)
    j, i = np.unravel_index(int(np.argmax(err)), err.shape)
    return float(err[j, i]), float(np.cos(theta[0, i]))


def ndotl_error_text(error: tuple[float, float]) -> str:
    return (f"the N.L axis loses up to {error[0] * 255:.2f} 8-bit steps against the theta-axis input "
            f"(at N.L = {error[1]:.3f}: a bilinear reading of N.L is coarse in theta where N.L nears 1)")


def project_docs() -> tuple[dict, list]:
    """``{"FORMATS.md": text, "METHOD.md": text}`` from the project's docs/ (copied into every export so
    it explains itself), and the names not found."""
    root = Path(__file__).resolve().parents[1] / "docs"
    found, missing = {}, []
    for name in ("FORMATS.md", "METHOD.md"):
        path = root / name
        if path.is_file():
            found[name] = path.read_text(encoding="utf-8")
        else:
            missing.append(f"docs/{name}")
    return found, missing


def _plain_name(name) -> bool:
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\\" not in name \
        and name == Path(name).name


def read_manifest_names(out_dir: Path, warnings: list) -> set:
    """The file names a previous export's manifest lists (empty without one; unreadable: a warning)."""
    import json

    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return set()
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("format") != MANIFEST_FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {MANIFEST_FORMAT!r}")
        names = {f["name"] for f in doc["files"]}
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as exc:
        warnings.append(f"{path}: not an export manifest ({exc}); files of the previous export are left as they are")
        return set()
    return {n for n in names if _plain_name(n)}


def remove_stale(out_dir: Path, previous: set, current: set) -> list:
    """Remove the files ``previous`` (a manifest's names) lists that ``current`` does not: regular files
    directly in ``out_dir`` only; nothing the old manifest does not name is touched."""
    removed = []
    for name in sorted(previous - current - {MANIFEST}):
        path = Path(out_dir) / name
        if path.is_file() and not path.is_symlink():
            path.unlink()
            removed.append(path)
    return removed


def write_manifest(out_dir: Path, files, *, preset: str) -> Path:
    """``manifest.json``: name, bytes and sha256 of every file written (read back from disk), written last."""
    import hashlib

    from core.fileio import write_json_atomic

    entries = []
    for f in files:
        data = Path(f).read_bytes()
        entries.append({"name": Path(f).name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    path = Path(out_dir) / MANIFEST
    write_json_atomic(path, {"format": MANIFEST_FORMAT, "software": SOFTWARE, "preset": preset, "files": entries})
    return path


# --------------------------------------------------------------------------- orchestration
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
    from lut import fits, shaders
    from lut.io import read_lut, write_lut
    from lut.presets import preset as get_preset
    from lut.resolution import choose_size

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
        from lut.scene import load_scene_curvature, scene_kappa_range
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
        from core.fileio import write_json_atomic, write_text_atomic

        files.append(write_lut(out, out_dir / "lut.exr", half=half))
        files.append(out_dir / "lut.json")
        if sigma_path.is_file():
            sig_src = read_lut(sigma_path)
            sig = replace(out, values=resample_values(sig_src.values, sig_src, out),
                          extra={"content": "standard error of lut.exr"})
            files.append(write_lut(sig, out_dir / "lut_sigma.exr", half=half))
            files.append(out_dir / "lut_sigma.json")
        if mask_path.is_file():
            from lut.products import write_mask_png
            files.append(write_mask_png(_mask_states(mask), out_dir / "lut_mask.png"))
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
                            ndotl_error=axis_error, docs=tuple(docs))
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


def _mask_states(gray: np.ndarray) -> np.ndarray:
    """lut_mask.png's gray levels back to the states of :func:`lut.products.write_mask_png`: 0 measured,
    1 filled (128), 2 extrapolated (255), 3 measured only obliquely (64)."""
    from lut.build import MASK_EXTRAPOLATED, MASK_FILLED, MASK_MEASURED, MASK_VIEW_MODEL

    levels = np.array([0, 64, 128, 255])
    states = np.array([MASK_MEASURED, MASK_VIEW_MODEL, MASK_FILLED, MASK_EXTRAPOLATED], dtype=np.uint8)
    nearest = np.abs(np.asarray(gray, dtype=np.int32)[..., None] - levels).argmin(axis=-1)
    return states[nearest]


def _read_mask(path: Path, src: Lut) -> np.ndarray:
    """``lut_mask.png`` as 0 measured / 128 filled / 255 extrapolated gray, checked against the LUT's size."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise UserError(str(path), "not a readable PNG")
    if img.shape != (src.height, src.width):
        raise UserError(str(path), f"{img.shape[1]}x{img.shape[0]} but the LUT is {src.width}x{src.height}")
    return img


# --------------------------------------------------------------------------- CLI
EXPORT_EPILOG = """\
examples:
  lut export calib/lut.exr --out unity/ --preset unity --half
  lut export calib/lut.exr --out small/ --max-error 0.002 --png16 --csv
  lut export calib/lut.exr --out game/ --scene head.glb ears.obj --scene-scale-mm-per-unit 10

--max-error E: the smallest size whose bilinear reading stays within E of the input as a shader
reads it (E on the LUT's scale, kappa = 0, theta = 0 being 1; one 8-bit step is 0.0039).
--scene: export only the kappa range the meshes use (area quantiles 0.5%..99.5% with a margin),
at the size that keeps --max-error (default half an 8-bit step).
"""


def add_export_command(subparsers):
    """Register ``lut export LUT.exr --out DIR [...]``; ``func`` is :func:`run_export_command`."""
    from lut.cli import _positive, _nonnegative, _size

    p = subparsers.add_parser("export", help="write engine files (EXR/JSON, PNG16, CSV, GLSL/HLSL, IMPORT.md)",
                              description="Export a cdrf-lut/1 LUT for an engine: resampled to the axis, kappa "
                                          "range and size asked for, with shader snippets and import notes.",
                              epilog=EXPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lut", metavar="LUT.exr", help="input LUT (lut.json beside it; lut_sigma.exr and lut_mask.png "
                                                  "are carried along when present)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--half", action="store_true", help="HALF floats in the EXR files")
    p.add_argument("--u-axis", choices=("theta", "ndotl"), help="column axis (default: the preset's; raw keeps the input's)")
    p.add_argument("--png16", action="store_true", help="also a 16-bit linear PNG copy (lut.png)")
    p.add_argument("--csv", action="store_true", help="also a CSV copy, one line per texel (lut.csv)")
    p.add_argument("--preset", choices=("unreal", "unity", "godot", "raw"), default="raw",
                   help="engine import notes in IMPORT.md (default raw)")
    p.add_argument("--kappa-range", nargs=2, type=_nonnegative, metavar=("A", "B"), help="export kappa A..B per mm only")
    p.add_argument("--scene", nargs="+", metavar="MESH", help="export the kappa range these meshes use")
    p.add_argument("--scene-scale-mm-per-unit", type=_positive, metavar="S",
                   help="millimetres per scene unit, written into lut.json and the snippets (default: the preset's "
                        "engine unit, unreal 10, unity and godot 1000, raw 1; required with --scene for raw)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--max-error", type=_positive, metavar="E", help="choose the size by error (see below)")
    size.add_argument("--size", type=_size, metavar="WxH", help="columns x rows (default: the input's)")
    p.set_defaults(func=run_export_command)
    return p


def run_export_command(args) -> int:
    """Handler of ``lut export``."""
    def body() -> int:
        from core.cliargs import Progress

        console = Progress(quiet=getattr(args, "quiet", False))
        searching = args.size is None and (args.max_error is not None or bool(args.scene))
        with console.bar(None if searching else 0, "size search", unit="size") as tried:
            res = export_lut(args.lut, args.out, half=args.half, u_axis=args.u_axis, png16=args.png16, csv=args.csv,
                             preset=args.preset, kappa_range=args.kappa_range, scene=args.scene or (),
                             scene_scale_mm_per_unit=args.scene_scale_mm_per_unit, max_error=args.max_error,
                             size=args.size, on_size_tried=tried)
        lut = res.lut
        print(f"exported {args.lut} for {args.preset}: {lut.width}x{lut.height}, u axis {lut.u_axis}, kappa "
              f"{lut.kappa_min_per_mm:.4g}..{lut.kappa_max_per_mm:.4g} /mm, {lut.scene_scale_mm_per_unit:g} mm per "
              f"scene unit, {'HALF' if args.half else 'FLOAT'}")
        if res.size_choice is not None:
            print(f"size: chose {res.size_choice.describe()}")
        if res.scene is not None:
            for line in res.scene.describe():
                print(line)
        a = res.analytic
        def measured(fit):
            return ("" if fit.max_error_measured is None
                    else f" ({max(fit.max_error_measured) * 255:.2f} on measured cells)")
        print(f"analytic fit (5 coefficients per channel): max error {max(a.max_error) * 255:.2f} 8-bit steps"
              f"{measured(a)}, RMS {max(a.rms_error) * 255:.2f}")
        if res.burley is not None:
            b = res.burley
            print(f"HDRP Burley fit: d = {', '.join(f'{v:.3g}' for v in b.d_mm)} mm (R, G, B), max error "
                  f"{max(b.max_error) * 255:.2f} 8-bit steps{measured(b)}, RMS {max(b.rms_error) * 255:.2f}")
        if res.ndotl_error is not None and res.ndotl_error[0] * 255.0 < NDOTL_NOTE_STEPS:
            print(f"N.L axis: {ndotl_error_text(res.ndotl_error)}")
        for w in res.warnings:
            console.warn(w)
        print("written:")
        for f in res.files:
            print(f"  {f}")
        for f in res.removed:
            print(f"removed (listed by the previous export's manifest, not written by this one): {f}")
        return 0

    return run_cli(body)
