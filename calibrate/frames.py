"""A shot's linear frame: dark subtracted, the session's camera, the channels asked for (IO).

The corrections every shot takes (darks, flat field, read noise, hot pixels; :func:`read_corrections`)
and the few calls that turn a decoded mosaic into the values the steps measure; shared by the
spheres (``calibrate.pipeline``) and the tiles (``calibrate.tile``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import UserError
from core.optics import PinholeCamera
from core.stats import MAD_SIGMA
from acquire.session import Session, Shot
from calibrate.color import camera_to_xyz_matrix, luminance
from calibrate.options import CHANNELS
from calibrate.rawio import RawFrame, RawMosaic, load_frame, open_frame, superpixels


def camera_for(session: Session, frame: RawFrame) -> PinholeCamera:
    rows, cols = frame.frame_shape
    return PinholeCamera.from_sensor(width_px=cols, height_px=rows, sensor_width_mm=session.camera.sensor_width_mm,
                                     focal_length_mm=session.camera.focal_length_mm,
                                     principal_point_px=session.camera.principal_point_px,
                                     distortion=session.camera.distortion)


@dataclass(frozen=True)
class Corrections:
    """Dark frames (mean signal per exposure time, DN), their means, a flat field (quad gain, median 1), read noise."""
    darks: dict
    flat: np.ndarray | None
    read_noise_dn: float
    dark_means: dict = field(default_factory=dict)
    hot_quads: np.ndarray | None = None     # (rows // 2, cols // 2) quads with a photosite clipped in a dark


def hot_quads(groups: dict) -> np.ndarray | None:
    """Quads holding a photosite at the white level in a dark frame (a hot or stuck pixel: clipped in
    every shot, but no sign of over-exposure), or None when no dark is held as its mosaic or none is hot."""
    hot = None
    for v in groups.values():
        for mos in v:
            m = np.asarray(mos.mosaic) >= mos.white_level
            if m.any():
                h, w = m.shape[0] // 2 * 2, m.shape[1] // 2 * 2
                q = m[0:h:2, 0:w:2] | m[0:h:2, 1:w:2] | m[1:h:2, 0:w:2] | m[1:h:2, 1:w:2]
                hot = q if hot is None else hot | q
    return hot


def read_corrections(session: Session) -> Corrections:
    """Darks (a single dark per exposure time is held as its mosaic and linearised per window), flat, read noise."""
    groups: dict[float, list[RawMosaic]] = {}
    shape = None
    first = None
    for shot in session.shots:
        if shot.kind != "dark":
            continue
        mos, _ = open_frame(session.shot_path(shot), allow_srgb=True)
        if shape is not None and mos.shape != shape:
            raise UserError(str(mos.path), f"dark frame is {mos.shape[1]}x{mos.shape[0]} px, "
                            f"{first} is {shape[1]}x{shape[0]} px", hint="take every dark with the same camera")
        shape, first = mos.shape, mos.path.name
        groups.setdefault(shot.exposure_s or 0.0, []).append(mos)
    darks = {t: (v[0] if len(v) == 1 else np.mean([m.frame().signal_dn for m in v], axis=0, dtype=np.float32))
             for t, v in groups.items()}
    read_noise = 2.0
    if groups:
        one = next(iter(groups.values()))[0]
        rows, cols = one.shape                             # a central window of about 1 M photosites will do
        y0, x0 = max(rows // 2 - 512, 0) // 2 * 2, max(cols // 2 - 512, 0) // 2 * 2
        sig = one.frame((y0, min(y0 + 1024, rows), x0, min(x0 + 1024, cols))).signal_dn
        med = float(np.median(sig))
        read_noise = max(float(np.median(np.abs(sig - med))) * MAD_SIGMA, 0.5)
    flats = [s for s in session.shots if s.kind == "flat"]
    flat = None
    dark_means = {t: mean_signal(d) for t, d in darks.items()}
    if flats:
        acc = None
        held = Corrections(darks=darks, flat=None, read_noise_dn=read_noise, dark_means=dark_means)
        for shot in flats:
            where = str(session.shot_path(shot))
            frame = load_frame(session.shot_path(shot), allow_srgb=True)[0]
            if shape is not None and frame.frame_shape != shape:
                raise UserError(where, f"flat field is {frame.frame_shape[1]}x{frame.frame_shape[0]} px, "
                                f"{first} is {shape[1]}x{shape[0]} px", hint="take every flat with the same camera")
            if shot.exposure_s is not None:     # its dark signal too (the dark current of a long flat)
                frame = subtract_dark(frame, shot.exposure_s, held, where)
            rgb, sat = superpixels(frame)
            if sat.mean() > 0.01:
                raise UserError(where, f"flat field is {100 * sat.mean():.1f}% clipped "
                                "(limit 1%)", hint="shorten the flat's exposure")
            acc = rgb if acc is None else acc + rgb
        g = _fill_clipped(np.where(np.all(np.isfinite(acc), axis=2), np.nan_to_num(acc).mean(axis=2), np.nan))
        where = ", ".join(str(session.shot_path(f)) for f in flats)
        median = float(np.nanmedian(g)) if np.any(np.isfinite(g)) else float("nan")
        if not median > 0:
            raise UserError(where, f"flat field is dark (median signal {median:.3g} DN after the dark, "
                            "expected > 0)", hint="light the diffuser and lengthen the flat's exposure")
        flat = (g / median).astype(np.float32)
        if not np.all(np.isfinite(flat)) or flat.min() <= 0.05:
            low = float(np.nanmin(flat)) if np.any(np.isfinite(flat)) else float("nan")
            raise UserError(where, "flat field has dark or invalid regions "
                            f"(minimum gain {low:.3f}, limit 0.05)", hint="clean the diffuser and light it evenly")
    return Corrections(darks=darks, flat=flat, read_noise_dn=read_noise, dark_means=dark_means,
                       hot_quads=hot_quads(groups))


def _fill_clipped(g: np.ndarray) -> np.ndarray:
    """A flat's gain (quads) with its few clipped quads (NaN: a hot pixel, at most 1 % of them) given
    the median of their 5x5 neighbourhood; a neighbourhood clipped whole stays NaN (and is refused)."""
    bad = np.argwhere(~np.isfinite(g))
    if not bad.size:
        return g
    out = g.copy()
    for y, x in bad:
        win = g[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3]
        if np.isfinite(win).any():
            out[y, x] = np.nanmedian(win)
    return out


def mean_signal(dark) -> float:
    """Mean dark signal (DN) of a dark's mosaic or of a mean dark frame."""
    if isinstance(dark, RawMosaic):
        return float(np.mean(dark.mosaic, dtype=np.float64) - np.mean(dark.black_dn, dtype=np.float64))
    return float(np.mean(dark, dtype=np.float64))


