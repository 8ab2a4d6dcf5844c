"""Read a calibration folder back (IO): ``summary.json`` + ``profiles.csv`` -> builder rows.

docs/FORMATS.md section 5 (``cdrf-calibration/1``): ``summary.json`` gives each sphere's radius and
measured theta span and the view falloff; ``profiles.csv`` one row per sphere, theta bin and
channel (columns sphere_id, radius_mm, theta_deg, radiance, radiance_corrected, stderr,
n_pixels, state, and ``channel``: gray, or R, G, B; absent means gray). This is how ``lut build``
rebuilds a LUT without the photographs. Every problem a person can fix is a :class:`UserError`
naming the file, the key or line, and what was expected.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import UserError
from core.falloff import from_mapping
from lut.build import ProfileRow, check_flat_shape

CALIB_FORMAT = "cdrf-calibration/1"
CSV_COLUMNS = ("sphere_id", "radius_mm", "theta_deg", "radiance_corrected", "stderr", "state")
CHANNEL_SETS = {"gray": ("gray",), "rgb": ("R", "G", "B")}


@dataclass(frozen=True)
class Calibration:
    """What ``lut build`` needs from a calibration folder.

    Attributes
    ----------
    rows : list of ProfileRow
        One per sphere, sorted by kappa; values (T, 1) for gray or (T, 3) for R, G, B.
    channels : {"gray", "rgb"}
        What the rows hold.
    view_falloff : dict
        The model and its parameters only (``{"model": "fresnel", "eta": 1.41}``).
    source : dict
        ``{"session": NAME}`` where the summary names one.
    warnings : list of str
    """
    rows: list
    channels: str
    view_falloff: dict
    source: dict
    warnings: list
    flat_shape: tuple | None = None      # (theta_deg, shape): summary.json flat_shape, the flat limit's shape


def _number(where: str, key: str, value, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UserError(where, f"key '{key}': expected a finite number, got {value!r}")
    if positive and not value > 0:
        raise UserError(where, f"key '{key}': expected a number > 0, got {value!r}")
    return float(value)


def read_view_falloff(vf, where: str) -> dict:
    """The model and its parameters from a summary's ``view_falloff``: statistics dropped, checked
    (:func:`core.falloff.from_mapping`, the one validation, which the shader snippets use too).

    An optional ``per_channel`` (``calibrate --channels rgb`` where R, G and B differ) holds
    ``{"R": {...}, "G": {...}, "B": {...}}``, each the same model's parameters for one channel;
    the scalar keys beside it stay the channel-averaged fit (what older readers use).
    """
    return from_mapping(vf, where).to_mapping()


def read_summary(path: Path) -> dict:
    """``summary.json`` checked: format, spheres (id, radius_mm, theta_measured_deg), view_falloff."""
    where = str(path)
    if not path.is_file():
        raise UserError(where, "no such file", hint="run 'calibrate SESSION' first, or pass the calib folder")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(where, f"malformed JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise UserError(where, "expected a JSON object")
    if summary.get("format") != CALIB_FORMAT:
        raise UserError(where, f"key 'format': expected \"{CALIB_FORMAT}\", got {summary.get('format')!r}")
    for key in ("spheres", "view_falloff"):
        if key not in summary:
            raise UserError(where, f"key '{key}': missing")
    spheres = summary["spheres"]
    if not isinstance(spheres, list) or not spheres:
        raise UserError(where, f"key 'spheres': expected a non-empty list, got {spheres!r}")
    for i, s in enumerate(spheres):
        key = f"spheres[{i}]"
        if not isinstance(s, dict):
            raise UserError(where, f"key '{key}': expected an object")
        for k in ("id", "radius_mm", "theta_measured_deg"):
            if k not in s:
                raise UserError(where, f"key '{key}.{k}': missing")
        if not isinstance(s["id"], str) or not s["id"]:
            raise UserError(where, f"key '{key}.id': expected a non-empty string, got {s['id']!r}")
        _number(where, f"{key}.radius_mm", s["radius_mm"], positive=True)
        span = s["theta_measured_deg"]
        if (not isinstance(span, list) or len(span) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in span)
                or not 0.0 <= span[0] < span[1] <= 180.0):
            raise UserError(where, f"key '{key}.theta_measured_deg': expected [lo, hi] with 0 <= lo < hi <= 180, "
                            f"got {span!r}")
    ids = [s["id"] for s in spheres]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise UserError(where, f"key 'spheres': id {dup[0]!r} appears more than once")
    read_view_falloff(summary["view_falloff"], where)
    return summary


def _csv_value(where: str, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UserError(where, f"line {line}: column '{column}': expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UserError(where, f"line {line}: column '{column}': expected a finite number, got {text!r}")
    return value


def _summary_tiles(summary: dict, *, where: str) -> dict:
    """summary.json's ``tiles`` (the measured kappa = 0 rows) as id -> entry, checked."""
    tiles = summary.get("tiles", [])
    if not isinstance(tiles, list):
        raise UserError(where, f"key 'tiles': expected a list, got {tiles!r}")
    out = {}
    for i, t in enumerate(tiles):
        span = t.get("theta_measured_deg") if isinstance(t, dict) else None
        if (not isinstance(t, dict) or not isinstance(t.get("id"), str) or not t["id"] or not isinstance(span, list)
                or len(span) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in span)
                or not 0.0 <= span[0] < span[1] <= 180.0):
            raise UserError(where, f"key 'tiles[{i}]': expected an object with an id and theta_measured_deg [lo, hi]")
        if t["id"] in {s["id"] for s in summary["spheres"]} or t["id"] in out:
            raise UserError(where, f"key 'tiles[{i}].id': {t['id']!r} appears more than once")
        out[t["id"]] = t
    return out


