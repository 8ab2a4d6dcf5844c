"""The LUT for engines: ``lut.exr`` + ``lut.json`` (format ``cdrf-lut/1``, docs/FORMATS.md section 7).

Layout: ``values[j, i, c]`` with row ``j`` along v (kappa, row 0 = ``kappa_min`` = top of the EXR
image) and column ``i`` along u (theta, or N.L), channels R, G, B. Texel-centre sampling:
column i holds u_i = (i + 0.5) / W, row j holds v_j = (j + 0.5) / H.
"""
from __future__ import annotations

import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core import SOFTWARE
from core.errors import UserError
from core.falloff import from_mapping
from core.fileio import atomic_path, write_json_atomic

FORMAT = "cdrf-lut/1"
REQUIRED_KEYS = ("format", "width", "height", "channels", "u_axis", "v_axis", "kappa_min_per_mm",
                 "kappa_max_per_mm", "sampling", "row0", "view_falloff")


@dataclass(frozen=True)
class Lut:
    """A curvature x angle table.

    Attributes
    ----------
    values : ndarray, shape (H, W, 3), float32
        Linear relative radiance; kappa = 0, theta = 0 is 1 for a measured LUT.
    u_axis : {"theta", "ndotl"}
    theta_min_deg, theta_max_deg : float
        The u range when ``u_axis == "theta"`` (degrees, as in the file).
    kappa_min_per_mm, kappa_max_per_mm : float
        The v range.
    view_falloff : dict
        ``{"model": "gaussian", "c_deg": ..., "a": ...}`` or ``{"model": "none"}``; optionally
        ``"per_channel": {"R": {...}, "G": {...}, "B": {...}}``, the model's parameters for each
        channel (then the shaders use those, and the scalar keys are the channel-averaged fit).
    measured_kappa_per_mm : tuple of float
    scene_scale_mm_per_unit : float
        Millimetres per scene unit: a shader computes kappa_per_mm = kappa_per_unit / scale.
    source : dict
    extra : dict
        Further keys of ``lut.json`` kept as they were (never needed to sample).
    """
    values: np.ndarray
    u_axis: str = "theta"
    theta_min_deg: float = 0.0
    theta_max_deg: float = 180.0
    kappa_min_per_mm: float = 0.0
    kappa_max_per_mm: float = 0.07
    view_falloff: dict = field(default_factory=lambda: {"model": "none"})
    measured_kappa_per_mm: tuple = ()
    scene_scale_mm_per_unit: float = 1.0
    source: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        v = np.asarray(self.values)
        if v.ndim != 3 or v.shape[2] != 3 or v.shape[0] < 1 or v.shape[1] < 2:
            raise ValueError(f"values: expected shape (H, W, 3) with W >= 2, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("values: NaN or Inf in a LUT")
        if self.u_axis not in ("theta", "ndotl"):
            raise ValueError(f"u_axis: expected 'theta' or 'ndotl', got {self.u_axis!r}")
        if not 0.0 <= self.theta_min_deg < self.theta_max_deg <= 180.0:
            raise ValueError("theta range: expected 0 <= theta_min_deg < theta_max_deg <= 180")
        if not self.kappa_max_per_mm > self.kappa_min_per_mm >= 0:
            raise ValueError("kappa range: expected 0 <= kappa_min < kappa_max")
        object.__setattr__(self, "values", v.astype(np.float32, copy=False))

    @property
    def height(self) -> int:
        return self.values.shape[0]

    @property
    def width(self) -> int:
        return self.values.shape[1]

    def u_centres(self) -> np.ndarray:
        return (np.arange(self.width) + 0.5) / self.width

    def v_centres(self) -> np.ndarray:
        return (np.arange(self.height) + 0.5) / self.height

    def kappa_centres_per_mm(self) -> np.ndarray:
        return self.kappa_min_per_mm + self.v_centres() * (self.kappa_max_per_mm - self.kappa_min_per_mm)

    def theta_centres_rad(self) -> np.ndarray:
        """The theta of each column (for an N.L axis: arccos of the column's N.L)."""
        u = self.u_centres()
        if self.u_axis == "theta":
            return np.radians(self.theta_min_deg + u * (self.theta_max_deg - self.theta_min_deg))
        return np.arccos(np.clip(-1.0 + 2.0 * u, -1.0, 1.0))

    def metadata(self) -> dict:
        meta = dict(self.extra)
        meta.update({
            "format": FORMAT, "width": self.width, "height": self.height, "channels": ["R", "G", "B"],
            "u_axis": self.u_axis, "v_axis": "kappa",
            "kappa_min_per_mm": float(self.kappa_min_per_mm), "kappa_max_per_mm": float(self.kappa_max_per_mm),
            "sampling": "texel-centres", "row0": "kappa_min",
            "view_falloff": dict(self.view_falloff),
            "measured_kappa_per_mm": [float(k) for k in self.measured_kappa_per_mm],
            "scene_scale_mm_per_unit": float(self.scene_scale_mm_per_unit),
            "source": {"software": SOFTWARE, **self.source},
        })
        if self.u_axis == "theta":
            meta["theta_min_deg"] = float(self.theta_min_deg)
            meta["theta_max_deg"] = float(self.theta_max_deg)
        return meta


def u_from_theta(lut: Lut, theta_rad):
    """Texture coordinate u of an angle theta (radians) on ``lut``'s u axis (not clamped)."""
    theta_rad = np.asarray(theta_rad, dtype=np.float64)
    if lut.u_axis == "theta":
        lo, hi = math.radians(lut.theta_min_deg), math.radians(lut.theta_max_deg)
        return (theta_rad - lo) / (hi - lo)
    return (np.cos(theta_rad) + 1.0) * 0.5


def v_from_kappa(lut: Lut, kappa_per_mm):
    """Texture coordinate v of a curvature (1/mm) (not clamped)."""
    k = np.asarray(kappa_per_mm, dtype=np.float64)
    return (k - lut.kappa_min_per_mm) / (lut.kappa_max_per_mm - lut.kappa_min_per_mm)


def sample_uv(values: np.ndarray, u, v) -> np.ndarray:
    """Bilinear texel-centre sampling with clamp-to-edge, as a GPU does with GL_LINEAR + CLAMP_TO_EDGE.

    Parameters
    ----------
    values : ndarray (H, W, C)
    u, v : array_like, same shape S, normalised texture coordinates.

    Returns
    -------
    ndarray, shape S + (C,), float64.
    """
    values = np.asarray(values, dtype=np.float64)
    h, w = values.shape[:2]
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    x = np.clip(u * w - 0.5, 0.0, w - 1.0)
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = values[y0, x0] * (1 - fx) + values[y0, x1] * fx
    bot = values[y1, x0] * (1 - fx) + values[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def sample_lut(lut: Lut, kappa_per_mm, theta_rad) -> np.ndarray:
    """LUT value at curvature ``kappa_per_mm`` (1/mm) and angle ``theta_rad``, shape S + (3,).

    Exactly the lookup the exported shader snippets make (texel centres, clamp to edge).
    """
    return sample_uv(lut.values, u_from_theta(lut, theta_rad), v_from_kappa(lut, kappa_per_mm))


# --------------------------------------------------------------------------- files
def write_lut(lut: Lut, exr_path: str | Path, *, half: bool = False, json_path: str | Path | None = None) -> Path:
    """Write ``lut`` as OpenEXR (scanline, R G B, FLOAT or HALF) and its ``lut.json`` beside it.

    Both files are written whole or not at all. Returns the EXR path.
    """
    import OpenEXR

    exr_path = Path(exr_path)
    json_path = Path(json_path) if json_path else exr_path.with_suffix(".json")
    meta = lut.metadata()
    meta["pixel_type"] = "half" if half else "float"
    if half and float(np.abs(lut.values).max()) > 65504.0:
        raise UserError(str(exr_path), f"values up to {float(np.abs(lut.values).max()):.6g} exceed the half-float "
                        "range (65504)", hint="write FLOAT (drop --half / --half-float)")
    vals = lut.values.astype(np.float16 if half else np.float32)
    # the same id in the EXR header and in lut.json: a reader refuses a lut.json beside an EXR it was not
    # written with (a write killed between the two renames, a file copied from another LUT). A digest of
    # the content, not a random token, so the same LUT is written as the same bytes every time
    import hashlib
    digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode() + np.ascontiguousarray(vals).tobytes())
    meta["pair_id"] = digest.hexdigest()[:16]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "cdrf.json": json.dumps(meta, sort_keys=True)}
    for key in ("format", "u_axis", "v_axis", "sampling", "row0"):
        header[f"cdrf.{key}"] = str(meta[key])
    for key in ("kappa_min_per_mm", "kappa_max_per_mm", "scene_scale_mm_per_unit"):
        header[f"cdrf.{key}"] = float(meta[key])
    channels = {c: np.ascontiguousarray(vals[:, :, k]) for k, c in enumerate("RGB")}
    with atomic_path(exr_path) as tmp:
        OpenEXR.File(header, channels).write(str(tmp))
    write_json_atomic(json_path, meta)
    return exr_path


