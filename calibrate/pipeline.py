"""``calibrate SESSION``: RAW shots of spheres -> fitted geometry -> theta profiles at phi = 0 (orchestration).

Reads the session and its shots (``calibrate.rawio``, ``calibrate.frames``), calls the steps that
compute (``calibrate.steps``: each alone and pure) in order, and builds the results once
(``calibrate.results``, frozen); reports progress through a callback. Writing the files is
``calibrate.outputs``; building the LUT is ``lut.build``.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.errors import UserError
from core.optics import PinholeCamera
from acquire.session import Session, Shot, SphereSpec, read_session
from calibrate.color import camera_to_xyz_matrix, d65_xy
from calibrate.frames import Corrections, camera_for, exposure_of, linear_frame, read_corrections
from calibrate.hdr import Exposure, merge_exposures
from calibrate.integrity import ShotChecks, start_shot_checks
from calibrate.options import CHANNELS, CalibrationOptions
from calibrate.profiles import bin_samples
from calibrate.rawio import NONFINITE_FLAG, RawMosaic, full_green, open_frame, superpixels
from calibrate.results import CalibrationResult, SphereResult
from calibrate.silhouette import SilhouetteError, fit_sphere_silhouette, rough_outline
from calibrate.steps import (MIN_STRIDED_PIXELS, PolarizationInputs, auto_stride, build_profile, centred_stderr,
                             check_clipped, check_leak, check_shot, check_sphere_polarization, check_view_model,
                             choose_view_model, consensus_fits, material_flat_shape, material_pole_fills, quad_window,
                             sample_sphere, silhouette_frames, sphere_box, to_full_plane)
from calibrate.tile import calibrate_tiles
from calibrate.warnings import QaWarning, as_warning, merge_warnings, unique

__all__ = ["CHANNELS", "CalibrationOptions", "CalibrationResult", "SphereResult", "auto_stride", "calibrate_session",
           "check_session", "consensus_fits", "default_workers", "with_profile"]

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



def _read_window(session: Session, shot: Shot, opts: CalibrationOptions, warnings: list[QaWarning],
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



def _group_frames(session: Session, group: list[Shot], opts: CalibrationOptions, warnings: list[QaWarning], progress,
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
        out[i] = (shot, exposure_of(shot, where), mos)
        progress(f"decoded {shot.file}")
    return [out[i] for i in range(len(group))]


def _fit_group(session: Session, spec: SphereSpec, frames, cam: PinholeCamera, ld, corr: Corrections,
               opts: CalibrationOptions):
    """The silhouette fit on the group's best-exposed shot (a longer one where its outline is too dark:
    ``steps.silhouette_frames``); returns it and that shot's (linear) frame."""
    first = None
    for shot, _, mos in silhouette_frames(frames):
        try:
            return _fit_frame(session, spec, shot, mos, cam, ld, corr, opts)
        except SilhouetteError as exc:
            exc.where = str(mos.path)            # the shot that failed, for the message
            first = first or exc
            if exc.reason != "too-few-edges":
                break
    raise first            # the pick's own failure: what its exposure lacked


