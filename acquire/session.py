"""The capture session file, ``SESSION/session.toml`` (format ``cdrf-session/1``, docs/FORMATS.md section 1).

Reading validates everything that comes from disk and raises :class:`UserError` naming the file,
the key and what was expected; keys this version does not know are warnings, not errors.
Writing is atomic (temporary name, fsync, rename).
"""
from __future__ import annotations

import datetime as _dt
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError, did_you_mean
from core.fileio import write_text_atomic

FORMAT = "cdrf-session/1"
SESSION_FILE = "session.toml"

_TOP_KEYS = {"format", "session", "camera", "light", "polarization", "spheres", "tiles", "shots", "simulation"}
_SESSION_KEYS = {"name", "material", "created"}
_CAMERA_KEYS = {"sensor_width_mm", "sensor_height_mm", "focal_length_mm", "principal_point_px", "distortion"}
_LIGHT_KEYS = {"kind", "direction", "distance_mm"}
_POL_KEYS = {"lens", "light"}
_SPHERE_KEYS = {"id", "radius_mm", "nominal_distance_mm"}
_TILE_KEYS = {"id", "size_mm", "thickness_mm"}
#: physical bounds of a flat tile's size and thickness (mm): a slab on a turntable in a black box
TILE_MAX_MM = 1000.0
_SHOT_KEYS = {"sphere", "tile", "file", "kind", "polarization", "exposure_s", "turntable_deg", "light_direction"}


@dataclass(frozen=True)
class Camera:
    sensor_width_mm: float
    sensor_height_mm: float
    focal_length_mm: float
    principal_point_px: tuple[float, float] | None = None
    distortion: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Light:
    direction: tuple[float, float, float]
    kind: str = "collimated"
    distance_mm: float | None = None


@dataclass(frozen=True)
class SphereSpec:
    id: str
    radius_mm: float
    nominal_distance_mm: float | None = None

    @property
    def kappa_per_mm(self) -> float:
        return 1.0 / self.radius_mm


@dataclass(frozen=True)
class TileSpec:
    """A flat tile (a thick slab) of the spheres' material: its square face, of side ``size_mm``,
    faces the camera at turntable angle 0 and gives the kappa = 0 row (``calibrate.tile``)."""
    id: str
    size_mm: float
    thickness_mm: float

    @property
    def kappa_per_mm(self) -> float:
        return 0.0


@dataclass(frozen=True)
class Shot:
    file: str
    sphere: str | None = None
    kind: str = "light"
    polarization: str = "cross"
    exposure_s: float | None = None
    turntable_deg: float | None = None
    light_direction: tuple[float, float, float] | None = None
    tile: str | None = None            # a shot of the flat tile of that id (then ``sphere`` is None)


@dataclass(frozen=True)
class Session:
    """A parsed session. ``folder`` is the session directory; shot paths are relative to it."""
    folder: Path
    name: str
    camera: Camera
    light: Light
    spheres: tuple[SphereSpec, ...]
    shots: tuple[Shot, ...]
    material: str = ""
    created: str | None = None
    lens_polarizer: str = "circular"
    light_polarizer: str = "none"
    simulation: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    tiles: tuple[TileSpec, ...] = ()

    @property
    def path(self) -> Path:
        return self.folder / SESSION_FILE

    def sphere(self, sphere_id: str) -> SphereSpec:
        for s in self.spheres:
            if s.id == sphere_id:
                return s
        raise KeyError(sphere_id)

    def shots_of(self, sphere_id: str, *, kind: str = "light") -> list[Shot]:
        return [s for s in self.shots if s.sphere == sphere_id and s.kind == kind]

    def tile(self, tile_id: str) -> TileSpec:
        for t in self.tiles:
            if t.id == tile_id:
                return t
        raise KeyError(tile_id)

    def tile_shots(self, tile_id: str) -> list[Shot]:
        return [s for s in self.shots if s.tile == tile_id and s.kind == "light"]

    def shot_path(self, shot: Shot) -> Path:
        return resolve_shot_path(self.folder, shot.file, where=f"{self.path} shot '{shot.file}'")

    def with_shots(self, shots) -> "Session":
        return replace(self, shots=tuple(shots))