def _meta_error(where: Path, key: str, what: str) -> UserError:
    return UserError(str(where), f"key '{key}': {what}", hint="write the LUT with 'lut export' or see docs/FORMATS.md")


def validate_lut_metadata(meta: dict, where: Path) -> list[str]:
    """Check ``lut.json`` keys (docs/FORMATS.md); raise UserError on a wrong format or missing key.

    Returns warnings for keys this version does not know.
    """
    if not isinstance(meta, dict):
        raise UserError(str(where), "expected a JSON object")
    if meta.get("format") != FORMAT:
        raise _meta_error(where, "format", f"expected \"{FORMAT}\", got {meta.get('format')!r}")
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise _meta_error(where, key, "missing")
    if meta["u_axis"] not in ("theta", "ndotl"):
        raise _meta_error(where, "u_axis", f"expected 'theta' or 'ndotl', got {meta['u_axis']!r}")
    if meta["u_axis"] == "theta":
        for key in ("theta_min_deg", "theta_max_deg"):
            if key not in meta:
                raise _meta_error(where, key, "missing (required when u_axis is 'theta')")
    def number(key):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _meta_error(where, key, f"expected a finite number, got {v!r}")
        return float(v)

    if meta["u_axis"] == "theta":
        lo, hi = number("theta_min_deg"), number("theta_max_deg")
        if not 0.0 <= lo < hi <= 180.0:
            raise _meta_error(where, "theta_max_deg", f"expected 0 <= theta_min_deg < theta_max_deg <= 180, "
                              f"got {lo} and {hi}")
    if not isinstance(meta["view_falloff"], dict) or "model" not in meta["view_falloff"]:
        raise _meta_error(where, "view_falloff", f"expected an object with a 'model', got {meta['view_falloff']!r}")
    from_mapping(meta["view_falloff"], str(where))        # the model, its numbers and per_channel, checked
    mk = meta.get("measured_kappa_per_mm", [])
    if not isinstance(mk, list) or not all(isinstance(k, (int, float)) and not isinstance(k, bool) for k in mk):
        raise _meta_error(where, "measured_kappa_per_mm", f"expected a list of numbers, got {mk!r}")
    if not isinstance(meta.get("source", {}), dict):
        raise _meta_error(where, "source", f"expected an object, got {meta['source']!r}")
    if "scene_scale_mm_per_unit" in meta and not number("scene_scale_mm_per_unit") > 0:
        raise _meta_error(where, "scene_scale_mm_per_unit", "expected a positive number")
    if meta["v_axis"] != "kappa":
        raise _meta_error(where, "v_axis", f"expected 'kappa', got {meta['v_axis']!r}")
    if meta["sampling"] != "texel-centres" or meta["row0"] != "kappa_min":
        raise _meta_error(where, "sampling", "expected sampling 'texel-centres' and row0 'kappa_min'")
    for key in ("kappa_min_per_mm", "kappa_max_per_mm"):
        if not isinstance(meta[key], (int, float)) or not math.isfinite(meta[key]):
            raise _meta_error(where, key, f"expected a finite number, got {meta[key]!r}")
    if not meta["kappa_max_per_mm"] > meta["kappa_min_per_mm"] >= 0:
        raise _meta_error(where, "kappa_max_per_mm", "expected 0 <= kappa_min_per_mm < kappa_max_per_mm")
    known = set(REQUIRED_KEYS) | {"theta_min_deg", "theta_max_deg", "measured_kappa_per_mm",
                                  "scene_scale_mm_per_unit", "source", "pixel_type", "pair_id"}
    return [f"{where}: unknown key '{k}' kept" for k in meta if k not in known]