def read_profiles_csv(path: Path, summary: dict, *, channels: str | None = None) -> tuple[list[ProfileRow], str]:
    """Builder rows from ``profiles.csv``, one per sphere of ``summary``; returns (rows, channels).

    ``channels``: ``"gray"`` (gray rows, or the mean of R, G, B where only those are present),
    ``"rgb"`` (needs R, G, B rows), or None for what the file holds (R, G, B if present).
    """
    where = str(path)
    if not path.is_file():
        raise UserError(where, "no such file", hint="run 'calibrate SESSION' first, or pass the calib folder")
    if channels not in (None, "gray", "rgb"):
        raise ValueError(f"channels: expected None, 'gray' or 'rgb', got {channels!r}")
    spans = {s["id"]: s for s in summary["spheres"]}
    tiles = _summary_tiles(summary, where=str(path.parent / "summary.json"))
    spans.update(tiles)
    data: dict[tuple[str, str], list] = {}
    radius: dict[str, float] = {}
    states: dict[str, dict[float, bool]] = {}
    modelled: dict[str, set[float]] = {}
    material: dict[str, set[float]] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise UserError(where, f"line 1: missing column(s) {', '.join(missing)}; expected {', '.join(CSV_COLUMNS)}")
        for row in reader:
            line = reader.line_num
            sid = row["sphere_id"]
            if sid not in spans:
                raise UserError(where, f"line {line}: column 'sphere_id': {sid!r} is not a sphere of summary.json "
                                f"(have {', '.join(spans)})")
            if sid in tiles:                              # a flat tile's row: kappa = 0, radius "inf"
                if row["radius_mm"].strip() != "inf":
                    raise UserError(where, f"line {line}: column 'radius_mm': expected inf for tile {sid!r}, "
                                    f"got {row['radius_mm']!r}")
                r = math.inf
            else:
                r = _csv_value(where, line, "radius_mm", row["radius_mm"])
            if sid not in tiles and abs(r - float(spans[sid]["radius_mm"])) > 1e-6 * r:
                raise UserError(where, f"line {line}: column 'radius_mm': {r:g} for sphere {sid!r}, "
                                f"summary.json says {spans[sid]['radius_mm']:g}")
            radius[sid] = r
            theta = _csv_value(where, line, "theta_deg", row["theta_deg"])
            if not 0.0 <= theta <= 180.0:
                raise UserError(where, f"line {line}: column 'theta_deg': expected 0..180, got {theta:g}")
            value = _csv_value(where, line, "radiance_corrected", row["radiance_corrected"])
            if value < 0:
                raise UserError(where, f"line {line}: column 'radiance_corrected': expected >= 0, got {value:g}")
            se = _csv_value(where, line, "stderr", row["stderr"])
            if se < 0:
                raise UserError(where, f"line {line}: column 'stderr': expected >= 0, got {se:g}")
            state = row["state"]
            if state not in ("measured", "filled", "material"):
                raise UserError(where, f"line {line}: column 'state': expected measured, filled or material, "
                                f"got {state!r}")
            ch = (row.get("channel") or "gray").strip()
            if ch not in ("gray", "R", "G", "B"):
                raise UserError(where, f"line {line}: column 'channel': expected gray, R, G or B, got {ch!r}")
            model_text = (row.get("model_stderr") or "").strip()        # optional column (newer calibrations)
            model = _csv_value(where, line, "model_stderr", model_text) if model_text else 0.0
            if model < 0:
                raise UserError(where, f"line {line}: column 'model_stderr': expected >= 0, got {model:g}")
            data.setdefault((sid, ch), []).append((theta, value, se, model))
            states.setdefault(sid, {})[theta] = states.get(sid, {}).get(theta, False) or state == "measured"
            if state == "material":
                material.setdefault(sid, set()).add(theta)
            if (row.get("on_view_model") or "").strip() == "1":          # optional column (newer calibrations)
                modelled.setdefault(sid, set()).add(theta)
    absent = [sid for sid in spans if sid not in radius]
    if absent:
        raise UserError(where, f"no rows for sphere {absent[0]!r} of summary.json")
    have = {ch for _, ch in data}
    if channels is None:
        channels = "rgb" if {"R", "G", "B"} <= have else "gray"
    if channels == "rgb" and not {"R", "G", "B"} <= have:
        raise UserError(where, f"column 'channel': --channels rgb needs R, G and B rows, the file has "
                        f"{', '.join(sorted(have))}", hint="calibrate with '--channels rgb', or build gray")
    use = ("gray",) if channels == "gray" and "gray" in have else CHANNEL_SETS["rgb"]
    if not set(use) <= have:
        raise UserError(where, f"column 'channel': expected gray or R, G, B rows, the file has {', '.join(sorted(have))}")
    rows = []
    for sid, s in spans.items():
        cols = []
        theta_ref = None
        for ch in use:
            if (sid, ch) not in data:
                raise UserError(where, f"no {ch} rows for sphere {sid!r}")
            arr = np.array(sorted(data[(sid, ch)]))
            if np.any(np.diff(arr[:, 0]) <= 0):
                raise UserError(where, f"sphere {sid!r} channel {ch}: theta_deg {arr[np.argmin(np.diff(arr[:, 0])), 0]:g} "
                                f"appears twice")
            if theta_ref is not None and (arr.shape[0] != theta_ref.size or not np.allclose(arr[:, 0], theta_ref)):
                raise UserError(where, f"sphere {sid!r}: channel {ch} has other theta bins than channel {use[0]}")
            theta_ref = arr[:, 0]
            cols.append(arr)
        if theta_ref.size < 2:
            raise UserError(where, f"sphere {sid!r}: expected at least 2 theta bins, got {theta_ref.size}")
        values = np.stack([c[:, 1] for c in cols], axis=1)
        stderr = np.stack([c[:, 2] for c in cols], axis=1)
        model_stderr = np.stack([c[:, 3] for c in cols], axis=1)
        measured = np.array([states[sid][t] for t in theta_ref])
        on_model = np.array([t in modelled.get(sid, ()) for t in theta_ref])
        from_material = np.array([t in material.get(sid, ()) for t in theta_ref]) & ~measured
        lo, hi = (float(v) for v in s["theta_measured_deg"])
        rows.append(ProfileRow(kappa_per_mm=1.0 / radius[sid], theta_deg=theta_ref, values=values, stderr=stderr,
                               measured=measured, theta_measured_deg=(lo, hi), modelled=on_model,
                               model_stderr=model_stderr, material=from_material if from_material.any() else None))
    rows.sort(key=lambda r: r.kappa_per_mm)
    return rows, channels