def resolve_shot_path(folder: Path, rel: str, *, where: str) -> Path:
    """The absolute path of a shot file, refusing anything that resolves outside the session folder."""
    if "\0" in rel or not rel.strip():
        raise UserError(where, f"expected a file name, got {rel[:40]!r}", hint="write it as e.g. raw/r50_cross.dng")
    p = Path(rel)
    if p.is_absolute():
        raise UserError(where, "shot file must be relative to the session folder",
                        hint="write it as e.g. raw/r50_cross.dng")
    full = (folder / p).resolve()
    root = folder.resolve()
    if full != root and root not in full.parents:
        raise UserError(where, f"shot file resolves outside the session folder ({full})",
                        hint="keep RAW files inside the session folder")
    return full


# --------------------------------------------------------------------------- reading
class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.warnings: list[str] = []

    def fail(self, key: str, what: str, hint: str | None = None):
        raise UserError(f"{self.path}", f"key '{key}': {what}", hint)

    def check_keys(self, table: dict, known: set[str], prefix: str) -> None:
        for k in table:
            if k not in known:
                hint = did_you_mean(k, known)
                self.warnings.append(f"{self.path}: unknown key '{prefix}{k}' ignored"
                                     + (f" ({hint})" if hint else ""))

    def table(self, doc: dict, key: str, *, required: bool = True) -> dict:
        if key not in doc:
            if required:
                self.fail(key, "missing table", f"add a [{key}] table (see docs/FORMATS.md)")
            return {}
        val = doc[key]
        if not isinstance(val, dict):
            self.fail(key, f"expected a table, got {type(val).__name__}")
        return val

    def number(self, t: dict, key: str, prefix: str, *, required: bool = True, positive: bool = False,
               default: float | None = None, bounds: tuple[float, float] | None = None) -> float | None:
        if key not in t:
            if required:
                self.fail(prefix + key, "missing, expected a number")
            return default
        v = _finite(t[key])
        if v is None:
            self.fail(prefix + key, f"expected a finite number, got {_shown(t[key])}")
        if positive and v <= 0:
            self.fail(prefix + key, f"expected a positive number, got {_shown(t[key])}")
        lo, hi = bounds or _BOUNDS.get(key, (-_LARGEST, _LARGEST))
        if not lo <= v <= hi:
            self.fail(prefix + key, f"{_shown(t[key])} is outside the physical range {lo:g}..{hi:g}"
                      + (f" {_UNITS[key]}" if key in _UNITS else ""))
        return v

    def string(self, t: dict, key: str, prefix: str, *, required: bool = True, default: str | None = None,
               choices: tuple[str, ...] | None = None) -> str | None:
        if key not in t:
            if required:
                self.fail(prefix + key, "missing, expected a string")
            return default
        v = t[key]
        if not isinstance(v, str):
            self.fail(prefix + key, f"expected a string, got {v!r}")
        if choices and v not in choices:
            hint = did_you_mean(v, choices)
            self.fail(prefix + key, f"expected one of {', '.join(choices)}, got {v!r}", hint)
        return v

    def vector(self, t: dict, key: str, prefix: str, n: int | tuple[int, ...], *, required: bool = True,
               unit: bool = False):
        if key not in t:
            if required:
                self.fail(prefix + key, f"missing, expected a list of {n} numbers")
            return None
        v = t[key]
        sizes = (n,) if isinstance(n, int) else n
        values = [_finite(x) for x in v] if isinstance(v, list) else None
        if values is None or len(v) not in sizes or any(x is None for x in values):
            self.fail(prefix + key, f"expected a list of {' or '.join(map(str, sizes))} finite numbers, "
                      f"got {_shown(v)}")
        lo, hi = _BOUNDS.get(key, (-_LARGEST, _LARGEST))
        if unit:
            norm = math.hypot(*values)
            if norm < 1e-9:
                self.fail(prefix + key, "expected a direction, got the zero vector")
            if not 1e-6 <= norm <= 1e6:
                self.fail(prefix + key, f"expected a unit vector, got one of length {norm:.3g}")
            if abs(norm - 1.0) > 1e-3:
                self.warnings.append(f"{self.path}: '{prefix}{key}' has length {norm:.4f}; normalised")
            return tuple(x / norm for x in values)
        bad = [x for x in values if not lo <= x <= hi]
        if bad:
            self.fail(prefix + key, f"{bad[0]:g} is outside the physical range {lo:g}..{hi:g}")
        return tuple(values)


