"""``calibrate SESSION``: RAW shots of spheres -> fitted geometry -> theta profiles at phi = 0 (orchestration).

Calls IO (session, RAW decoding) and core (silhouette, profiles) and reports progress through a
callback. Writing the files is ``calibrate.outputs``; building the LUT is ``lut.build``.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import UserError
from core.optics import PinholeCamera, intersect_sphere
from core.stats import MAD_SIGMA
from acquire.session import Session, Shot, SphereSpec, read_session
from calibrate import qa
from calibrate.hdr import Exposure, merge_exposures
from calibrate.profiles import (PAPER_C_DEG, BinnedSamples, FalloffFit, ThetaProfile, bin_samples, coarsen,
                                correct_profile, fill_theta, fit_view_falloff, min_phi_per_theta,
                                profile_model_terms)
from calibrate.rawio import RawFrame, RawMosaic, full_green, load_frame, open_frame, superpixels
from calibrate.silhouette import SilhouetteError, SphereFit, fit_sphere_silhouette, rough_outline

CHANNELS = ("gray", "luminance", "rgb")


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of a calibration run (the CLI's flags).

    channels : "gray" (mean of R, G, B, as the paper), "luminance" (CIE Y from the camera's colour
        matrix, via colour-science) or "rgb" (one profile per channel).
    allow_srgb : accept 8-bit sRGB images (decoded with the sRGB transfer function, with a warning).
    fast : fit the silhouette on the half-size green plane instead of the full-resolution one.
    view_model : "gaussian" (paper), "fresnel" (dielectric exit transmittance) or "auto" (the one
        whose fit leaves the smaller residual; both are reported).
    theta_bin_deg, phi_bin_deg : bin widths.
    phi_max_deg : bins seen more obliquely than this are not used (V is small there and the
        correction amplifies every error).
    edge_margin_px : pixels within this distance (full-resolution px) of the silhouette are excluded:
        their 2x2 quad straddles the edge.
    limb_eta : refractive index of the limb model for the silhouette's bias correction (None: off).
    pixel_stride : sample every n-th quad along each axis of a sphere (1: all; 2: a quarter, faster;
        0: auto, every quad up to about AUTO_STRIDE_QUADS quads in the sphere's box, a stride beyond).
    workers : spheres calibrated at once, in threads (0: one per CPU core, at most 4; 1: one at a time).
        The results do not depend on it.
    per_channel_falloff : with channels "rgb", correct each channel with its own fit of the view model
        where the channels differ by more than 3 standard errors (the per-channel fits are reported
        either way; see calibrate.profiles.adopt_per_channel for why this is off by default).
    """
    channels: str = "gray"
    view_model: str = "auto"
    theta_bin_deg: float = 1.0
    phi_bin_deg: float = 2.0
    phi_max_deg: float = 80.0
    edge_margin_px: float = 2.5
    min_count: int = 3
    min_count_fit: int = 3
    limb_eta: float | None = 1.44
    clip_limit: float = 0.005
    prefer_normal_deg: float | None = 30.0
    near_normal_deg: float = 25.0
    leak_limit: float = 0.01
    light_disagreement_limit_deg: float = 1.0
    check_polarization: bool = False
    allow_srgb: bool = False
    fast: bool = False
    pixel_stride: int = 0
    workers: int = 0
    per_channel_falloff: bool = False
    accept_metadata_mismatch: bool = False
    accept_changed_files: bool = False
    accept_nonfinite_pixels: bool = False

    def __post_init__(self):
        if not (isinstance(self.pixel_stride, int) and 0 <= self.pixel_stride <= 16):
            raise ValueError(f"pixel_stride: expected an integer 0..16, got {self.pixel_stride!r}")
        if not (isinstance(self.workers, int) and self.workers >= 0):
            raise ValueError(f"workers: expected an integer >= 0, got {self.workers!r}")
        if self.channels not in CHANNELS:
            raise ValueError(f"channels: expected one of {', '.join(CHANNELS)}, got {self.channels!r}")
        if self.view_model not in ("auto", "gaussian", "fresnel", "fresnel-tilt", "paper"):
            raise ValueError(f"view_model: expected auto, gaussian, fresnel, fresnel-tilt or paper, "
                             f"got {self.view_model!r}")


@dataclass
class SphereResult:
    spec: SphereSpec
    fit: SphereFit
    binned: BinnedSamples
    profile: ThetaProfile | None = None
    beta_apparent_rad: float = 0.0
    pixels_used: int = 0
    shots: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    theta_measured_deg: tuple[float, float] = (math.nan, math.nan)
    image_preview: np.ndarray | None = None     # half-size gray of the silhouette shot, for the report
    group_binned: list = field(default_factory=list)   # per (turntable angle, light) group, when several
    fits: list = field(default_factory=list)           # the silhouette fit of each group
    spread_rel: float | None = None                    # RMS relative spread between the groups' profiles
    polarization: object | None = None                 # calibrate.polarization.PolarizationCheck
    camera: PinholeCamera | None = None                # full-resolution intrinsics of the sphere's shots
    binned_tilt: BinnedSamples | None = None           # the same samples, phi bins split by tilt class
    preview_offset: tuple[int, int] = (0, 0)           # (row, col) of image_preview's first quad
    light_directions: int = 1                          # distinct light directions among its shots
    pixel_stride: int = 1                              # every n-th quad along each axis was sampled


@dataclass
class CalibrationResult:
    session: Session
    options: CalibrationOptions
    spheres: list[SphereResult]
    falloff: FalloffFit
    falloff_alternatives: dict
    camera: PinholeCamera
    warnings: list[str] = field(default_factory=list)
    waived_checks: list[dict] = field(default_factory=list)   # shot checks an option accepted (integrity)
    tiles: list = field(default_factory=list)          # calibrate.tile.TileResult: the measured kappa = 0 rows

    @property
    def channel_names(self) -> tuple[str, ...]:
        return {"gray": ("gray",), "luminance": ("Y",)}.get(self.options.channels, ("R", "G", "B"))


def _camera_for(session: Session, frame: RawFrame) -> PinholeCamera:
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