def subtract_dark(frame: RawFrame, exposure_s: float, corr: Corrections, where: str) -> RawFrame:
    """Subtract the dark frame taken at this exposure time; for other times, the mean dark rate times t.

    Scaling a per-pixel dark frame to another exposure would scale its read noise with it (20x
    for a 1 s shot with 50 ms darks), so only the mean dark current is carried across exposure times.
    ``frame`` may be a window of its shot: the dark's same window is subtracted. In place: pass a
    frame of its own (as :meth:`RawMosaic.frame` makes).
    """
    if not corr.darks:
        return frame
    t = min(corr.darks, key=lambda k: abs(k - exposure_s))
    d = corr.darks[t]
    rows, cols = frame.frame_shape
    if d.shape != (rows, cols):
        raise UserError(where, f"dark frame is {d.shape[1]}x{d.shape[0]} px but this shot is "
                        f"{cols}x{rows} px", hint="take darks with the same camera settings")
    sig = frame.signal_dn
    if abs(t - exposure_s) <= 0.01 * exposure_s:
        (y0, x0), (h, w) = frame.origin, frame.shape
        if isinstance(d, RawMosaic):         # its photosites, then its black level back (origin is even)
            sig -= d.mosaic[y0:y0 + h, x0:x0 + w]
            for dy in range(2):
                for dx in range(2):
                    sig[dy::2, dx::2] += d.black_dn[dy, dx]
        else:
            sig -= d[y0:y0 + h, x0:x0 + w]
        return frame
    rate = corr.dark_means[t] / t if t > 0 else 0.0
    sig -= np.float32(rate * exposure_s)
    return frame


def exposure_of(shot: Shot, where: str) -> float:
    if shot.exposure_s is None:
        raise UserError(where, "key 'exposure_s': missing, and this RAW file carries no exposure time we read",
                        hint="add exposure_s (seconds) to the shot in session.toml")
    return shot.exposure_s


def linear_frame(session: Session, shot: Shot, mos: RawMosaic, corr: Corrections, window=None) -> RawFrame:
    """The linear frame of a held mosaic (or of ``window`` of it), its dark subtracted."""
    where = str(session.shot_path(shot))
    return subtract_dark(mos.frame(window), exposure_of(shot, where), corr, where)


def channel_values(vals: np.ndarray, channels: str, frame: RawFrame) -> np.ndarray:
    """Per-pixel values (N, 3) white-balanced camera RGB -> the requested channels (N, C)."""
    if channels == "gray":
        return vals.mean(axis=1, keepdims=True)
    if channels == "rgb":
        return vals
    if channels == "luminance":
        return luminance(vals, camera_to_xyz_matrix(frame.color_matrix, frame.wb))
    raise ValueError(f"channels: expected one of {', '.join(CHANNELS)}, got {channels!r}")