def _fit_frame(session: Session, spec: SphereSpec, shot: Shot, mos, cam: PinholeCamera, ld, corr: Corrections,
               opts: CalibrationOptions):
    """The silhouette fit on one shot; returns it and the shot's (linear) frame."""
    frame = linear_frame(session, shot, mos, corr)
    (oy, ox), (rows, cols) = frame.origin, frame.frame_shape
    if opts.fast:       # the half-size green plane: 4x fewer pixels, no interpolation
        fit = fit_sphere_silhouette(superpixels(frame)[0][..., 1], cam.scaled(0.5), spec.radius_mm,
                                    limb_eta=opts.limb_eta, light_direction=ld, origin_px=(ox // 2, oy // 2),
                                    frame_shape=(rows // 2, cols // 2))
        return to_full_plane(fit, cam, spec.radius_mm), frame
    return fit_sphere_silhouette(full_green(frame), cam, spec.radius_mm, limb_eta=opts.limb_eta,
                                 light_direction=ld, origin_px=(ox, oy), frame_shape=(rows, cols)), frame


def _parallel_radiance(session: Session, shots: list[Shot], *, corr: Corrections, opts: CalibrationOptions, box,
                       stride: int, inside: np.ndarray, frame0, warnings: list[QaWarning]) -> np.ndarray:
    """The merged radiance (N, 3) of a group's parallel-polarized shots at the ``inside`` quads of
    ``box`` (every ``stride``-th), decoded over the box alone."""
    exps = []
    k = stride
    for shot in shots:
        where = str(session.shot_path(shot))
        mos, _ = _read_window(session, shot, opts, warnings, quad_window(box))
        if mos.frame_shape != frame0.frame_shape:
            raise UserError(where, "parallel shot differs in size from the cross shots of its sphere")
        rgb, sat = superpixels(linear_frame(session, shot, mos, corr), centre_rb=opts.channels == "rgb")
        exps.append(Exposure(rgb[::k, ::k], sat[::k, ::k], exposure_of(shot, where)))
    merged = merge_exposures(exps, white_dn=frame0.white_dn * frame0.wb, read_noise_dn=corr.read_noise_dn)
    par_vals = merged.radiance[inside]
    if corr.flat is not None:
        y0, y1, x0, x1 = box
        par_vals = par_vals / corr.flat[y0:y1 + 1:k, x0:x1 + 1:k][inside][:, None]
    return par_vals


@dataclass
class _GroupFit:
    """One (turntable angle, light) group of a sphere's shots, fitted; its ``frames`` are let go once merged."""
    index: int
    angle: float | None
    light: tuple | None
    shots: list[Shot]
    light_direction: np.ndarray
    frames: list | None
    camera: PinholeCamera
    fit: object
    pick: object


@dataclass(frozen=True)
class _GroupSamples:
    """What one group gives: its pixels' theta, phi, tilt and values, the stride it was sampled at,
    the preview (where asked), its polarization check (where made)."""
    theta: np.ndarray
    phi: np.ndarray
    tilt: np.ndarray
    values: np.ndarray
    stride: int
    preview: np.ndarray | None = None
    preview_offset: tuple[int, int] = (0, 0)
    polarization: object | None = None
    angle_map: dict | None = None


def _fit_groups(session: Session, spec: SphereSpec, groups: dict, corr: Corrections, opts: CalibrationOptions,
                progress, warnings: list[QaWarning]) -> list[_GroupFit]:
    """Every group's shots decoded (a window about the sphere) and its silhouette fitted (the whole
    frames read again where the window was too tight), each fit replaced by its pose's consensus."""
    fitted = []
    for gi, ((angle, light), group) in enumerate(groups.items()):
        ld = np.asarray(light or session.light.direction, dtype=np.float64)
        frames = _group_frames(session, group, opts, warnings, progress)
        cam = camera_for(session, frames[0][2])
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
            raise UserError(getattr(exc, "where", str(frames[0][2].path)), f"sphere {spec.id}: {exc}",
                            hint="check the sphere is in the frame, lit, and not touching the image border") from None
        fitted.append(_GroupFit(index=gi, angle=angle, light=light, shots=group, light_direction=ld, frames=frames,
                                camera=cam, fit=fit, pick=pick))
    for g, fit in zip(fitted, consensus_fits([(g.angle, g.fit) for g in fitted])):
        g.fit = fit
    return fitted


def _sample_group(session: Session, spec: SphereSpec, g: _GroupFit, corr: Corrections, opts: CalibrationOptions,
                  parallel: list[Shot], warnings: list[QaWarning], *, preview: bool) -> _GroupSamples:
    """One fitted group: its exposures merged over the sphere's box of quads, its shot checked, its
    pixels sampled (``calibrate.steps.sample_sphere``) and, with ``parallel`` shots, compared with them."""
    frames, fit, pick, cam, ld = g.frames, g.fit, g.pick, g.camera, g.light_direction
    half = cam.scaled(0.5)
    box = sphere_box(half, fit, pick)
    y0, y1, x0, x1 = box
    win = quad_window(box)
    # everything after the fit works on the sphere's box of quads
    k = opts.pixel_stride or auto_stride(box)
    ip = [f[2].path for f in frames].index(pick.path)
    # the picked shot is linear already; the others are linearised over the box alone
    quads = [superpixels(pick.crop(*win) if i == ip else linear_frame(session, shot, mos, corr, win),
                         centre_rb=opts.channels == "rgb") for i, (shot, _, mos) in enumerate(frames)]
    green = quads[ip][0][..., 1]
    sphere_px = green[np.isfinite(green) & (green > fit.background + 8 * fit.noise)]
    image = None
    if preview and k > 1:     # the silhouette shot's own quads (the merge is strided)
        rgb = quads[ip][0]
        image = np.where(np.all(np.isfinite(rgb), axis=2), np.nan_to_num(rgb).mean(axis=2), np.nan) / frames[ip][1]
    if k > 1:
        quads = [(rgb[::k, ::k], sat[::k, ::k]) for rgb, sat in quads]
    # the brightest unclipped signal (clipped quads are NaN in ``green``); where some clipped, the
    # sphere's peak is at least the white level
    peak = float(np.percentile(sphere_px, 99.9)) if sphere_px.size else 0.0
    warnings += check_shot(peak_dn=peak, white_dn=pick.white_dn, clipped=bool(np.count_nonzero(quads[ip][1])),
                           read_noise_dn=corr.read_noise_dn, fit=fit, distortion=cam.distortion,
                           nominal_distance_mm=spec.nominal_distance_mm, where=str(pick.path), sphere=spec.id)
    exps = [Exposure(rgb, sat, t) for (rgb, sat), (_, t, _) in zip(quads, frames)]
    del quads
    merged = merge_exposures(exps, white_dn=pick.white_dn * pick.wb, read_noise_dn=corr.read_noise_dn)
    del exps
    rad = merged.radiance
    if corr.flat is not None:
        if corr.flat.shape != (pick.frame_shape[0] // 2, pick.frame_shape[1] // 2):
            raise UserError(str(pick.path), "flat field and shot differ in size")
        rad = rad / corr.flat[y0:y1 + 1:k, x0:x1 + 1:k][..., None]
    if preview and image is None:
        image = np.where(np.all(np.isfinite(rad), axis=2), np.nan_to_num(rad).mean(axis=2), np.nan)
    # a soft edge mixes the background into the pixels within half its width: those are left out too
    margin_px = opts.edge_margin_px + 0.5 * fit.edge_width_px
    samples = sample_sphere(rad, fit=fit, camera=half, box=box, radius_mm=spec.radius_mm, light_direction=ld,
                            margin_rad=margin_px / cam.focal_px, stride=k, channels=opts.channels, frame=pick,
                            where=f"{pick.path}: sphere {spec.id}", sphere=spec.id)
    inside = samples.angles.inside
    pol_check = None
    if parallel:
        par_vals = _parallel_radiance(session, parallel, corr=corr, opts=opts, box=box, stride=k, inside=inside,
                                      frame0=pick, warnings=warnings)
        pol_check, found = check_sphere_polarization(
            PolarizationInputs(cross=samples.radiance, parallel=par_vals, angles=samples.angles,
                               light_direction=ld, to_xyz=camera_to_xyz_matrix(pick.color_matrix, pick.wb),
                               fit=fit, illuminant_xy=d65_xy()),
            sphere=spec.id, light_limit_deg=opts.light_disagreement_limit_deg)
        warnings += found
    del frames
    g.frames = None                                     # the group's shots are merged: let them go
    clipped = merged.all_clipped[inside]
    if corr.hot_quads is not None and corr.hot_quads.shape == (pick.frame_shape[0] // 2, pick.frame_shape[1] // 2):
        # hot pixels (clipped in a dark too) are left out like clipped ones, but are no over-exposure
        clipped = clipped & ~corr.hot_quads[y0:y1 + 1:k, x0:x1 + 1:k][inside]
    warnings += check_clipped(clipped, limit=opts.clip_limit, where=str(pick.path), sphere=spec.id)
    warnings += samples.warnings
    a = samples.angles
    angle_map = None
    if preview:                                 # the first group's sampled angles, for the report's iso-lines
        maps = np.full((2, *inside.shape), np.nan)
        maps[:, inside] = a.theta, a.phi
        angle_map = {"origin_quad": (y0, x0), "stride": k, "theta_rad": maps[0], "phi_rad": maps[1]}
    return _GroupSamples(theta=a.theta, phi=a.phi, tilt=a.tilt, values=samples.values, stride=k, preview=image,
                         preview_offset=(y0, x0), polarization=pol_check, angle_map=angle_map)


def _sphere_samples(session: Session, spec: SphereSpec, shots: list[Shot], corr: Corrections,
                    opts: CalibrationOptions, progress, parallel: list[Shot] = ()) -> SphereResult:
    """Decode a sphere's shots, fit it and sample every valid pixel, one (turntable angle, light) group at a time.

    Within a group the exposures are merged (``calibrate.hdr``); groups are fitted separately (the
    sphere may move when turned) and their samples binned together. Only a window about the
    sphere of each shot is linearised and kept, so time and memory follow the sphere, not the frame.
    The result has no profile yet (:func:`with_profile`).
    """
    groups: dict[tuple, list[Shot]] = {}
    for s in shots:
        groups.setdefault((s.turntable_deg, s.light_direction), []).append(s)
    warnings: list[QaWarning] = []
    fitted = _fit_groups(session, spec, groups, corr, opts, progress, warnings)
    sampled: list[_GroupSamples] = []
    pol_check = None
    for g in fitted:
        par = [p for p in parallel if (p.turntable_deg, p.light_direction) == (g.angle, g.light)]
        gs = _sample_group(session, spec, g, corr, opts, par if pol_check is None else [], warnings,
                           preview=not sampled)
        if gs.polarization is not None:             # the first group with parallel shots whose check was made
            pol_check = gs.polarization
        sampled.append(gs)
    theta = np.concatenate([gs.theta for gs in sampled])
    phi = np.concatenate([gs.phi for gs in sampled])
    vals = np.concatenate([gs.values for gs in sampled])
    gid = np.concatenate([np.full(gs.theta.size, gi) for gi, gs in enumerate(sampled)])
    strides = [gs.stride for gs in sampled]
    binned = bin_samples(theta, phi, vals, theta_bin_deg=opts.theta_bin_deg, phi_bin_deg=opts.phi_bin_deg)
    binned_tilt = bin_samples(theta, phi, vals, theta_bin_deg=opts.theta_bin_deg, phi_bin_deg=opts.phi_bin_deg,
                              tilt=np.concatenate([gs.tilt for gs in sampled]), n_tilt=3)
    # the spread between turntable angles (a sphere's inhomogeneity), when the light stayed put
    same_light = len({light for _, light in groups}) == 1
    per_group = [bin_samples(theta[gid == g], phi[gid == g], vals[gid == g], theta_bin_deg=opts.theta_bin_deg,
                             phi_bin_deg=opts.phi_bin_deg) for g in range(len(groups))] \
        if len(groups) > 1 and same_light else []
    # R and B were resampled at the quad centres: neighbouring quads correlate (not quads a stride apart;
    # with groups of both, the errors are widened: overstated rather than understated)
    if opts.channels == "rgb" and min(strides) == 1:
        binned, binned_tilt = centred_stderr(binned), centred_stderr(binned_tilt)
        per_group = [centred_stderr(b) for b in per_group]
    used_px = int(np.isfinite(vals).all(axis=1).sum())
    if max(strides) > 1 and used_px < MIN_STRIDED_PIXELS:
        warnings.append(QaWarning(
            code="few_strided_pixels", sphere=spec.id, value=used_px, limit=MIN_STRIDED_PIXELS,
            message=f"sphere {spec.id}: pixel stride {max(strides)} leaves {used_px} pixels (fewer than "
                    f"{MIN_STRIDED_PIXELS}): its profile and its errors rest on too few; use --pixel-stride 1"))
    first = fitted[0]
    return SphereResult(spec=spec, fit=first.fit, binned=binned,
                        beta_apparent_rad=float(np.arctan(first.fit.ellipse_axes_px[0] / first.camera.focal_px)),
                        pixels_used=used_px, shots=tuple(shot.file for g in fitted for shot in g.shots),
                        warnings=tuple(warnings), image_preview=sampled[0].preview, group_binned=tuple(per_group),
                        fits=tuple(g.fit for g in fitted), polarization=pol_check, camera=fitted[-1].camera,
                        binned_tilt=binned_tilt, preview_offset=sampled[0].preview_offset,
                        angle_map=sampled[0].angle_map, light_directions=len({s.light_direction for s in shots}),
                        pixel_stride=max(strides))


def with_profile(sphere: SphereResult, falloff: dict, options: CalibrationOptions,
                 alternatives: list[dict] = (), pole_fill=None) -> SphereResult:
    """``sphere`` with its profile under the view model ``falloff`` (``calibrate.steps.build_profile``,
    ``pole_fill`` its lit pole's gap from ``calibrate.steps.material_pole_fills``), its warnings after the
    sampling's."""
    p = build_profile(binned=sphere.binned, binned_tilt=sphere.binned_tilt, group_binned=sphere.group_binned,
                      falloff=falloff, alternatives=alternatives, options=options, sphere=sphere.spec.id,
                      pole_fill=pole_fill)
    return replace(sphere, profile=p.profile, theta_measured_deg=p.theta_measured_deg,
                   spread_rel=p.spread_rel if sphere.group_binned else sphere.spread_rel,
                   warnings=sphere.warnings + p.warnings)


def default_workers() -> int:
    """Threads of ``workers`` 0: one per CPU core this process may run on (its affinity), at most 4."""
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
    before = [as_warning(w, code="session", where=str(session.path)) for w in session.warnings] + list(checks.warnings)
    try:
        result = _calibrate(session, options, progress, before, sphere_done)
    except UserError:
        checks.finish()           # a changed file explains a failure better than what it caused
        raise
    checks.finish()
    warnings = merge_warnings(result.warnings, checks.warnings)
    nonfinite = [{"check": "nonfinite_pixels", "where": w.message.split(": ", 1)[0],
                  "what": w.message.split(": ", 1)[1], "accepted_by": NONFINITE_FLAG}
                 for w in unique(warnings) if w.code == "nonfinite_pixels"]
    return replace(result, warnings=tuple(warnings), waived_checks=tuple(checks.waived + nonfinite))


def _start_checks(folder, options: CalibrationOptions) -> tuple[Session, ShotChecks]:
    """The session read and every shot's file checked (calibrate.integrity); the sha256s run on."""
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


def _calibrate(session: Session, options: CalibrationOptions, progress, warnings: list[QaWarning],
               sphere_done=None) -> CalibrationResult:
    """The spheres sampled (in threads), the view model chosen on all of them, each sphere's profile,
    the tiles' rows; ``warnings``: those found before, the others follow in the order found."""
    warnings = list(warnings)
    corr = read_corrections(session)
    jobs = []
    for spec in session.spheres:
        shots = [s for s in session.shots_of(spec.id) if s.polarization == "cross"]
        parallel = [s for s in session.shots_of(spec.id) if s.polarization == "parallel"]
        if not shots:
            warnings.append(QaWarning(code="no_cross_shot", sphere=spec.id,
                                      message=f"sphere {spec.id}: no cross-polarized light shot; left out"))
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
    choice = choose_view_model(binned=[s.binned for s in spheres], binned_tilt=[s.binned_tilt for s in spheres],
                               swept=any(s.light_directions > 1 for s in spheres), options=options,
                               where=str(session.path))
    falloff = choice.falloff
    warnings += choice.warnings
    warnings += check_leak([s.polarization for s in spheres if s.polarization is not None],
                           leak_limit=options.leak_limit, lens_only=session.light_polarizer == "none",
                           where=str(session.path))
    warnings += check_view_model(choice)
    sampled = spheres
    spheres = [with_profile(s, falloff.params, options, list(choice.alternatives)) for s in sampled]
    pole, pole_fit = None, None
    if any(s.profile.measured.any() and not s.profile.measured[0] for s in spheres):
        pole = {"fill": "line", "spheres": [], "note": "lit pole filled by the line in cos(theta) (--pole-fill line)"}
        if options.pole_fill == "material":
            progress("lit pole: fitting the medium to the measured rows")
            pf = material_pole_fills(spheres, falloff.params)
            pole_fit = pf.fit
            spheres = [with_profile(s, falloff.params, options, list(choice.alternatives),
                                    pole_fill=pf.fills[s.spec.id]) if s.spec.id in pf.fills else done
                       for s, done in zip(sampled, spheres)]           # only the spheres filled from it again
            pole = {"fill": "material" if pf.fills else "line", "spheres": sorted(pf.fills),
                    "note": pf.note or "lit pole filled by the line in cos(theta)"}
    flat_shape = None
    if options.pole_fill == "material" and not session.tiles:     # a tile measures kappa = 0 itself
        flat_shape = material_flat_shape(spheres, falloff.params, fit=pole_fit)     # the pole fill's medium, if any
    for s in spheres:
        warnings += s.warnings
    progress(f"view falloff: {choice.chosen} model{', per channel' if 'per_channel' in falloff.params else ''}, "
             f"rms {falloff.rms_log:.4f} (log)")
    tiles = ()
    if session.tiles:                                   # the flat tile's kappa = 0 row, with the chosen view model
        tiles, found = calibrate_tiles(session, corr, options, falloff, list(choice.alternatives),
                                       spheres[0].profile.theta_deg, progress)
        warnings += found
    return CalibrationResult(session=session, options=options, spheres=tuple(spheres), falloff=falloff,
                             falloff_alternatives=choice.fits, camera=cam, warnings=tuple(warnings),
                             tiles=tuple(tiles), pole_fill=pole, flat_shape=flat_shape)