def _hot_quads(groups: dict) -> np.ndarray | None:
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


def _corrections(session: Session) -> Corrections:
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
    if flats:
        acc = None
        for shot in flats:
            rgb, sat = superpixels(load_frame(session.shot_path(shot), allow_srgb=True)[0])
            if sat.mean() > 0.01:
                raise UserError(str(session.shot_path(shot)), f"flat field is {100 * sat.mean():.1f}% clipped "
                                "(limit 1%)", hint="shorten the flat's exposure")
            acc = rgb if acc is None else acc + rgb
        g = np.nanmean(acc, axis=2)
        flat = (g / np.nanmedian(g)).astype(np.float32)
        if not np.all(np.isfinite(flat)) or flat.min() <= 0.05:
            raise UserError(str(session.shot_path(flats[0])), "flat field has dark or invalid regions "
                            f"(minimum gain {np.nanmin(flat):.3f}, limit 0.05)")
    return Corrections(darks=darks, flat=flat, read_noise_dn=read_noise,
                       dark_means={t: _mean_signal(d) for t, d in darks.items()}, hot_quads=_hot_quads(groups))


def _mean_signal(dark) -> float:
    """Mean dark signal (DN) of a dark's mosaic or of a mean dark frame."""
    if isinstance(dark, RawMosaic):
        return float(np.mean(dark.mosaic, dtype=np.float64) - np.mean(dark.black_dn, dtype=np.float64))
    return float(np.mean(dark, dtype=np.float64))


def _subtract_dark(frame: RawFrame, exposure_s: float, corr: Corrections, where: str) -> RawFrame:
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


def _exposure(shot: Shot, where: str) -> float:
    if shot.exposure_s is None:
        raise UserError(where, "key 'exposure_s': missing, and this RAW file carries no exposure time we read",
                        hint="add exposure_s (seconds) to the shot in session.toml")
    return shot.exposure_s


def _to_full_plane(fit: SphereFit, cam: PinholeCamera, radius_mm: float) -> SphereFit:
    """A fit made on the half-size plane, its ellipse and edge points expressed on the full-resolution one."""
    from dataclasses import replace
    from core.optics import conic_to_ellipse, sphere_conic
    (ex, ey), axes, ang = conic_to_ellipse(sphere_conic(cam, fit.centre_mm, radius_mm))
    return replace(fit, ellipse_centre_px=(ex, ey), ellipse_axes_px=axes, ellipse_angle_deg=ang,
                   rms_px=2 * fit.rms_px, edge_points_px=2 * fit.edge_points_px + 0.5,
                   edge_width_px=2 * fit.edge_width_px)


def _pick_silhouette_frame(frames):
    """The longest exposure that is not noticeably clipped (else the shortest): the best edge contrast.

    "Noticeably": 2 % of the photosites held, the window about the sphere (or the whole frame of a
    small shot: a small sphere in a large frame could be wholly clipped within 2 % of the frame).
    """
    frames = sorted(frames, key=lambda f: f[1])
    pick = frames[0]
    for f in frames:
        if f[2].saturated_count() < 0.02 * math.prod(f[2].shape):
            pick = f
    return pick


#: the light direction from a highlight is warned about beyond this many of its standard errors
#: (and beyond ``light_disagreement_limit_deg``); the leak, beyond its limit and this many errors
LIGHT_SIGMA = 3.0
LEAK_SIGMA = 3.0


#: ``pixel_stride`` 0 (auto) samples every quad of a sphere's box up to about this many quads, and
#: every n-th along each axis beyond (see bench/bench_calibrate.py for its error and time)
AUTO_STRIDE_QUADS = 300_000


#: a strided sphere with fewer sampled pixels than this is warned about (auto never gets near it)
MIN_STRIDED_PIXELS = 5000


def auto_stride(box: tuple[int, int, int, int]) -> int:
    """The pixel stride of ``pixel_stride`` 0 for an inclusive box of quads."""
    y0, y1, x0, x1 = box
    return max(1, int(round(math.sqrt((y1 - y0 + 1) * (x1 - x0 + 1) / AUTO_STRIDE_QUADS))))


#: frames of more photosites than this are cut to a window about the sphere before linearising
WINDOW_ABOVE_PX = 4_000_000