#: Physical range of each number session.toml holds (inclusive), refused outside with the key named:
#: beyond these a number is a typo, and far beyond them the arithmetic overflows.
_BOUNDS = {
    "sensor_width_mm": (0.1, 1000.0), "sensor_height_mm": (0.1, 1000.0), "focal_length_mm": (0.1, 100000.0),
    "distance_mm": (1.0, 1e7), "radius_mm": (0.1, 10000.0), "nominal_distance_mm": (1.0, 1e7),
    "exposure_s": (1e-7, 86400.0), "turntable_deg": (-3600.0, 3600.0),
    "principal_point_px": (-1e6, 1e6), "distortion": (-1e3, 1e3),
}
_UNITS = {"sensor_width_mm": "mm", "sensor_height_mm": "mm", "focal_length_mm": "mm", "distance_mm": "mm",
          "radius_mm": "mm", "nominal_distance_mm": "mm", "exposure_s": "s", "turntable_deg": "deg"}
_LARGEST = 1e12


def _finite(v) -> float | None:
    """``v`` as a finite float, or None: not a number, a bool, NaN, Inf, or an integer beyond a float."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _shown(v, limit: int = 40) -> str:
    """``repr(v)`` cut to ``limit`` characters (a 400-digit integer is no message)."""
    text = repr(v)
    return text if len(text) <= limit else f"{text[:limit - 12]}... ({len(text)} characters)"


def read_session(folder: str | Path) -> Session:
    """Read and validate ``folder/session.toml``.

    Raises
    ------
    UserError
        For a missing or unreadable file, TOML syntax errors, an unknown format version, a missing
        or ill-typed key, a shot naming an unknown sphere or a file outside the session folder.
    """
    folder = Path(folder)
    path = folder / SESSION_FILE
    if not folder.is_dir():
        raise UserError(str(folder), "not a session folder (no such directory)",
                        hint="pass the folder that holds session.toml")
    if not path.is_file():
        raise UserError(str(path), "missing", hint="create it with 'acquire plan' or write it as docs/FORMATS.md says")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise UserError(str(path), f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(str(path), f"malformed TOML: {exc}") from None
    r = _Reader(path)
    fmt = doc.get("format")
    if fmt is None:
        r.fail("format", f"missing, expected \"{FORMAT}\"")
    if fmt != FORMAT:
        r.fail("format", f"unknown format version {fmt!r}, expected \"{FORMAT}\"",
               "this version of the software reads cdrf-session/1 only")
    r.check_keys(doc, _TOP_KEYS, "")

    st = r.table(doc, "session", required=False)
    r.check_keys(st, _SESSION_KEYS, "session.")
    name = r.string(st, "name", "session.", required=False, default=folder.resolve().name)
    material = r.string(st, "material", "session.", required=False, default="")
    created = st.get("created")
    if created is not None and not isinstance(created, (str, _dt.datetime, _dt.date)):
        r.fail("session.created", f"expected a date-time, got {created!r}")

    ct = r.table(doc, "camera")
    r.check_keys(ct, _CAMERA_KEYS, "camera.")
    camera = Camera(
        sensor_width_mm=r.number(ct, "sensor_width_mm", "camera.", positive=True),
        sensor_height_mm=r.number(ct, "sensor_height_mm", "camera.", positive=True),
        focal_length_mm=r.number(ct, "focal_length_mm", "camera.", positive=True),
        principal_point_px=r.vector(ct, "principal_point_px", "camera.", 2, required=False),
        distortion=r.vector(ct, "distortion", "camera.", (4, 5, 8), required=False),
    )

    lt = r.table(doc, "light")
    r.check_keys(lt, _LIGHT_KEYS, "light.")
    light = Light(
        kind=r.string(lt, "kind", "light.", required=False, default="collimated", choices=("collimated",)),
        direction=r.vector(lt, "direction", "light.", 3, unit=True),
        distance_mm=r.number(lt, "distance_mm", "light.", required=False, positive=True),
    )

    pt = r.table(doc, "polarization", required=False)
    r.check_keys(pt, _POL_KEYS, "polarization.")
    lens = r.string(pt, "lens", "polarization.", required=False, default="circular",
                    choices=("none", "linear", "circular"))
    light_pol = r.string(pt, "light", "polarization.", required=False, default="none", choices=("none", "linear"))

    spheres_raw = doc.get("spheres")
    if not isinstance(spheres_raw, list) or not spheres_raw:
        r.fail("spheres", "missing or empty, expected at least one [[spheres]] table")
    spheres = []
    for i, t in enumerate(spheres_raw):
        pre = f"spheres[{i}]."
        if not isinstance(t, dict):
            r.fail(f"spheres[{i}]", "expected a table")
        r.check_keys(t, _SPHERE_KEYS, pre)
        sid = r.string(t, "id", pre)
        if any(s.id == sid for s in spheres):
            r.fail(pre + "id", f"duplicate sphere id {sid!r}")
        spheres.append(SphereSpec(
            id=sid,
            radius_mm=r.number(t, "radius_mm", pre, positive=True),
            nominal_distance_mm=r.number(t, "nominal_distance_mm", pre, required=False, positive=True),
        ))
    ids = [s.id for s in spheres]
    tiles = _read_tiles(r, doc, ids)
    tile_ids = [t.id for t in tiles]

    shots_raw = doc.get("shots", [])
    if not isinstance(shots_raw, list):
        r.fail("shots", "expected an array of [[shots]] tables")
    shots = []
    files: dict[Path, int] = {}
    for i, t in enumerate(shots_raw):
        pre = f"shots[{i}]."
        if not isinstance(t, dict):
            r.fail(f"shots[{i}]", "expected a table")
        r.check_keys(t, _SHOT_KEYS, pre)
        kind = r.string(t, "kind", pre, required=False, default="light", choices=("light", "dark", "flat"))
        tile = r.string(t, "tile", pre, required=False)
        if tile is not None:
            if tile not in tile_ids:
                r.fail(pre + "tile", f"names no tile: {tile!r} "
                       f"({'tiles are ' + ', '.join(tile_ids) if tile_ids else 'the session has no [[tiles]]'})",
                       did_you_mean(tile, tile_ids))
            if "sphere" in t:
                r.fail(pre + "tile", "a shot shows one sample: give 'sphere' or 'tile', not both")
            if kind != "light":
                r.fail(pre + "tile", f"only light shots show a tile, this one is kind = {kind!r}")
        sphere = r.string(t, "sphere", pre, required=kind == "light" and tile is None)
        if sphere is not None and sphere not in ids:
            r.fail(pre + "sphere", f"names no sphere: {sphere!r} (spheres are {', '.join(ids)})",
                   did_you_mean(sphere, ids))
        file = r.string(t, "file", pre)
        full = resolve_shot_path(folder, file, where=f"{path} key '{pre}file'")
        if full in files:
            r.fail(pre + "file", f"{file!r} is also the file of shots[{files[full]}]: one photograph cannot be "
                   "two shots", "name each shot's own file")
        files[full] = i
        shots.append(Shot(
            file=file, sphere=sphere, kind=kind,
            polarization=r.string(t, "polarization", pre, required=False, default="cross",
                                  choices=("cross", "parallel")),
            exposure_s=r.number(t, "exposure_s", pre, required=False, positive=True),
            turntable_deg=r.number(t, "turntable_deg", pre, required=False),
            light_direction=r.vector(t, "light_direction", pre, 3, required=False, unit=True), tile=tile,
        ))
    sim = doc.get("simulation", {})
    if not isinstance(sim, dict):
        r.fail("simulation", "expected a table")
    return Session(folder=folder, name=name, material=material,
                   created=None if created is None else str(created), camera=camera, light=light,
                   spheres=tuple(spheres), shots=tuple(shots), lens_polarizer=lens, light_polarizer=light_pol,
                   simulation=sim, warnings=tuple(r.warnings), tiles=tuple(tiles))


def _read_tiles(r: _Reader, doc: dict, sphere_ids: list[str]) -> list[TileSpec]:
    """The optional ``[[tiles]]`` tables (docs/FORMATS.md section 1)."""
    raw = doc.get("tiles", [])
    if not isinstance(raw, list):
        r.fail("tiles", "expected an array of [[tiles]] tables")
    tiles: list[TileSpec] = []
    for i, t in enumerate(raw):
        pre = f"tiles[{i}]."
        if not isinstance(t, dict):
            r.fail(f"tiles[{i}]", "expected a table")
        r.check_keys(t, _TILE_KEYS, pre)
        tid = r.string(t, "id", pre)
        if tid in sphere_ids or any(x.id == tid for x in tiles):
            r.fail(pre + "id", f"duplicate sample id {tid!r} (sphere and tile ids share one namespace)")
        dims = {}
        for key in ("size_mm", "thickness_mm"):
            v = r.number(t, key, pre, positive=True)
            if v > TILE_MAX_MM:
                r.fail(pre + key, f"{v:g} mm is not a tile on a turntable (limit {TILE_MAX_MM:g} mm)")
            dims[key] = v
        tiles.append(TileSpec(id=tid, **dims))
    return tiles


# --------------------------------------------------------------------------- writing
def _plain(v: Any) -> Any:
    """``v`` as the types tomli-w writes: numpy scalars to Python, tuples to lists, None dropped from
    tables (TOML has no null); non-finite floats refused (a session never holds one)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite number {v!r} to TOML")
        return float(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, (str, _dt.datetime, _dt.date)):
        return v
    raise ValueError(f"cannot write {type(v).__name__} to TOML")