def read_calibration(calib_dir, *, channels: str | None = None) -> Calibration:
    """Read ``CALIB_DIR/summary.json`` and ``CALIB_DIR/profiles.csv``.

    Raises
    ------
    UserError
        A missing folder or file, a wrong format tag, a missing key or column, a bad number.
    """
    folder = Path(calib_dir)
    if not folder.is_dir():
        raise UserError(str(folder), "no such folder", hint="pass the calib folder that 'calibrate' wrote")
    summary = read_summary(folder / "summary.json")
    rows, chans = read_profiles_csv(folder / "profiles.csv", summary, channels=channels)
    vf = read_view_falloff(summary["view_falloff"], str(folder / "summary.json"))
    source = {"session": summary["session"]} if isinstance(summary.get("session"), str) else {}
    warnings = []
    if summary.get("channels") in CHANNEL_SETS and summary["channels"] != chans:
        warnings.append(f"{folder / 'summary.json'}: calibrated as {summary['channels']}, building {chans}")
    if chans == "gray" and "per_channel" in vf:      # a gray LUT shades with the channel-averaged falloff
        vf = {k: v for k, v in vf.items() if k != "per_channel"}
        warnings.append(f"{folder / 'summary.json'}: view falloff fitted per channel; the gray LUT takes the "
                        "channel-averaged one")
    return Calibration(rows=rows, channels=chans, view_falloff=vf, source=source, warnings=warnings,
                       flat_shape=read_flat_shape(summary.get("flat_shape"), str(folder / "summary.json")))


def read_flat_shape(doc, where: str) -> tuple | None:
    """summary.json's ``flat_shape`` (the flat limit's theta shape from the fitted medium) as (theta_deg, shape),
    None where absent; a UserError naming the file and the key where it is not what calibrate writes."""
    if doc is None:
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("theta_deg"), list) or not isinstance(doc.get("shape"), list):
        raise UserError(where, "key 'flat_shape': expected {\"theta_deg\": [...], \"shape\": [...]}")
    try:
        return check_flat_shape(doc["theta_deg"], doc["shape"])
    except (TypeError, ValueError) as exc:
        raise UserError(where, f"key 'flat_shape': {str(exc).removeprefix('flat_shape: ')}") from None