def _sphere_window(mos: RawMosaic) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) photosites about the sphere in a large frame, from its green photosites
    subsampled to about 1 M; None (the whole frame) for small frames or when nothing is found.

    The window reaches 25 % of the radius plus 16 subsampled pixels and 24 px beyond the rough outline: the
    fit checks that the outline stays clear of its inner sides and the caller retries on the whole
    frame when it does not.
    """
    rows, cols = mos.shape
    if rows * cols <= WINDOW_ABOVE_PX:
        return None
    s = max(1, int(np.ceil(np.sqrt(rows * cols / 4 / 1e6))))
    gy, gx = (int(v[0]) for v in np.nonzero(mos.pattern == 1))
    plane = mos.mosaic[gy::2 * s, gx::2 * s].astype(np.float32) - np.float32(mos.black_dn[gy, gx])
    try:
        (cx, cy), r = rough_outline(plane)
    except SilhouetteError:
        return None
    x, y, rad = gx + 2 * s * cx, gy + 2 * s * cy, 2 * s * r
    pad = 0.25 * rad + 16 * s + 24
    y0, x0 = max(int(y - rad - pad) // 2 * 2, 0), max(int(x - rad - pad) // 2 * 2, 0)
    y1, x1 = min(int(y + rad + pad) + 2, rows), min(int(x + rad + pad) + 2, cols)
    if y1 - y0 < 16 or x1 - x0 < 16:
        return None
    return y0, y1, x0, x1


def _sphere_box(half: PinholeCamera, fit: SphereFit, frame: RawFrame) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1), inclusive, of the quads that can hold the sphere on the half-resolution plane,
    within ``frame`` (the whole frame or the window the fit was made on)."""
    ex, ey = fit.ellipse_centre_px
    a = fit.ellipse_axes_px[0]
    if half.distortion is not None:                       # the outline is not the conic: widen the box
        ex, ey = 2 * half.project(fit.centre_mm) + 0.5
        a = 1.2 * a + 4
    (oy, ox), (h, w) = frame.origin, frame.shape
    hx, hy, ha = (ex - 0.5) / 2, (ey - 0.5) / 2, a / 2 + 2
    x0, x1 = int(max(hx - ha, ox // 2)), int(min(hx + ha, (ox + w) // 2 - 1, half.width_px - 1))
    y0, y1 = int(max(hy - ha, oy // 2)), int(min(hy + ha, (oy + h) // 2 - 1, half.height_px - 1))
    return y0, y1, x0, x1


def _quad_window(box: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The photosites (y0, y1, x0, x1), ends exclusive, of an inclusive box of quads."""
    y0, y1, x0, x1 = box
    return 2 * y0, 2 * y1 + 2, 2 * x0, 2 * x1 + 2


def _pixel_angles(half: PinholeCamera, fit: SphereFit, box, radius_mm: float, light_dir, margin_rad: float,
                  stride: int = 1):
    """Quads of ``box`` (inclusive, half-resolution plane; every ``stride``-th along each axis) inside
    the sphere, minus an edge margin, with their theta and phi (radians).

    Returns the inside mask of the (strided) box, and theta, phi and the geometry of the inside quads.
    """
    y0, y1, x0, x1 = box
    ys, xs = np.mgrid[y0:y1 + 1:stride, x0:x1 + 1:stride]
    rays = half.rays(xs.astype(np.float64), ys.astype(np.float64))
    axis = fit.centre_mm / np.linalg.norm(fit.centre_mm)
    # inside the cone of half-angle beta - margin about the sphere's direction: a dot product per quad
    inside = rays @ axis > np.cos(max(fit.beta_rad - margin_rad, 0.0))
    vv = rays[inside]
    t, nn = intersect_sphere(vv, fit.centre_mm, radius_mm)
    hit = np.isfinite(t)
    if not hit.all():                                   # rounding at the very edge
        inside[inside] = hit
        vv, nn = vv[hit], nn[hit]
    vv = -vv
    ld = np.asarray(light_dir, dtype=np.float64)
    ld = ld / np.linalg.norm(ld)
    # arccos of the clipped dot: within 2e-8 rad of atan2(|a x b|, a . b) at 0 and pi, far below a bin
    cos_t = np.clip(nn @ ld, -1.0, 1.0)
    cos_p = np.clip(np.sum(nn * vv, axis=1), -1.0, 1.0)
    theta, phi = np.arccos(cos_t), np.arccos(cos_p)
    # tilt: cosine of the azimuth between the light's and the view's directions in the tangent plane,
    # (l . v - cos theta cos phi) / (sin theta sin phi)
    norm = np.sqrt(np.maximum(1.0 - cos_t ** 2, 0.0) * np.maximum(1.0 - cos_p ** 2, 0.0))
    tilt = np.where(norm > 1e-9, (vv @ ld - cos_t * cos_p) / np.maximum(norm, 1e-300), 0.0)
    tilt = np.clip(tilt, -1.0, 1.0)
    geo = {"normals": nn, "views": vv, "xy": np.column_stack([xs[inside], ys[inside]]), "tilt": tilt}
    return inside, theta, phi, geo


def _read_window(session: Session, shot: Shot, opts: CalibrationOptions, warnings: list,
                 window) -> tuple[RawMosaic, tuple[int, int, int, int] | None]:
    """Decode one shot and keep ``window`` of its mosaic ("locate": about the sphere, found first).

    The rest of the decoded frame is dropped before the next shot is read. Returns the mosaic
    (or its window) and the window used.
    """
    mos, notes = open_frame(session.shot_path(shot), allow_srgb=opts.allow_srgb,
                            allow_nonfinite=opts.accept_nonfinite_pixels)
    warnings += notes
    if window == "locate":
        window = _sphere_window(mos)
    if window is None:
        return mos, None
    if window[1] > mos.shape[0] or window[3] > mos.shape[1]:
        raise UserError(str(session.shot_path(shot)), f"shot is {mos.shape[1]}x{mos.shape[0]} px, smaller than "
                        "the other shots of its sphere")
    return mos.window(*window), window


def _linear(session: Session, shot: Shot, mos: RawMosaic, corr: Corrections, window=None) -> RawFrame:
    """The linear frame of a held mosaic (or of ``window`` of it), its dark subtracted."""
    where = str(session.shot_path(shot))
    return _subtract_dark(mos.frame(window), _exposure(shot, where), corr, where)


def _polarization(session, spec, par_shots, corr, box, inside, cross_vals, geo, ld, frame0, warnings, opts, stride,
                  frame0_fit):
    """Decode and merge the parallel shots of one group and compare them with the cross ones."""
    from calibrate.color import camera_to_xyz_matrix, d65_xy
    from calibrate.polarization import check_polarization

    exps = []
    for shot in par_shots:
        where = str(session.shot_path(shot))
        mos, _ = _read_window(session, shot, opts, warnings, _quad_window(box))
        if mos.frame_shape != frame0.frame_shape:
            raise UserError(where, "parallel shot differs in size from the cross shots of its sphere")
        rgb, sat = superpixels(_linear(session, shot, mos, corr), centre_rb=opts.channels == "rgb")
        k = stride
        exps.append(Exposure(rgb[::k, ::k], sat[::k, ::k], _exposure(shot, where)))
    merged = merge_exposures(exps, white_dn=frame0.white_dn * frame0.wb, read_noise_dn=corr.read_noise_dn)
    par_vals = merged.radiance[inside]
    if corr.flat is not None:
        y0, y1, x0, x1 = box
        par_vals = par_vals / corr.flat[y0:y1 + 1:k, x0:x1 + 1:k][inside][:, None]
    # the normals are known as well as the outline: its centre and radius each to about the edge
    # points' RMS (measured centre errors on the simulator: up to half of it), over its radius
    r_px = max(float(frame0_fit.ellipse_axes_px[0]), 1.0)
    normal_se = math.sqrt(2.0) * frame0_fit.rms_px / r_px
    try:
        chk = check_polarization(cross_vals, par_vals, geo["xy"], geo["normals"], geo["views"], ld,
                                 to_xyz=camera_to_xyz_matrix(frame0.color_matrix, frame0.wb), illuminant_xy=d65_xy(),
                                 normal_stderr_rad=normal_se)
    except ValueError as exc:
        warnings.append(f"sphere {spec.id}: cross-polarization check not possible: {exc}")
        return None
    limit = max(opts.light_disagreement_limit_deg, LIGHT_SIGMA * chk.light_stderr_deg)
    if chk.light_disagreement_deg > limit:
        warnings.append(f"sphere {spec.id}: the highlight puts the light {chk.light_disagreement_deg:.2f} "
                        f"+- {chk.light_stderr_deg:.2f} deg from the session's direction "
                        f"({chk.light_disagreement_sigma:.1f} sigma; limit {limit:.2f} deg, the larger of "
                        f"{opts.light_disagreement_limit_deg:g} deg and {LIGHT_SIGMA:g} sigma): measure the light's "
                        "direction again and correct [light] direction in session.toml")
    return chk


def _group_frames(session: Session, group: list[Shot], opts: CalibrationOptions, warnings: list, progress,
                  window="locate") -> list[tuple[Shot, float, RawMosaic]]:
    """(shot, exposure, mosaic) of a group's shots in their order, each held as a window about the
    sphere (located on the longest exposure, read first) or whole (``window=None``)."""
    order = sorted(range(len(group)), key=lambda i: -(group[i].exposure_s or 0.0))
    out: dict[int, tuple] = {}
    for i in order:
        shot = group[i]
        where = str(session.shot_path(shot))
        mos, window = _read_window(session, shot, opts, warnings, window)
        if out and mos.frame_shape != next(iter(out.values()))[2].frame_shape:
            raise UserError(where, "the shots of one sphere differ in size")
        out[i] = (shot, _exposure(shot, where), mos)
        progress(f"decoded {shot.file}")
    return [out[i] for i in range(len(group))]


def _fit_group(session: Session, spec: SphereSpec, frames, cam: PinholeCamera, ld, corr: Corrections,
               opts: CalibrationOptions):
    """The silhouette fit on the group's best-exposed shot; returns it and that shot's (linear) frame."""
    shot, _, mos = _pick_silhouette_frame(frames)
    frame = _linear(session, shot, mos, corr)
    (oy, ox), (rows, cols) = frame.origin, frame.frame_shape
    if opts.fast:       # the half-size green plane: 4x fewer pixels, no interpolation
        fit = fit_sphere_silhouette(superpixels(frame)[0][..., 1], cam.scaled(0.5), spec.radius_mm,
                                    limb_eta=opts.limb_eta, light_direction=ld, origin_px=(ox // 2, oy // 2),
                                    frame_shape=(rows // 2, cols // 2))
        return _to_full_plane(fit, cam, spec.radius_mm), frame
    return fit_sphere_silhouette(full_green(frame), cam, spec.radius_mm, limb_eta=opts.limb_eta,
                                 light_direction=ld, origin_px=(ox, oy), frame_shape=(rows, cols)), frame


#: groups of one pose (turntable angle) from which a consensus silhouette is taken: with three or more,
#: the median centre is robust to one group whose light makes a poor outline
CONSENSUS_MIN_GROUPS = 3


def consensus_fits(fits: list[tuple]) -> list:
    """Each group's silhouette fit, replaced by its pose's consensus where one exists.

    ``fits``: (turntable angle, SphereFit) per group. Groups that share a turntable angle photograph
    the sphere where it stands (only the light moved), so they share one true outline: with
    :data:`CONSENSUS_MIN_GROUPS` or more, every such group takes the fit whose centre lies nearest the
    groups' component-wise median (one of the fits, not an average, so every field stays consistent).
    A light that leaves most of the outline dim or lights the limb unlike the limb model can pull one
    group's centre several mm off (on Monte Carlo wax with a sweep: the 15 mm sphere lit from 30 deg,
    3.6 mm; the consensus 0.1 mm).
    """
    out = [f for _, f in fits]
    by_pose: dict = {}
    for i, (angle, _) in enumerate(fits):
        by_pose.setdefault(angle, []).append(i)
    for idx in by_pose.values():
        if len(idx) < CONSENSUS_MIN_GROUPS:
            continue
        centres = np.array([np.asarray(out[i].centre_mm, dtype=np.float64) for i in idx])
        median = np.median(centres, axis=0)
        best = idx[int(np.argmin(np.linalg.norm(centres - median, axis=1)))]
        for i in idx:
            out[i] = out[best]
    return out


def _sphere_samples(session: Session, spec: SphereSpec, shots: list[Shot], corr: Corrections,
                    opts: CalibrationOptions, progress, parallel: list[Shot] = ()) -> SphereResult:
    """Decode a sphere's shots, fit it and sample every valid pixel, one (turntable angle, light) group at a time.

    Within a group the exposures are merged (``calibrate.hdr``); groups are fitted separately (the
    sphere may move when turned) and their samples binned together. Only a window about the
    sphere of each shot is linearised and kept, so time and memory follow the sphere, not the frame.
    """
    groups: dict[tuple, list[Shot]] = {}
    for s in shots:
        groups.setdefault((s.turntable_deg, s.light_direction), []).append(s)
    thetas, phis, values, group_ids, tilts = [], [], [], [], []
    warnings: list[str] = []
    fits, used, strides = [], [], []
    preview = None
    beta_app = 0.0
    pol_check = None
    preview_offset = (0, 0)
    fitted = []
    for gi, ((angle, light), group) in enumerate(groups.items()):
        ld = np.asarray(light or session.light.direction, dtype=np.float64)
        frames = _group_frames(session, group, opts, warnings, progress)
        cam = _camera_for(session, frames[0][2])
        try:
            try:
                fit, pick = _fit_group(session, spec, frames, cam, ld, corr, opts)
            except SilhouetteError:
                if frames[0][2].full_shape is None:
                    raise
                # the window about the sphere was too tight, or its location wrong: read the whole frames
                frames = _group_frames(session, group, opts, warnings, progress, window=None)
                fit, pick = _fit_group(session, spec, frames, cam, ld, corr, opts)
        except SilhouetteError as exc:
            raise UserError(str(frames[0][2].path), f"sphere {spec.id}: {exc}",
                            hint="check the sphere is in the frame, lit, and not touching the image border") from None
        fitted.append([gi, angle, light, group, ld, frames, cam, fit, pick])
    for entry, fit in zip(fitted, consensus_fits([(e[1], e[7]) for e in fitted])):
        entry[7] = fit
    for gi, angle, light, group, ld, frames, cam, fit, pick in fitted:
        used += [shot.file for shot in group]
        fits.append(fit)
        half = cam.scaled(0.5)
        box = _sphere_box(half, fit, pick)
        y0, y1, x0, x1 = box
        win = _quad_window(box)
        # everything after the fit works on the sphere's box of quads
        k = opts.pixel_stride or auto_stride(box)
        strides.append(k)
        ip = [f[2].path for f in frames].index(pick.path)
        # the picked shot is linear already; the others are linearised over the box alone
        quads = [superpixels(pick.crop(*win) if i == ip else _linear(session, shot, mos, corr, win),
                             centre_rb=opts.channels == "rgb") for i, (shot, _, mos) in enumerate(frames)]
        green = quads[ip][0][..., 1]
        sphere_px = green[np.isfinite(green) & (green > fit.background + 8 * fit.noise)]
        if preview is None and k > 1:     # the silhouette shot's own quads (the merge is strided)
            rgb = quads[ip][0]
            preview = np.where(np.all(np.isfinite(rgb), axis=2), np.nan_to_num(rgb).mean(axis=2), np.nan) / frames[ip][1]
            preview_offset = (y0, x0)
        if k > 1:
            quads = [(rgb[::k, ::k], sat[::k, ::k]) for rgb, sat in quads]
        # the brightest unclipped signal (clipped quads are NaN in ``green``); where some clipped, the
        # sphere's peak is at least the white level
        peak = float(np.percentile(sphere_px, 99.9)) if sphere_px.size else 0.0
        n_clipped = int(np.count_nonzero(quads[ip][1]))
        where = str(pick.path)
        gain = 1.0                                      # DN per electron is not known here: shot noise at 1 e/DN
        warnings += qa.check_exposure(peak, pick.white_dn, where=where, clipped=n_clipped > 0,
                                      peak_stderr_dn=math.sqrt(max(peak, 0.0) / gain + corr.read_noise_dn ** 2))
        warnings += qa.check_ambient(fit.background, max(peak, pick.white_dn) if n_clipped else peak, where=where,
                                     background_stderr=fit.background_stderr)
        off_axis = float(np.degrees(np.arccos(fit.centre_mm[2] / np.linalg.norm(fit.centre_mm))))
        # the distance is known as well as the outline's radius: to about the edge points' RMS
        d_se = fit.distance_mm * fit.rms_px / max(float(fit.ellipse_axes_px[0]), 1.0)
        stretch = None
        if cam.distortion is None:      # the outline should be the perspective ellipse: is it bent?
            stretch = qa.outline_stretch(fit.edge_points_px, fit.ellipse_centre_px, fit.ellipse_axes_px,
                                         fit.ellipse_angle_deg)
        warnings += qa.check_position(fit.distance_mm, spec.nominal_distance_mm, off_axis, where=where,
                                      distance_stderr_mm=d_se, stretch_px=stretch)
        exps = [Exposure(rgb, sat, t) for (rgb, sat), (_, t, _) in zip(quads, frames)]
        del quads
        merged = merge_exposures(exps, white_dn=pick.white_dn * pick.wb, read_noise_dn=corr.read_noise_dn)
        del exps
        rad = merged.radiance
        if corr.flat is not None:
            if corr.flat.shape != (pick.frame_shape[0] // 2, pick.frame_shape[1] // 2):
                raise UserError(str(pick.path), "flat field and shot differ in size")
            rad = rad / corr.flat[y0:y1 + 1:k, x0:x1 + 1:k][..., None]
        if preview is None:
            preview = np.where(np.all(np.isfinite(rad), axis=2), np.nan_to_num(rad).mean(axis=2), np.nan)
            preview_offset = (y0, x0)
        # a soft edge mixes the background into the pixels within half its width: those are left out too
        margin_px = opts.edge_margin_px + 0.5 * fit.edge_width_px
        inside, theta, phi, geo = _pixel_angles(half, fit, box, spec.radius_mm, ld, margin_px / cam.focal_px,
                                                stride=k)
        vals = rad[inside]
        par = [p for p in parallel if (p.turntable_deg, p.light_direction) == (angle, light)]
        if par and pol_check is None:
            pol_check = _polarization(session, spec, par, corr, box, inside, vals, geo, ld, pick, warnings, opts,
                                      k, fit)
        del frames
        fitted[gi][5] = None                            # the group's shots are merged: let them go
        clipped = merged.all_clipped[inside]
        if corr.hot_quads is not None and corr.hot_quads.shape == (pick.frame_shape[0] // 2, pick.frame_shape[1] // 2):
            # hot pixels (clipped in a dark too) are left out like clipped ones, but are no over-exposure
            clipped = clipped & ~corr.hot_quads[y0:y1 + 1:k, x0:x1 + 1:k][inside]
        if clipped.mean() > opts.clip_limit:
            if clipped.mean() > 0.5:
                raise UserError(str(pick.path), f"sphere {spec.id}: {100 * clipped.mean():.0f}% of the sphere is "
                                "clipped in every exposure of the bracket", hint="add a shorter exposure")
            warnings.append(f"{pick.path}: {100 * clipped.mean():.1f}% of sphere pixels clipped in every exposure "
                            f"(limit {100 * opts.clip_limit:.1f}%); they are left out")
        vals = _occlusion(vals, theta, geo["xy"], where=f"{pick.path}: sphere {spec.id}", warnings=warnings)
        vals = _channel_values(vals, opts.channels, pick)
        thetas.append(theta)
        tilts.append(geo["tilt"])
        phis.append(phi)
        values.append(vals)
        group_ids.append(np.full(theta.size, gi))
        if gi == 0:
            beta_app = float(np.arctan(fit.ellipse_axes_px[0] / cam.focal_px))
    theta = np.concatenate(thetas)
    phi = np.concatenate(phis)
    vals = np.concatenate(values)
    gid = np.concatenate(group_ids)
    binned = bin_samples(theta, phi, vals, theta_bin_deg=opts.theta_bin_deg, phi_bin_deg=opts.phi_bin_deg)
    binned_tilt = bin_samples(theta, phi, vals, theta_bin_deg=opts.theta_bin_deg, phi_bin_deg=opts.phi_bin_deg,
                              tilt=np.concatenate(tilts), n_tilt=3)
    # the spread between turntable angles (a sphere's inhomogeneity), when the light stayed put
    same_light = len({light for _, light in groups}) == 1
    per_group = [bin_samples(theta[gid == g], phi[gid == g], vals[gid == g], theta_bin_deg=opts.theta_bin_deg,
                             phi_bin_deg=opts.phi_bin_deg) for g in range(len(groups))] \
        if len(groups) > 1 and same_light else []
    # R and B were resampled at the quad centres: neighbouring quads correlate (not quads a stride apart;
    # with groups of both, the errors are widened: overstated rather than understated)
    if opts.channels == "rgb" and min(strides) == 1:
        binned, binned_tilt = _centred_stderr(binned), _centred_stderr(binned_tilt)
        per_group = [_centred_stderr(b) for b in per_group]
    used_px = int(np.isfinite(vals).all(axis=1).sum())
    if max(strides) > 1 and used_px < MIN_STRIDED_PIXELS:
        warnings.append(f"sphere {spec.id}: pixel stride {max(strides)} leaves {used_px} pixels (fewer than "
                        f"{MIN_STRIDED_PIXELS}): its profile and its errors rest on too few; use --pixel-stride 1")
    return SphereResult(spec=spec, fit=fits[0], binned=binned, beta_apparent_rad=beta_app,
                        pixels_used=used_px, shots=used, warnings=warnings,
                        image_preview=preview, group_binned=per_group, fits=fits, polarization=pol_check,
                        camera=cam, binned_tilt=binned_tilt, preview_offset=preview_offset,
                        light_directions=len({s.light_direction for s in shots}), pixel_stride=max(strides))


def _centred_stderr(b: BinnedSamples) -> BinnedSamples:
    """R and B standard errors of bins of centred quads (``superpixels(centre_rb=True)``): the
    scatter of resampled values understates the variance of their mean by ``CENTRED_VARIANCE``
    (measured on sessions with 200 DN read noise: RMS of error / stderr 0.74-1.05 with it, 1.19-1.71
    without). Only for every quad: quads a stride apart share no photosite."""
    from dataclasses import replace
    from calibrate.rawio import CENTRED_VARIANCE
    se = b.stderr.copy()
    se[..., [0, 2]] /= np.sqrt(CENTRED_VARIANCE)
    return replace(b, stderr=se)


def _occlusion(vals: np.ndarray, theta: np.ndarray, xy: np.ndarray, *, where: str, warnings: list,
               lit_deg: float = 60.0, level: float = 0.2, limit: float = 0.01) -> np.ndarray:
    """Leave out lit-side pixels at background level (something in front of the sphere) and say so.

    Where theta < ``lit_deg`` every pixel of a lit sphere is bright: its value over max(cos theta,
    0.25) stays near the lit side's median. A pixel below ``level`` of that is taken as occluded
    (set NaN, so it is not binned); more than ``limit`` of the lit side so is a warning. The dark
    side cannot be told from darkness, so beyond a warning the occluder is taken as straight-edged:
    every pixel at or beyond the occluded lit pixels along the direction from the visible to the
    occluded ones (in the image) is left out too (losing a little data rather than keeping a wrong one).
    """
    gray = vals.mean(axis=1)
    lit = (theta < np.radians(lit_deg)) & np.isfinite(gray)
    if lit.sum() < 50:
        return vals
    ratio = gray / np.maximum(np.cos(theta), 0.25)
    ref = float(np.median(ratio[lit]))
    occluded = lit & (ratio < level * ref)
    frac = occluded.sum() / lit.sum()
    if frac > limit:
        warnings.append(f"{where}: {100 * frac:.1f}% of the lit side is at background level (limit "
                        f"{100 * limit:.0f}%): occluded (a support, a cup?) or shadowed; those pixels are left out")
    if frac > limit:
        d = xy[occluded].mean(axis=0) - xy[lit & ~occluded].mean(axis=0)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        proj = xy @ d
        occluded = occluded | (proj >= proj[occluded].min() - 1.0)
    if occluded.any():
        vals = vals.copy()
        vals[occluded] = np.nan
    return vals


def _channel_values(vals: np.ndarray, channels: str, frame: RawFrame) -> np.ndarray:
    """Per-pixel values (N, 3) white-balanced camera RGB -> the requested channels (N, C)."""
    if channels == "gray":
        return vals.mean(axis=1, keepdims=True)
    if channels == "rgb":
        return vals
    if channels == "luminance":
        from calibrate.color import camera_to_xyz_matrix, luminance
        return luminance(vals, camera_to_xyz_matrix(frame.color_matrix, frame.wb))
    raise ValueError(f"channels: expected one of {', '.join(CHANNELS)}, got {channels!r}")


def _profile(res: SphereResult, falloff: dict, opts: CalibrationOptions, alternatives: list[dict] = ()) -> None:
    b = res.binned_tilt
    raw, corr, se, count = correct_profile(b, falloff, phi_max_deg=opts.phi_max_deg, min_count=opts.min_count,
                                           prefer_normal_deg=opts.prefer_normal_deg)
    raw = correct_profile(res.binned, {"model": "none"}, phi_max_deg=90.0, min_count=opts.min_count)[0]
    min_phi = min_phi_per_theta(b)
    theta = b.theta_centres_deg
    measured = np.isfinite(corr).all(axis=1) & (count >= opts.min_count)
    if measured.sum() < 10:
        raise UserError(f"sphere {res.spec.id}", f"only {int(measured.sum())} theta bins have enough pixels "
                        f"(need 10)", hint="the sphere is too small in the image or too dark")
    idx = np.nonzero(measured)[0]
    lo, hi = idx[0], idx[-1]
    # interior holes are filled too; the measured range is the span of measured bins
    filled, err = fill_theta(theta, np.nan_to_num(corr), np.nan_to_num(se), measured)
    modelled = measured & ~(min_phi <= opts.near_normal_deg)
    terms = profile_model_terms(b, filled, measured, falloff=falloff, alternatives=list(alternatives),
                                phi_max_deg=opts.phi_max_deg, min_count=opts.min_count,
                                prefer_normal_deg=opts.prefer_normal_deg)
    res.profile = ThetaProfile(theta_deg=theta, raw=raw, corrected=filled, stderr=err, count=count, measured=measured,
                               min_phi_deg=min_phi, modelled=modelled, model_terms=terms)
    res.theta_measured_deg = (float(b.theta_edges_deg[lo]), float(b.theta_edges_deg[hi + 1]))
    where = f"sphere {res.spec.id}"
    for c in range(filled.shape[1]):
        res.warnings += qa.check_theta_coverage(theta, count, res.theta_measured_deg, where=where,
                                                values=filled[:, c], stderr=err[:, c], min_count=opts.min_count)
        if res.warnings and "theta sector" in res.warnings[-1]:
            break
    for c in range(filled.shape[1]):
        res.warnings += qa.check_profile_plausible(theta, filled[:, c], err[:, c], measured, where=where)
    if res.group_binned:
        profs = []
        for gb in res.group_binned:
            _, gc, _, gn = correct_profile(gb, falloff, phi_max_deg=opts.phi_max_deg, min_count=opts.min_count)
            profs.append(gc[:, 0])
        profs = np.array(profs)
        both = np.all(np.isfinite(profs), axis=0) & measured
        if both.any():
            mean = profs[:, both].mean(axis=0)
            res.spread_rel = float(np.sqrt(np.mean(profs[:, both].std(axis=0) ** 2)) / np.sqrt(np.mean(mean ** 2)))


def default_workers() -> int:
    """Threads of ``workers`` 0: one per CPU core this process may run on (its affinity), at most 4."""
    import os
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, min(cores, 4))


def _map_spheres(fn, jobs: list, workers: int) -> list:
    """``[fn(j) for j in jobs]``, in threads (decoding and numpy release the GIL); the first error is raised
    after the others are cancelled."""
    n = min(workers or default_workers(), len(jobs))
    if n <= 1:
        return [fn(j) for j in jobs]
    from concurrent.futures import ThreadPoolExecutor
    ex = ThreadPoolExecutor(n, thread_name_prefix="sphere")
    try:
        futures = [ex.submit(fn, j) for j in jobs]
        return [f.result() for f in futures]
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def calibrate_session(folder: str | Path, options: CalibrationOptions = CalibrationOptions(), *,
                      progress: Callable[[str], None] | None = None,
                      sphere_done: Callable[[str, int], None] | None = None) -> CalibrationResult:
    """Calibrate a session folder: every sphere's geometry and phi = 0 theta profile, and the view falloff.

    ``progress(message)`` is told each step; ``sphere_done(sphere_id, spheres_to_fit)`` each fitted
    sphere (both may be called from the sphere threads at once).
    """
    progress = progress or (lambda msg: None)
    session, checks = _start_checks(folder, options)
    try:
        result = _calibrate(session, options, progress, list(session.warnings) + checks.warnings, sphere_done)
    except UserError:
        checks.finish()           # a changed file explains a failure better than what it caused
        raise
    checks.finish()
    result.warnings += [w for w in checks.warnings if w not in result.warnings]
    from calibrate.rawio import NONFINITE_FLAG
    nonfinite = [{"check": "nonfinite_pixels", "where": w.split(": ", 1)[0], "what": w.split(": ", 1)[1],
                  "accepted_by": NONFINITE_FLAG}
                 for w in dict.fromkeys(result.warnings) if f"(accepted by {NONFINITE_FLAG})" in w]
    result.waived_checks = checks.waived + nonfinite
    return result


def _start_checks(folder, options: CalibrationOptions):
    """The session read and every shot's file checked (calibrate.integrity); the sha256s run on."""
    from calibrate.integrity import start_shot_checks

    session = read_session(folder)
    for shot in session.shots:                                   # fail early, before any heavy work
        p = session.shot_path(shot)
        if not p.is_file():
            raise UserError(str(p), f"shot file is missing (session.toml shot '{shot.file}')",
                            hint="check the path, or run 'acquire status' to see what was captured")
    return session, start_shot_checks(session, accept_metadata_mismatch=options.accept_metadata_mismatch,
                                      accept_changed_files=options.accept_changed_files)


def check_session(folder: str | Path, options: CalibrationOptions = CalibrationOptions()):
    """Everything calibrate checks of a session before measuring (``calibrate --check-only``): the
    session file, every shot against the journal and its own metadata, and that every shot decodes
    (whole, levels, finite values). Returns (session, ShotChecks); raises UserError."""
    session, checks = _start_checks(folder, options)
    try:
        for shot in session.shots:
            _, notes = open_frame(session.shot_path(shot), allow_srgb=options.allow_srgb,
                                  allow_nonfinite=options.accept_nonfinite_pixels)
            checks.warnings += notes
    except UserError:
        checks.finish()
        raise
    checks.finish()
    return session, checks


def _calibrate(session: Session, options: CalibrationOptions, progress, warnings: list,
               sphere_done=None) -> CalibrationResult:
    corr = _corrections(session)
    jobs = []
    for spec in session.spheres:
        shots = [s for s in session.shots_of(spec.id) if s.polarization == "cross"]
        parallel = [s for s in session.shots_of(spec.id) if s.polarization == "parallel"]
        if not shots:
            warnings.append(f"sphere {spec.id}: no cross-polarized light shot; left out")
            continue
        jobs.append((spec, shots, parallel))

    def one(job) -> SphereResult:
        spec, shots, parallel = job
        res = _sphere_samples(session, spec, shots, corr, options, progress, parallel)
        progress(f"sphere {spec.id}: fitted, {res.pixels_used} pixels")
        if sphere_done is not None:
            sphere_done(spec.id, len(jobs))
        return res

    spheres = _map_spheres(one, jobs, options.workers)
    cam = spheres[0].camera if spheres else None
    if options.check_polarization and not any(s.polarization for s in spheres):
        raise UserError(str(session.path), "--check-polarization: no sphere has both a cross and a parallel shot "
                        "at the same turntable angle", hint="add a shot with polarization = \"parallel\"")
    if not spheres:
        raise UserError(str(session.path), "no sphere has a cross-polarized light shot",
                        hint="add [[shots]] with polarization = \"cross\"")
    # the tilt term is offered only when some sphere was lit from several directions: with one light,
    # a pixel's tilt is fixed by where it sits, and the fit can trade it against P(theta) (on a 24 MP
    # single-light session it took fresnel-tilt for a 3 % lower residual and the rows came out
    # 2.1 % off instead of 0.4 % with plain fresnel)
    swept = any(s.light_directions > 1 for s in spheres)
    auto = ("gaussian", "fresnel", "fresnel-tilt") if swept else ("gaussian", "fresnel")
    models = auto if options.view_model == "auto" else (options.view_model,)
    fits = {}
    # every model on the same bins (split by tilt class, so their residuals compare), in blocks of
    # 2 theta bins so small spheres contribute rows too; too few pixels for that: unsplit 2 x 2 blocks
    tilt_bins = [coarsen(s.binned_tilt, 2, 1) for s in spheres]
    plain_bins = [coarsen(s.binned, 2, 2) for s in spheres]
    for bins in (tilt_bins, plain_bins):
        try:
            for m in models:
                if m == "fresnel-tilt" and bins is plain_bins:
                    continue
                fits[m] = fit_view_falloff(bins, model=m, phi_max_deg=options.phi_max_deg,
                                           min_count=options.min_count_fit)
            break
        except ValueError:                  # no row with phi varying enough on these bins
            fits = {}
    models = tuple(m for m in models if m in fits)
    if options.view_model == "fresnel-tilt" and not models:
        raise UserError(str(session.path), f"--view-model {options.view_model}: too few pixels per bin to fit "
                        "a tilt-dependent view model", hint="use --view-model fresnel, or larger images")
    # auto: the simplest model unless a richer one explains the data clearly better (3 % lower rms);
    # models whose fit is ill-conditioned are not taken
    usable = [m for m in models if not fits[m].warnings]
    chosen = None
    for m in usable:
        if chosen is None or fits[m].rms_log < 0.97 * fits[chosen].rms_log:
            chosen = m
    if chosen is None:
        why = "no (sphere, theta) row shows phi varying enough" if not fits else \
            "; ".join(w for m in models for w in fits[m].warnings)
        warnings.append(f"view falloff: {why}; using the paper's Gaussian, c = {PAPER_C_DEG} deg, a = 0, instead "
                        "(photograph larger spheres or more view angles to fit it)")
        try:
            paper = fit_view_falloff(bins, model="paper", phi_max_deg=options.phi_max_deg, min_count=1)
        except ValueError:                  # nothing to even compare it with
            paper = FalloffFit(params={"model": "gaussian", "c_deg": PAPER_C_DEG, "a": 0.0},
                               stderr={}, rms_log=0.0)
        fits["paper"] = paper
        chosen = "paper"
    falloff = fits[chosen]
    if options.channels == "rgb" and chosen != "paper":
        # the chosen model per channel too: always reported, used only on request (see adopt_per_channel)
        from calibrate.profiles import adopt_per_channel
        per = fit_view_falloff(bins, model=chosen, phi_max_deg=options.phi_max_deg,
                               min_count=options.min_count_fit, per_channel=True)
        falloff = adopt_per_channel(per) if options.per_channel_falloff else per
    warnings += [w for w in falloff.warnings]
    checks = [s.polarization for s in spheres if s.polarization is not None]
    if checks:
        w = np.array([1.0 / max(c.leak_stderr, 1e-6) ** 2 for c in checks])
        leak = float(np.sum(w * [c.leak for c in checks]) / w.sum())
        leak_se = float(1.0 / np.sqrt(w.sum()))
        lens_only = session.light_polarizer == "none"
        if leak > options.leak_limit and leak > LEAK_SIGMA * leak_se:
            warnings.append(f"{session.path}: cross-polarization leak {100 * leak:.2f}% +- {100 * leak_se:.2f}% of the "
                            f"specular reflection at the mirror direction, {len(checks)} sphere(s) (limit "
                            f"{100 * options.leak_limit:.1f}%, and {LEAK_SIGMA:g} sigma): "
                            + ("the session has a polarizer on the lens only, which removes the reflection only near "
                               "Brewster's angle; put a linear polarizer on the light, crossed with the lens'"
                               if lens_only else "check that the light's polarizer is crossed with the lens'"))
    warnings += qa.check_separability(falloff.residual_by_phi)
    if falloff.at_bounds:
        warnings.append(f"view falloff: the {chosen} fit ends at its bound ({', '.join(falloff.at_bounds)}): "
                        "the model does not describe these data")
    # the other view models fitted to the same data, for the profiles' model uncertainty
    others = [fits[m].params for m in usable if m != chosen and m in fits]
    for s in spheres:
        _profile(s, falloff.params, options, others)
        warnings += s.warnings
    progress(f"view falloff: {chosen} model{', per channel' if 'per_channel' in falloff.params else ''}, "
             f"rms {falloff.rms_log:.4f} (log)")
    tiles = []
    if session.tiles:                                   # the flat tile's kappa = 0 row, with the chosen view model
        from calibrate.tile import calibrate_tiles
        tiles = calibrate_tiles(session, corr, options, falloff, others, spheres[0].profile.theta_deg,
                                progress, warnings)
    return CalibrationResult(session=session, options=options, spheres=spheres, falloff=falloff,
                             falloff_alternatives=fits, camera=cam, warnings=warnings, tiles=tiles)