def _created(text: str | None):
    """``session.created`` back to a TOML datetime where it was one (it is kept as text)."""
    if text is None:
        return None
    try:
        return _dt.datetime.fromisoformat(text)
    except ValueError:
        return text


def _toml_value(v: Any) -> str:
    """One value's TOML text: scalars (strings with every control character escaped) by tomli-w,
    arrays of them inline on one line."""
    import tomli_w

    v = _plain(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return tomli_w.dumps({"v": v})[len("v = "):].rstrip("\n")


def _toml_table(header: str, items: dict) -> list[str]:
    return [header] + [f"{k} = {_toml_value(v)}" for k, v in items.items()
                       if v is not None and not isinstance(v, dict)]


def session_to_toml(session: Session) -> str:
    """The TOML text of ``session`` (format ``cdrf-session/1``), laid out for a person to read and edit
    (one table per sphere and shot, vectors on one line); every value is encoded by tomli-w, so every
    string, control characters included, reads back as it was."""
    c = session.camera
    out = [f"format = {_toml_value(FORMAT)}", ""]
    out += _toml_table("[session]", {"name": session.name, "material": session.material,
                                     "created": _created(session.created)}) + [""]
    out += _toml_table("[camera]", {"sensor_width_mm": c.sensor_width_mm, "sensor_height_mm": c.sensor_height_mm,
                                    "focal_length_mm": c.focal_length_mm, "principal_point_px": c.principal_point_px,
                                    "distortion": c.distortion}) + [""]
    out += _toml_table("[light]", {"kind": session.light.kind, "direction": session.light.direction,
                                   "distance_mm": session.light.distance_mm}) + [""]
    out += _toml_table("[polarization]", {"lens": session.lens_polarizer, "light": session.light_polarizer}) + [""]
    if session.simulation:
        out += _toml_table("[simulation]", session.simulation)
        for k, v in session.simulation.items():
            if isinstance(v, dict):
                out += ["", *_toml_table(f"[simulation.{k}]", v)]
        out.append("")
    for s in session.spheres:
        out += _toml_table("[[spheres]]", {"id": s.id, "radius_mm": s.radius_mm,
                                           "nominal_distance_mm": s.nominal_distance_mm}) + [""]
    for t in session.tiles:
        out += _toml_table("[[tiles]]", {"id": t.id, "size_mm": t.size_mm, "thickness_mm": t.thickness_mm}) + [""]
    for s in session.shots:
        out += _toml_table("[[shots]]", {"sphere": s.sphere, "tile": s.tile, "file": s.file, "kind": s.kind,
                                         "polarization": s.polarization, "exposure_s": s.exposure_s,
                                         "turntable_deg": s.turntable_deg,
                                         "light_direction": s.light_direction}) + [""]
    return "\n".join(out)


def write_session(session: Session) -> Path:
    """Write ``session.folder/session.toml`` atomically; returns its path."""
    session.folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(session.path, session_to_toml(session))
    return session.path
