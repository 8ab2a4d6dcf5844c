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

from acquire.errors import UserError
from acquire.optics import PinholeCamera, angle_between, intersect_sphere
from acquire.session import Session, Shot, SphereSpec, read_session
from calibrate.profiles import (BinnedSamples, FalloffFit, ThetaProfile, bin_samples, correct_profile,
                                fill_theta, fit_view_falloff)
from calibrate.rawio import RawFrame, full_green, load_raw, superpixels
from calibrate.silhouette import SilhouetteError, SphereFit, fit_sphere_silhouette

CHANNELS = ("gray", "rgb")


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of a calibration run (the CLI's flags).

    channels : "gray" (mean of R, G, B, as the paper) or "rgb" (one profile per channel).
    view_model : "gaussian" (paper), "fresnel" (dielectric exit transmittance) or "auto" (the one
        whose fit leaves the smaller residual; both are reported).
    theta_bin_deg, phi_bin_deg : bin widths.
    phi_max_deg : bins seen more obliquely than this are not used (V is small there and the
        correction amplifies every error).
    edge_margin_px : pixels within this distance (full-resolution px) of the silhouette are excluded:
        their 2x2 quad straddles the edge.
    limb_eta : refractive index of the limb model for the silhouette's bias correction (None: off).
    """
    channels: str = "gray"
    view_model: str = "auto"
    theta_bin_deg: float = 1.0
    phi_bin_deg: float = 2.0
    phi_max_deg: float = 80.0
    edge_margin_px: float = 2.5
    min_count: int = 5
    min_count_fit: int = 3
    limb_eta: float | None = 1.44
    clip_limit: float = 0.005

    def __post_init__(self):
        if self.channels not in CHANNELS:
            raise ValueError(f"channels: expected one of {', '.join(CHANNELS)}, got {self.channels!r}")
        if self.view_model not in ("auto", "gaussian", "fresnel"):
            raise ValueError(f"view_model: expected auto, gaussian or fresnel, got {self.view_model!r}")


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


@dataclass
class CalibrationResult:
    session: Session
    options: CalibrationOptions
    spheres: list[SphereResult]
    falloff: FalloffFit
    falloff_alternatives: dict
    camera: PinholeCamera
    warnings: list[str] = field(default_factory=list)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return ("gray",) if self.options.channels == "gray" else ("R", "G", "B")


def _camera_for(session: Session, frame: RawFrame) -> PinholeCamera:
    rows, cols = frame.shape
    return PinholeCamera.from_sensor(width_px=cols, height_px=rows, sensor_width_mm=session.camera.sensor_width_mm,
                                     focal_length_mm=session.camera.focal_length_mm,
                                     principal_point_px=session.camera.principal_point_px)


def _darks(session: Session) -> dict[float, np.ndarray]:
    """Mean dark signal per exposure time (DN), from the session's dark shots."""
    groups: dict[float, list[np.ndarray]] = {}
    shape = None
    for shot in session.shots:
        if shot.kind != "dark":
            continue
        frame = load_raw(session.shot_path(shot))
        if shape is not None and frame.shape != shape:
            raise UserError(str(frame.path), f"dark frame is {frame.shape[1]}x{frame.shape[0]} px, "
                            f"the other darks are {shape[1]}x{shape[0]}")
        shape = frame.shape
        groups.setdefault(shot.exposure_s or 0.0, []).append(frame.signal_dn)
    return {t: np.mean(v, axis=0).astype(np.float32) for t, v in groups.items()}


def _subtract_dark(frame: RawFrame, exposure_s: float, darks: dict[float, np.ndarray], where: str) -> RawFrame:
    if not darks:
        return frame
    t = min(darks, key=lambda k: abs(k - exposure_s))
    d = darks[t]
    if d.shape != frame.shape:
        raise UserError(where, f"dark frame is {d.shape[1]}x{d.shape[0]} px but this shot is "
                        f"{frame.shape[1]}x{frame.shape[0]} px", hint="take darks with the same camera settings")
    scale = exposure_s / t if t > 0 else 1.0
    from dataclasses import replace
    return replace(frame, signal_dn=frame.signal_dn - d * np.float32(scale))


def _exposure(shot: Shot, where: str) -> float:
    if shot.exposure_s is None:
        raise UserError(where, "key 'exposure_s': missing, and this RAW file carries no exposure time we read",
                        hint="add exposure_s (seconds) to the shot in session.toml")
    return shot.exposure_s


def _sphere_samples(session: Session, spec: SphereSpec, shots: list[Shot], darks, opts: CalibrationOptions,
                    progress) -> SphereResult:
    """Decode a sphere's shots (one turntable group at a time), fit it, and bin every valid pixel."""
    groups: dict[float | None, list[Shot]] = {}
    for s in shots:
        groups.setdefault(s.turntable_deg, []).append(s)
    all_theta, all_phi, all_val = [], [], []
    warnings: list[str] = []
    fit0 = None
    preview = None
    beta_app = 0.0
    used = []
    for angle, group in groups.items():
        frames = []
        for shot in group:
            where = f"{session.shot_path(shot)}"
            t = _exposure(shot, where)
            frame = _subtract_dark(load_raw(session.shot_path(shot)), t, darks, where)
            frames.append((shot, t, frame))
            used.append(shot.file)
            progress(f"decoded {shot.file}")
        cam = _camera_for(session, frames[0][2])
        # silhouette from the longest exposure that is not noticeably clipped, else the shortest
        frames.sort(key=lambda f: f[1])
        pick = frames[0]
        for f in frames:
            if f[2].saturated.mean() < 0.02:
                pick = f
        where = str(pick[2].path)
        try:
            ld = pick[0].light_direction or session.light.direction
            fit = fit_sphere_silhouette(full_green(pick[2]), cam, spec.radius_mm, limb_eta=opts.limb_eta,
                                        light_direction=ld)
        except SilhouetteError as exc:
            raise UserError(where, f"sphere {spec.id}: {exc}",
                            hint="check the sphere is in the frame, lit, and not touching the image border") from None
        fit0 = fit0 or fit
        # HDR merge of the group on 2x2 quads: exposure-weighted mean of signal / exposure, clipped quads out
        num = None
        for shot, t, frame in frames:
            rgb, sat = superpixels(frame)
            wgt = np.where(sat, 0.0, t).astype(np.float32)
            val = np.nan_to_num(rgb / np.float32(t), nan=0.0)
            num = val * wgt[..., None] if num is None else num + val * wgt[..., None]
            den = wgt if num is None or 'den' not in locals() else den + wgt
        with np.errstate(invalid="ignore", divide="ignore"):
            merged = num / den[..., None]
        merged[den == 0] = np.nan
        half = cam.scaled(0.5)
        if preview is None:
            preview = np.nanmean(merged, axis=2)
        sat_frac = float(np.mean(den == 0))
        # per-pixel geometry on the quad centres inside the sphere's bounding box
        (ex, ey), (a, _), _ = (np.array(fit.ellipse_centre_px), fit.ellipse_axes_px, fit.ellipse_angle_deg)
        hx, hy = (ex - 0.5) / 2, (ey - 0.5) / 2
        ha = a / 2 + 2
        x0, x1 = int(max(hx - ha, 0)), int(min(hx + ha, half.width_px - 1))
        y0, y1 = int(max(hy - ha, 0)), int(min(hy + ha, half.height_px - 1))
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        rays = half.rays(xs.astype(np.float64), ys.astype(np.float64))
        tt, n = intersect_sphere(rays, fit.centre_mm, spec.radius_mm)
        axis = fit.centre_mm / np.linalg.norm(fit.centre_mm)
        ang = angle_between(rays, np.broadcast_to(axis, rays.shape))
        inside = np.isfinite(tt) & (ang < fit.beta_rad - opts.edge_margin_px / cam.focal_px)
        ld = np.asarray(group[0].light_direction or session.light.direction, dtype=np.float64)
        theta = angle_between(n[inside], np.broadcast_to(ld, n[inside].shape))
        phi = angle_between(n[inside], -rays[inside])
        vals = merged[y0:y1 + 1, x0:x1 + 1][inside]
        clipped = ~np.all(np.isfinite(vals), axis=1)
        if clipped.mean() > opts.clip_limit:
            warnings.append(f"{where}: {100 * clipped.mean():.1f}% of sphere pixels clipped in every exposure "
                            f"(limit {100 * opts.clip_limit:.1f}%); they are left out")
        if opts.channels == "gray":
            vals = vals.mean(axis=1, keepdims=True)
        all_theta.append(theta)
        all_phi.append(phi)
        all_val.append(vals)
        beta_app = float(np.arctan(fit.ellipse_axes_px[0] / cam.focal_px))
        del den
    theta = np.concatenate(all_theta)
    phi = np.concatenate(all_phi)
    vals = np.concatenate(all_val)
    binned = bin_samples(theta, phi, vals, theta_bin_deg=opts.theta_bin_deg, phi_bin_deg=opts.phi_bin_deg)
    res = SphereResult(spec=spec, fit=fit0, binned=binned, beta_apparent_rad=beta_app,
                       pixels_used=int(np.isfinite(vals).all(axis=1).sum()), shots=used, warnings=warnings,
                       image_preview=preview)
    return res


def _profile(res: SphereResult, falloff: dict, opts: CalibrationOptions) -> None:
    b = res.binned
    raw, corr, se, count = correct_profile(b, falloff, phi_max_deg=opts.phi_max_deg, min_count=opts.min_count)
    theta = b.theta_centres_deg
    measured = np.isfinite(corr).all(axis=1) & (count >= opts.min_count)
    if measured.sum() < 10:
        raise UserError(f"sphere {res.spec.id}", f"only {int(measured.sum())} theta bins have enough pixels "
                        f"(need 10)", hint="the sphere is too small in the image or too dark")
    idx = np.nonzero(measured)[0]
    lo, hi = idx[0], idx[-1]
    # interior holes are filled too; the measured range is the span of measured bins
    filled, err = fill_theta(theta, np.nan_to_num(corr), np.nan_to_num(se), measured)
    res.profile = ThetaProfile(theta_deg=theta, raw=raw, corrected=filled, stderr=err, count=count, measured=measured)
    res.theta_measured_deg = (float(b.theta_edges_deg[lo]), float(b.theta_edges_deg[hi + 1]))


def calibrate_session(folder: str | Path, options: CalibrationOptions = CalibrationOptions(), *,
                      progress: Callable[[str], None] | None = None) -> CalibrationResult:
    """Calibrate a session folder: every sphere's geometry and phi = 0 theta profile, and the view falloff."""
    progress = progress or (lambda msg: None)
    session = read_session(folder)
    warnings = list(session.warnings)
    for shot in session.shots:                                   # fail early, before any heavy work
        p = session.shot_path(shot)
        if not p.is_file():
            raise UserError(str(p), f"shot file is missing (session.toml shot '{shot.file}')",
                            hint="check the path, or run 'acquire status' to see what was captured")
    darks = _darks(session)
    spheres = []
    cam = None
    for spec in session.spheres:
        shots = [s for s in session.shots_of(spec.id) if s.polarization == "cross"]
        if not shots:
            warnings.append(f"sphere {spec.id}: no cross-polarized light shot; left out")
            continue
        res = _sphere_samples(session, spec, shots, darks, options, progress)
        spheres.append(res)
        progress(f"sphere {spec.id}: fitted, {res.pixels_used} pixels")
        if cam is None:
            cam = _camera_for(session, load_raw(session.shot_path(shots[0])))
    if not spheres:
        raise UserError(str(session.path), "no sphere has a cross-polarized light shot",
                        hint="add [[shots]] with polarization = \"cross\"")
    models = ("gaussian", "fresnel") if options.view_model == "auto" else (options.view_model,)
    fits = {}
    for m in models:
        try:
            fits[m] = fit_view_falloff([s.binned for s in spheres], model=m, phi_max_deg=options.phi_max_deg,
                                       min_count=options.min_count_fit)
        except ValueError as exc:
            raise UserError(str(session.path), f"cannot fit the view falloff: {exc}",
                            hint="the spheres must show a range of view angles (phi)") from None
    chosen = min(fits, key=lambda m: fits[m].rms_log)
    falloff = fits[chosen]
    warnings += list(falloff.warnings)
    for s in spheres:
        _profile(s, falloff.params, options)
        warnings += s.warnings
    progress(f"view falloff: {chosen} model, rms {falloff.rms_log:.4f} (log)")
    return CalibrationResult(session=session, options=options, spheres=spheres, falloff=falloff,
                             falloff_alternatives=fits, camera=cam, warnings=warnings)