#: The largest LUT a reader accepts (texels): checked from the EXR header before its pixels are read.
MAX_LUT_TEXELS = 1 << 24


def _read_pair(exr_path: Path, json_path: Path) -> tuple[bytes, bytes | None]:
    """The bytes of ``lut.exr`` and of ``lut.json`` (None if absent), both opened relative to one
    file descriptor of their folder, so both come from the same folder even if it is renamed meanwhile."""
    folder = os.open(exr_path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        with open(os.open(exr_path.name, os.O_RDONLY, dir_fd=folder), "rb") as fh:
            exr = fh.read()
        try:
            with open(os.open(json_path.name, os.O_RDONLY, dir_fd=folder), "rb") as fh:
                js = fh.read()
        except FileNotFoundError:
            js = None
    finally:
        os.close(folder)
    return exr, js


def _check_pair(meta: dict, header: dict, json_path: Path) -> None:
    """Refuse a lut.json whose ``pair_id`` is not the one in its EXR's header (both written by write_lut)."""
    try:
        theirs = json.loads(header["cdrf.json"]).get("pair_id") if "cdrf.json" in header else None
    except (ValueError, TypeError, AttributeError):
        theirs = None
    ours = meta.get("pair_id")
    if ours is not None and theirs is not None and ours != theirs:
        raise UserError(str(json_path), f"key 'pair_id': {str(ours)[:20]!r}, but {json_path.with_suffix('.exr').name} "
                        f"was written with {str(theirs)[:20]!r}: this lut.json belongs to another LUT (an interrupted "
                        "write, or a file copied from elsewhere)", hint="write the LUT again (calibrate or lut export)")


def check_exr_size(data: bytes, where: Path) -> None:
    """Refuse an EXR whose header claims more than :data:`MAX_LUT_TEXELS` (before decoding it)."""
    import OpenEXR
    try:
        with OpenEXR.File(io.BytesIO(data), header_only=True) as f:
            (x0, y0), (x1, y1) = (tuple(int(v) for v in c) for c in f.header()["dataWindow"])
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises plain RuntimeError for corrupt headers
        raise UserError(str(where), f"not a readable OpenEXR file ({exc})") from None
    w, h = x1 - x0 + 1, y1 - y0 + 1
    if w < 1 or h < 1 or w * h > MAX_LUT_TEXELS:
        raise UserError(str(where), f"the header claims {w} x {h} texels (at most {MAX_LUT_TEXELS} are read)",
                        hint="the file is corrupt or not a LUT")


def read_lut(exr_path: str | Path) -> Lut:
    """Read ``lut.exr`` and its metadata (``lut.json`` beside it if present, else the EXR header).

    Raises
    ------
    UserError
        Missing or unreadable file, wrong format tag, missing keys, size mismatch, NaN values.
    """
    import OpenEXR

    exr_path = Path(exr_path)
    if not exr_path.is_file():
        raise UserError(str(exr_path), "no such LUT file", hint="run 'calibrate SESSION' or 'lut export' first")
    json_path = exr_path.with_suffix(".json")
    # both files are opened through one handle on their folder: calibrate swaps calib/ in whole, and a
    # reader between two opens by path could get the EXR of one set and the JSON of the other
    exr_bytes, json_text = _read_pair(exr_path, json_path)
    check_exr_size(exr_bytes, exr_path)
    try:
        with OpenEXR.File(io.BytesIO(exr_bytes)) as f:
            header = dict(f.header())
            chans = {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as exc:  # OpenEXR raises plain RuntimeError/OSError for corrupt files
        raise UserError(str(exr_path), f"not a readable OpenEXR file ({exc})") from None
    if json_text is not None:
        where = json_path
        try:
            meta = json.loads(json_text.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UserError(str(json_path), f"malformed JSON ({exc})") from None
    elif "cdrf.json" in header:
        where = exr_path
        try:
            meta = json.loads(header["cdrf.json"])
        except (json.JSONDecodeError, TypeError) as exc:
            raise UserError(str(exr_path), f"header 'cdrf.json': malformed JSON ({exc})") from None
    else:
        raise UserError(str(exr_path), "no cdrf metadata: neither lut.json beside it nor a 'cdrf.json' header",
                        hint="write the LUT with 'lut export'")
    validate_lut_metadata(meta, where)
    if where == json_path:
        _check_pair(meta, header, json_path)
    grouped = next((chans[k] for k in ("RGB", "RGBA") if k in chans), None)   # the bindings group these
    if grouped is not None:
        rgb = grouped[..., :3]
    else:
        missing = [c for c in "RGB" if c not in chans]
        if missing:
            raise UserError(str(exr_path), f"missing channel(s) {', '.join(missing)}, expected R, G, B")
        rgb = np.stack([chans[c] for c in "RGB"], axis=-1)
    h, w = rgb.shape[:2]
    if (meta["width"], meta["height"]) != (w, h):
        raise UserError(str(where), f"key 'width'/'height': {meta['width']}x{meta['height']} "
                        f"but the image is {w}x{h}")
    if not np.all(np.isfinite(rgb)):
        raise UserError(str(exr_path), "NaN or Inf texels in the LUT")
    known = {"format", "width", "height", "channels", "u_axis", "v_axis", "theta_min_deg", "theta_max_deg",
             "kappa_min_per_mm", "kappa_max_per_mm", "sampling", "row0", "view_falloff",
             "measured_kappa_per_mm", "scene_scale_mm_per_unit", "source", "pixel_type", "pair_id"}
    extra = {k: v for k, v in meta.items() if k not in known}
    lut = Lut(values=rgb, u_axis=meta["u_axis"], theta_min_deg=float(meta.get("theta_min_deg", 0.0)),
              theta_max_deg=float(meta.get("theta_max_deg", 180.0)),
              kappa_min_per_mm=float(meta["kappa_min_per_mm"]), kappa_max_per_mm=float(meta["kappa_max_per_mm"]),
              view_falloff=dict(meta["view_falloff"]),
              measured_kappa_per_mm=tuple(meta.get("measured_kappa_per_mm", ())),
              scene_scale_mm_per_unit=float(meta.get("scene_scale_mm_per_unit", 1.0)),
              source={k: v for k, v in meta.get("source", {}).items() if k != "software"}, extra=extra)
    return lut
