"""The steps of a calibration that compute, each alone (core).

Each takes what it needs as values (keyword-only) and returns a frozen value, with the warnings it
found as :class:`calibrate.warnings.QaWarning` records: none reads a file or reports progress, so
each can be tested on known truth (tests/calibrate/test_steps.py). ``calibrate.pipeline`` reads
the shots and calls them in order:

1. where the sphere is: :func:`sphere_box`, :func:`auto_stride`, :func:`consensus_fits`;
2. its pixels' angles and values: :func:`pixel_angles`, :func:`sample_sphere` (image + fit ->
   samples), :func:`check_shot`, :func:`check_clipped`, :func:`check_sphere_polarization`;
3. the view model: :func:`choose_view_model` (every sphere's binned samples -> the chosen model and
   the others fitted), :func:`check_leak`, :func:`check_view_model`;
4. each sphere's profile: :func:`build_profile` (its binned samples and the view model -> the
   profile, its measured range and its spread between turntable angles).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from core.errors import UserError
from core.falloff import fresnel_eta
from core.mcsurrogate import TAU
from core.optics import PinholeCamera, conic_to_ellipse, intersect_sphere, sphere_conic
from calibrate import qa
from calibrate.frames import channel_values
from calibrate.material import fit_material
from calibrate.options import CalibrationOptions
from calibrate.polarization import PolarizationCheck, check_polarization
from calibrate.profiles import (PAPER_C_DEG, BinnedSamples, FalloffFit, ThetaProfile, adopt_per_channel, coarsen,
                                correct_profile, fill_theta, fit_view_falloff, min_phi_per_theta, pole_fill_line,
                                pole_fit_bins, profile_model_terms)
from calibrate.rawio import CENTRED_VARIANCE, RawFrame
from calibrate.silhouette import SphereFit
from calibrate.warnings import QaWarning, as_warning

#: the light direction from a highlight is warned about beyond this many of its standard errors
#: (and beyond ``light_disagreement_limit_deg``); the leak, beyond its limit and this many errors
LIGHT_SIGMA = 3.0
LEAK_SIGMA = 3.0

#: ``pixel_stride`` 0 (auto) samples every quad of a sphere's box up to about this many quads, and
#: every n-th along each axis beyond (see bench/bench_calibrate.py for its error and time)
AUTO_STRIDE_QUADS = 300_000

#: a strided sphere with fewer sampled pixels than this is warned about (auto never gets near it)
MIN_STRIDED_PIXELS = 5000

#: groups of one pose (turntable angle) from which a consensus silhouette is taken: with three or more,
#: the median centre is robust to one group whose light makes a poor outline
CONSENSUS_MIN_GROUPS = 3


# --------------------------------------------------------------------------- where the sphere is
def auto_stride(box: tuple[int, int, int, int]) -> int:
    """The pixel stride of ``pixel_stride`` 0 for an inclusive box of quads."""
    y0, y1, x0, x1 = box
    return max(1, int(round(math.sqrt((y1 - y0 + 1) * (x1 - x0 + 1) / AUTO_STRIDE_QUADS))))


def to_full_plane(fit: SphereFit, cam: PinholeCamera, radius_mm: float) -> SphereFit:
    """A fit made on the half-size plane, its ellipse and edge points expressed on the full-resolution one."""
    (ex, ey), axes, ang = conic_to_ellipse(sphere_conic(cam, fit.centre_mm, radius_mm))
    return replace(fit, ellipse_centre_px=(ex, ey), ellipse_axes_px=axes, ellipse_angle_deg=ang,
                   rms_px=2 * fit.rms_px, edge_points_px=2 * fit.edge_points_px + 0.5,
                   edge_width_px=2 * fit.edge_width_px)


def pick_silhouette_frame(frames):
    """The longest exposure that is not noticeably clipped (else the shortest): the best edge contrast.

    ``frames``: (shot, exposure, mosaic) per shot. "Noticeably": 2 % of the photosites held, the
    window about the sphere (or the whole frame of a small shot: a small sphere in a large frame
    could be wholly clipped within 2 % of the frame).
    """
    frames = sorted(frames, key=lambda f: f[1])
    pick = frames[0]
    for f in frames:
        if f[2].saturated_count() < 0.02 * math.prod(f[2].shape):
            pick = f
    return pick


def silhouette_frames(frames):
    """The group's frames in the order the silhouette fit tries them: :func:`pick_silhouette_frame`'s
    pick first, then each longer exposure (the next longer first), then each shorter one (the next
    shorter first).

    The next frame is tried only where the last gave too few edge points (``too-few-edges``), so a
    single exposure, or a pick that fits, is fitted exactly as before: a bracket then refuses only
    where none of its exposures shows enough of the outline. A longer, clipped frame is safe to try:
    the fit leaves out every profile that reads a clipped photosite within 3 px of its edge
    (``calibrate.silhouette._radial_edges``), so clipped pixels inside a lit crescent do not move the
    outline. (On Monte Carlo skin1 with a 5-angle sweep at 0.25 + 1 s the 45 mm sphere lit from 150 deg
    gave 8 % of its outline at its pick, 1 s, and fitted at 0.25 s; the cause was the rough outline,
    which took the crescent's inner side, now fixed in ``calibrate.silhouette._ransac_circle``, after
    which every pick there fits.)
    """
    pick = pick_silhouette_frame(frames)
    longer = sorted((f for f in frames if f[1] > pick[1]), key=lambda f: f[1])
    shorter = sorted((f for f in frames if f[1] < pick[1]), key=lambda f: -f[1])
    return [pick] + longer + shorter


def consensus_fits(fits: list[tuple]) -> list:
    """Each group's silhouette fit, replaced by its pose's consensus where one exists.

    ``fits``: (turntable angle, SphereFit) per group. Groups that share a turntable angle photograph
    the sphere where it stands (only the light moved), so they share one true outline: with
    :data:`CONSENSUS_MIN_GROUPS` or more, every such group takes the fit whose centre lies nearest the
    groups' component-wise median (one of the fits, not an average, so every field stays consistent).
    A light that leaves most of the outline dim or lights the limb unlike the limb model can pull one
    group's centre several mm off (on Monte Carlo wax with a sweep: the 15 mm sphere lit from 30 deg,
    3.6 mm; the consensus 0.1 mm). The consensus's ``centre_stderr_mm`` keeps the chosen fit's limb part whole (one medium's limb
    for every group) and divides its outline part by the square root of the number of groups that agree
    with it (within 3 combined standard uncertainties); its stated depth and lateral parts likewise (the
    limb's share of each, alternatives and edge term, kept whole).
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
        # the chosen centre is confirmed by the groups whose centres agree with it within 3 combined
        # standard uncertainties (independent outlines, lit differently): its own over sqrt(their number)
        ses = np.array([out[i].centre_stderr_mm for i in idx])
        se_best = out[best].centre_stderr_mm
        dist = np.linalg.norm(centres - np.asarray(out[best].centre_mm), axis=1)
        agree = dist <= 3.0 * np.sqrt(ses ** 2 + se_best ** 2)
        # only the outline's own scatter averages down over the groups; the limb model's bias is one
        # for all of them (one outline, one medium), so it is kept whole
        limb = out[best].limb_stderr_mm
        n_agree = np.sqrt(max(int(agree.sum()), 1))
        parts = np.sqrt(max(se_best ** 2 - limb ** 2, 0.0)) / n_agree
        stated = {}
        for axis in ("depth", "lateral"):       # the stated split likewise (where the fit carries it)
            whole, shared = getattr(out[best], f"{axis}_stderr_mm", None), getattr(out[best], f"limb_{axis}_stderr_mm", 0.0)
            if whole is not None:
                stated[f"{axis}_stderr_mm"] = float(np.hypot(np.sqrt(max(whole ** 2 - shared ** 2, 0.0)) / n_agree, shared))
        chosen = replace(out[best], centre_stderr_mm=float(np.hypot(parts, limb)), limb_stderr_mm=limb, **stated)
        for i in idx:
            out[i] = chosen
    return out


def sphere_box(half: PinholeCamera, fit: SphereFit, frame: RawFrame) -> tuple[int, int, int, int]:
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


def quad_window(box: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The photosites (y0, y1, x0, x1), ends exclusive, of an inclusive box of quads."""
    y0, y1, x0, x1 = box
    return 2 * y0, 2 * y1 + 2, 2 * x0, 2 * x1 + 2


# --------------------------------------------------------------------------- the sphere's pixels
@dataclass(frozen=True)
class PixelAngles:
    """The quads of a box inside a sphere: ``inside`` (the strided box's mask) and, per inside quad,
    theta and phi (radians), the tilt (cosine of the azimuth between light and view in the tangent
    plane), the surface normal, the direction to the camera and the quad's (x, y) on the half plane."""
    inside: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    tilt: np.ndarray
    normals: np.ndarray
    views: np.ndarray
    xy: np.ndarray


def pixel_angles(*, camera: PinholeCamera, fit: SphereFit, box, radius_mm: float, light_direction,
                 margin_rad: float, stride: int = 1) -> PixelAngles:
    """Quads of ``box`` (inclusive, on the half-resolution plane of ``camera``; every ``stride``-th
    along each axis) inside the sphere, minus an edge margin, with their angles."""
    y0, y1, x0, x1 = box
    ys, xs = np.mgrid[y0:y1 + 1:stride, x0:x1 + 1:stride]
    rays = camera.rays(xs.astype(np.float64), ys.astype(np.float64))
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
    ld = np.asarray(light_direction, dtype=np.float64)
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
    return PixelAngles(inside=inside, theta=theta, phi=phi, tilt=tilt, normals=nn, views=vv,
                       xy=np.column_stack([xs[inside], ys[inside]]))


def occlusion(vals: np.ndarray, theta: np.ndarray, xy: np.ndarray, *, where: str, sphere: str | None = None,
              lit_deg: float = 60.0, level: float = 0.2, limit: float = 0.01) -> tuple[np.ndarray, list[QaWarning]]:
    """Leave out lit-side pixels at background level (something in front of the sphere) and say so.

    Where theta < ``lit_deg`` every pixel of a lit sphere is bright: its value over max(cos theta,
    0.25) stays near the lit side's median. A pixel below ``level`` of that is taken as occluded
    (set NaN, so it is not binned); more than ``limit`` of the lit side so is a warning. The dark
    side cannot be told from darkness, so beyond a warning the occluder is taken as straight-edged:
    every pixel at or beyond the occluded lit pixels along the direction from the visible to the
    occluded ones (in the image) is left out too (losing a little data rather than keeping a wrong one).
    Returns the values and the warnings.
    """
    warnings: list[QaWarning] = []
    gray = vals.mean(axis=1)
    lit = (theta < np.radians(lit_deg)) & np.isfinite(gray)
    if lit.sum() < 50:
        return vals, warnings
    ratio = gray / np.maximum(np.cos(theta), 0.25)
    ref = float(np.median(ratio[lit]))
    occluded = lit & (ratio < level * ref)
    frac = occluded.sum() / lit.sum()
    if frac > limit:
        warnings.append(QaWarning(
            code="occluded", sphere=sphere, value=float(frac), limit=limit, where=where,
            message=f"{where}: {100 * frac:.1f}% of the lit side is at background level (limit "
                    f"{100 * limit:.0f}%): occluded (a support, a cup?) or shadowed; those pixels are left out"))
        d = xy[occluded].mean(axis=0) - xy[lit & ~occluded].mean(axis=0)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        proj = xy @ d
        occluded = occluded | (proj >= proj[occluded].min() - 1.0)
    if occluded.any():
        vals = vals.copy()
        vals[occluded] = np.nan
    return vals, warnings


@dataclass(frozen=True)
class SphereSamples:
    """A sphere's pixels in one image: their angles, their radiance (N, 3: white-balanced camera RGB,
    as measured) and the values binned (N, C: the channels asked for, occluded pixels NaN)."""
    angles: PixelAngles
    radiance: np.ndarray
    values: np.ndarray
    warnings: tuple[QaWarning, ...] = ()


def sample_sphere(radiance: np.ndarray, *, fit: SphereFit, camera: PinholeCamera, box, radius_mm: float,
                  light_direction, margin_rad: float, stride: int = 1, channels: str = "gray",
                  frame: RawFrame | None = None, where: str = "", sphere: str | None = None) -> SphereSamples:
    """Image + fit -> samples: every quad of ``radiance`` (the strided box's (rows, cols, 3) radiance)
    inside the fitted sphere, minus ``margin_rad``, with its theta, phi and tilt; occluded lit pixels
    left out (:func:`occlusion`) and the channels taken (``frame``'s colour matrix for "luminance")."""
    ang = pixel_angles(camera=camera, fit=fit, box=box, radius_mm=radius_mm, light_direction=light_direction,
                       margin_rad=margin_rad, stride=stride)
    rad = radiance[ang.inside]
    vals, warnings = occlusion(rad, ang.theta, ang.xy, where=where, sphere=sphere)
    return SphereSamples(angles=ang, radiance=rad, values=channel_values(vals, channels, frame),
                         warnings=tuple(warnings))


def check_shot(*, peak_dn: float, white_dn: float, clipped: bool, read_noise_dn: float, fit: SphereFit,
               distortion, nominal_distance_mm: float | None, where: str, sphere: str) -> list[QaWarning]:
    """The silhouette shot of a group checked (``calibrate.qa``): exposure (its brightest unclipped
    sphere signal ``peak_dn``; ``clipped``: some sphere quads clipped), ambient light (the fit's
    background), the sphere's position (its fitted distance and how far off the axis; without lens
    ``distortion``, whether its outline is bent), and its geometry's own uncertainty
    (``qa.check_geometry``: the centre's jackknife standard uncertainty against 0.3 mm)."""
    gain = 1.0                                      # DN per electron is not known here: shot noise at 1 e/DN
    out = qa.check_exposure(peak_dn, white_dn, where=where, clipped=clipped, sphere=sphere,
                            peak_stderr_dn=math.sqrt(max(peak_dn, 0.0) / gain + read_noise_dn ** 2))
    out += qa.check_ambient(fit.background, max(peak_dn, white_dn) if clipped else peak_dn, where=where,
                            background_stderr=fit.background_stderr, sphere=sphere)
    off_axis = float(np.degrees(np.arccos(fit.centre_mm[2] / np.linalg.norm(fit.centre_mm))))
    # the distance is known as well as the outline's radius: to about the edge points' RMS
    d_se = fit.distance_mm * fit.rms_px / max(float(fit.ellipse_axes_px[0]), 1.0)
    stretch = None
    if distortion is None:          # the outline should be the perspective ellipse: is it bent?
        stretch = qa.outline_stretch(fit.edge_points_px, fit.ellipse_centre_px, fit.ellipse_axes_px,
                                     fit.ellipse_angle_deg)
    out += qa.check_position(fit.distance_mm, nominal_distance_mm, off_axis, where=where,
                             distance_stderr_mm=d_se, stretch_px=stretch, sphere=sphere)
    out += qa.check_geometry(fit.centre_stderr_mm, where=where, sphere=sphere, occluded=fit.occluded,
                             edge_width_px=fit.edge_width_px, radius_px=float(fit.ellipse_axes_px[0]),
                             limb_stderr_mm=fit.limb_stderr_mm, stated_mm=fit.stated_stderr_mm)
    return out


def check_clipped(clipped: np.ndarray, *, limit: float, where: str, sphere: str) -> list[QaWarning]:
    """Sphere pixels clipped in every exposure (``clipped``: per pixel): a warning above ``limit``;
    refused above half of them."""
    if clipped.mean() > limit:
        if clipped.mean() > 0.5:
            raise UserError(where, f"sphere {sphere}: {100 * clipped.mean():.0f}% of the sphere is "
                            "clipped in every exposure of the bracket", hint="add a shorter exposure")
        return [QaWarning(code="clipped", sphere=sphere, value=float(clipped.mean()), limit=limit, where=where,
                          message=f"{where}: {100 * clipped.mean():.1f}% of sphere pixels clipped in every exposure "
                                  f"(limit {100 * limit:.1f}%); they are left out")]
    return []


def centred_stderr(b: BinnedSamples) -> BinnedSamples:
    """R and B standard errors of bins of centred quads (``superpixels(centre_rb=True)``): the
    scatter of resampled values understates the variance of their mean by ``CENTRED_VARIANCE``
    (measured on sessions with 200 DN read noise: RMS of error / stderr 0.74-1.05 with it, 1.19-1.71
    without). Only for every quad: quads a stride apart share no photosite."""
    se = b.stderr.copy()
    se[..., [0, 2]] /= np.sqrt(CENTRED_VARIANCE)
    return replace(b, stderr=se)


@dataclass(frozen=True)
class PolarizationInputs:
    """One group's cross- and parallel-polarized radiance of the same pixels (N, 3), their angles,
    the light's direction, the colour matrix to XYZ and the group's silhouette fit."""
    cross: np.ndarray
    parallel: np.ndarray
    angles: PixelAngles
    light_direction: np.ndarray
    to_xyz: np.ndarray
    fit: SphereFit
    illuminant_xy: tuple


def check_sphere_polarization(inputs: PolarizationInputs, *, sphere: str, light_limit_deg: float
                              ) -> tuple[PolarizationCheck | None, list[QaWarning]]:
    """Compare the parallel shots with the cross ones (``calibrate.polarization``): the check (None
    where not possible) and its warnings (the highlight puts the light elsewhere than the session)."""
    fit = inputs.fit
    # the normals are known as well as the outline: its centre and radius each to about the edge
    # points' RMS (measured centre errors on the simulator: up to half of it), over its radius
    r_px = max(float(fit.ellipse_axes_px[0]), 1.0)
    normal_se = math.sqrt(2.0) * fit.rms_px / r_px
    a = inputs.angles
    try:
        chk = check_polarization(inputs.cross, inputs.parallel, a.xy, a.normals, a.views, inputs.light_direction,
                                 to_xyz=inputs.to_xyz, illuminant_xy=inputs.illuminant_xy,
                                 normal_stderr_rad=normal_se)
    except ValueError as exc:
        return None, [QaWarning(code="polarization_check", sphere=sphere,
                                message=f"sphere {sphere}: cross-polarization check not possible: {exc}")]
    limit = max(light_limit_deg, LIGHT_SIGMA * chk.light_stderr_deg)
    if chk.light_disagreement_deg > limit:
        return chk, [QaWarning(
            code="light_disagreement", sphere=sphere, value=chk.light_disagreement_deg, limit=limit,
            message=f"sphere {sphere}: the highlight puts the light {chk.light_disagreement_deg:.2f} "
                    f"+- {chk.light_stderr_deg:.2f} deg from the session's direction "
                    f"({chk.light_disagreement_sigma:.1f} sigma; limit {limit:.2f} deg, the larger of "
                    f"{light_limit_deg:g} deg and {LIGHT_SIGMA:g} sigma): measure the light's "
                    "direction again and correct [light] direction in session.toml")]
    return chk, []


# --------------------------------------------------------------------------- the view model
@dataclass(frozen=True)
class ViewModelChoice:
    """The view model chosen (``chosen``: its name, ``falloff``: its fit, per channel where asked),
    every model fitted (``fits``, name -> FalloffFit: summary.json's alternatives), the other usable
    models' parameters (``alternatives``: the profiles' model uncertainty) and the warnings."""
    chosen: str
    falloff: FalloffFit
    fits: dict
    alternatives: tuple[dict, ...]
    warnings: tuple[QaWarning, ...] = ()


def candidate_models(view_model: str, *, swept: bool) -> tuple[str, ...]:
    """The models fitted: the one asked for, or with "auto" the Gaussian and Fresnel ones, and the
    tilt term only where some sphere was lit from several directions (``swept``).

    With one light, a pixel's tilt is fixed by where it sits, and the fit can trade it against
    P(theta) (on a 24 MP single-light session it took fresnel-tilt for a 3 % lower residual and the
    rows came out 2.1 % off instead of 0.4 % with plain fresnel)."""
    auto = ("gaussian", "fresnel", "fresnel-tilt") if swept else ("gaussian", "fresnel")
    return auto if view_model == "auto" else (view_model,)


def choose_view_model(*, binned: Sequence[BinnedSamples], binned_tilt: Sequence[BinnedSamples], swept: bool,
                      options: CalibrationOptions, where: str = "") -> ViewModelChoice:
    """Binned samples of every sphere -> the chosen view model and the others fitted.

    Every model is fitted on the same bins (split by tilt class, so their residuals compare), in
    blocks of 2 theta bins so small spheres contribute rows too; too few pixels for that: unsplit
    2 x 2 blocks. "auto" takes the simplest model unless a richer one explains the data clearly
    better (3 % lower rms); models whose fit is ill-conditioned are not taken. Where none can be
    taken, the paper's Gaussian, with a warning.
    """
    models = candidate_models(options.view_model, swept=swept)
    warnings: list[QaWarning] = []
    fits = {}
    tilt_bins = [coarsen(b, 2, 1) for b in binned_tilt]
    plain_bins = [coarsen(b, 2, 2) for b in binned]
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
        raise UserError(where, f"--view-model {options.view_model}: too few pixels per bin to fit "
                        "a tilt-dependent view model", hint="use --view-model fresnel, or larger images")
    usable = [m for m in models if not fits[m].warnings]
    chosen = None
    for m in usable:
        if chosen is None or fits[m].rms_log < 0.97 * fits[chosen].rms_log:
            chosen = m
    if chosen is None:
        why = "no (sphere, theta) row shows phi varying enough" if not fits else \
            "; ".join(w for m in models for w in fits[m].warnings)
        warnings.append(QaWarning(
            code="view_falloff_paper",
            message=f"view falloff: {why}; using the paper's Gaussian, c = {PAPER_C_DEG} deg, a = 0, instead "
                    "(photograph larger spheres or more view angles to fit it)"))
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
        per = fit_view_falloff(bins, model=chosen, phi_max_deg=options.phi_max_deg,
                               min_count=options.min_count_fit, per_channel=True)
        falloff = adopt_per_channel(per) if options.per_channel_falloff else per
    warnings += [as_warning(w, code="view_falloff_fit") for w in falloff.warnings]
    # the other view models fitted to the same data, for the profiles' model uncertainty
    others = tuple(fits[m].params for m in usable if m != chosen and m in fits)
    return ViewModelChoice(chosen=chosen, falloff=falloff, fits=fits, alternatives=others, warnings=tuple(warnings))


def check_leak(checks: Sequence[PolarizationCheck], *, leak_limit: float, lens_only: bool, where: str
               ) -> list[QaWarning]:
    """The spheres' cross-polarization leak (their inverse-variance mean) above ``leak_limit`` and
    :data:`LEAK_SIGMA` of its standard error; ``lens_only``: the session has no polarizer on the light."""
    if not checks:
        return []
    w = np.array([1.0 / max(c.leak_stderr, 1e-6) ** 2 for c in checks])
    leak = float(np.sum(w * [c.leak for c in checks]) / w.sum())
    leak_se = float(1.0 / np.sqrt(w.sum()))
    if leak > leak_limit and leak > LEAK_SIGMA * leak_se:
        return [QaWarning(
            code="polarization_leak", value=leak, limit=leak_limit, where=where,
            message=f"{where}: cross-polarization leak {100 * leak:.2f}% +- {100 * leak_se:.2f}% of the "
                    f"specular reflection at the mirror direction, {len(checks)} sphere(s) (limit "
                    f"{100 * leak_limit:.1f}%, and {LEAK_SIGMA:g} sigma): "
                    + ("the session has a polarizer on the lens only, which removes the reflection only near "
                       "Brewster's angle; put a linear polarizer on the light, crossed with the lens'"
                       if lens_only else "check that the light's polarizer is crossed with the lens'"))]
    return []


def check_view_model(choice: ViewModelChoice) -> list[QaWarning]:
    """Where the chosen view model does not describe the data: the separable model misses some phi
    bins, or the fit ends at a bound."""
    falloff = choice.falloff
    out = list(qa.check_separability(falloff.residual_by_phi))
    if falloff.at_bounds:
        out.append(QaWarning(code="view_falloff_bound",
                             message=f"view falloff: the {choice.chosen} fit ends at its bound "
                                     f"({', '.join(falloff.at_bounds)}): the model does not describe these data"))
    return out


# --------------------------------------------------------------------------- a sphere's profile
@dataclass(frozen=True)
class SphereProfile:
    """A sphere's profile at phi = 0, its measured theta range, the RMS relative spread between its
    turntable angles' profiles (None without several) and its warnings."""
    profile: ThetaProfile
    theta_measured_deg: tuple[float, float]
    spread_rel: float | None
    warnings: tuple[QaWarning, ...] = ()


def build_profile(*, binned: BinnedSamples, binned_tilt: BinnedSamples, falloff: dict, options: CalibrationOptions,
                  sphere: str, alternatives: Sequence[dict] = (), group_binned: Sequence[BinnedSamples] = (),
                  pole_fill: tuple[np.ndarray, np.ndarray] | None = None) -> SphereProfile:
    """A sphere's binned samples and the view model (``falloff``: its parameters) -> its profile.

    ``alternatives``: the other usable view models' parameters (the profile's ``view_model`` term);
    ``group_binned``: the samples of each turntable angle, for the spread between them; ``pole_fill``:
    (values, stderr) of the lit pole's gap (the bins below the first measured one, (lo, C)) from
    :func:`material_pole_fills` (the mean of the fitted medium's row and the line), in place of the line
    in cos(theta) alone; its bins are marked ``material``.
    """
    opts = options
    b = binned_tilt
    raw, corr, se, count = correct_profile(b, falloff, phi_max_deg=opts.phi_max_deg, min_count=opts.min_count,
                                           prefer_normal_deg=opts.prefer_normal_deg)
    raw = correct_profile(binned, {"model": "none"}, phi_max_deg=90.0, min_count=opts.min_count)[0]
    min_phi = min_phi_per_theta(b)
    theta = b.theta_centres_deg
    measured = np.isfinite(corr).all(axis=1) & (count >= opts.min_count)
    where = f"sphere {sphere}"
    if measured.sum() < 10:
        raise UserError(where, f"only {int(measured.sum())} theta bins have enough pixels "
                        f"(need 10)", hint="the sphere is too small in the image or too dark")
    idx = np.nonzero(measured)[0]
    lo, hi = idx[0], idx[-1]
    # interior holes are filled too; the measured range is the span of measured bins
    filled, err = fill_theta(theta, np.nan_to_num(corr), np.nan_to_num(se), measured)
    line = pole_fill_line(theta, np.nan_to_num(corr), np.nan_to_num(se), measured)
    material = None
    if pole_fill is not None and lo > 0 and np.shape(pole_fill[0])[0] == lo:
        filled[:lo], err[:lo] = pole_fill               # the gap at the lit pole: the medium's row and the line
        material = np.arange(theta.size) < lo
    elif line is not None:                             # the gap at the lit pole: a line in cos(theta)
        filled[:lo], err[:lo] = line
    modelled = measured & ~(min_phi <= opts.near_normal_deg)
    terms = profile_model_terms(b, filled, measured, falloff=falloff, alternatives=list(alternatives),
                                phi_max_deg=opts.phi_max_deg, min_count=opts.min_count,
                                prefer_normal_deg=opts.prefer_normal_deg)
    profile = ThetaProfile(theta_deg=theta, raw=raw, corrected=filled, stderr=err, count=count, measured=measured,
                           min_phi_deg=min_phi, modelled=modelled, model_terms=terms, material=material)
    theta_measured = (float(b.theta_edges_deg[lo]), float(b.theta_edges_deg[hi + 1]))
    warnings: list[QaWarning] = []
    for c in range(filled.shape[1]):                   # the first channel that is thin somewhere says so
        found = qa.check_theta_coverage(theta, count, theta_measured, where=where, values=filled[:, c],
                                        stderr=err[:, c], min_count=opts.min_count, sphere=sphere)
        warnings += found
        if found:
            break
    for c in range(filled.shape[1]):
        warnings += qa.check_profile_plausible(theta, filled[:, c], err[:, c], measured, where=where, sphere=sphere)
    spread = None
    if group_binned:
        profs = []
        for gb in group_binned:
            _, gc, _, gn = correct_profile(gb, falloff, phi_max_deg=opts.phi_max_deg, min_count=opts.min_count)
            profs.append(gc[:, 0])
        profs = np.array(profs)
        both = np.all(np.isfinite(profs), axis=0) & measured
        if both.any():
            mean = profs[:, both].mean(axis=0)
            spread = float(np.sqrt(np.mean(profs[:, both].std(axis=0) ** 2)) / np.sqrt(np.mean(mean ** 2)))
    return SphereProfile(profile=profile, theta_measured_deg=theta_measured, spread_rel=spread,
                         warnings=tuple(warnings))


#: the material fit's warnings that say the medium does not explain the rows: the line fills the gap then. Not
#: its chi^2: that measures the disagreement against the rows' stated errors, and rows known to 0.5 % (the Monte
#: Carlo truth rows themselves: skin1's chi^2 11) exceed it by the surrogate's own percent-level error
_POLE_FILL_REFUSED = ("material_row_residual", "material_outside_model")


@dataclass(frozen=True)
class _Row:
    """A profile as calibrate.material.fit_material reads it (lut.build.ProfileRow's fields it uses)."""
    kappa_per_mm: float
    theta_deg: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    measured: np.ndarray
    model_stderr: np.ndarray | None


@dataclass(frozen=True)
class PoleFills:
    """What :func:`material_pole_fills` found: sphere id -> (values, stderr) of its lit pole's gap from the
    fitted medium (empty where the line fills it), the fit (None where there was none), and one sentence
    saying which fill was used and why."""
    fills: dict
    fit: object | None
    note: str


def material_pole_fills(spheres: Sequence, falloff: dict, *, nfit: int | None = None) -> PoleFills:
    """The lit pole's gap of every sphere that has one, from the medium fitted to all spheres' measured bins
    and from the line through the bins nearest the pole: the two routes' mean.

    ``spheres``: duck-typed (``spec.id``, ``spec.radius_mm``, ``profile`` a :class:`ThetaProfile`); ``nfit``:
    the bins fitted (default calibrate.profiles.pole_fit_bins of each gap). The medium
    is fitted with the Monte Carlo forward model (``calibrate.material.fit_material``, forward "mc", eta the
    surrogate's nearest to the Fresnel view fit's where there is one) to the measured bins of every sphere; its
    row at the sphere's radius, times the one scale per channel that matches it to the ``nfit`` measured bins
    nearest the pole (weights 1 / (stderr^2 + model_stderr^2)), has its shape from the physics and its level
    from the photographs; the line in cos(theta) through the same bins (calibrate.profiles.pole_fill_line) is
    the photographs' own extrapolation. Their errors are largely independent, so the gap is their mean (stderr:
    each one's, carried through); the profile's ``fill`` term (calibrate.profiles.profile_model_terms) then
    holds half their difference and the splines' disagreement. On 9 Monte Carlo sessions with one light (wax,
    g 0.8 wax, skin1; 640 and 1920 px; 42 spheres, 24 of bench/bench_mc_accuracy.py and 18 held out) the gap
    read at worst 3.8 % RMS off the truth by the line alone (6.4 % through 10 bins, the fill before), 2.3 % by
    the medium alone, 1.7 % by their mean (bench/bench_pole_fill.py; docs/METHOD.md). Where the fit fails or
    the medium does not explain the rows (a row over calibrate.material.ROW_RESIDUAL_LIMIT, a medium off the
    surrogate's grid: the dipole sample session's 15 mm row, 6.8 %) the line alone fills every gap, and the
    note says why.
    """
    def bins(p):
        return pole_fit_bins(int(np.argmax(p.measured))) if nfit is None else nfit

    gaps = [s for s in spheres if s.profile.measured.any() and not s.profile.measured[0]
            and int(s.profile.measured.sum()) >= bins(s.profile)]
    if not gaps:
        return PoleFills({}, None, "")
    rows = [_Row(1.0 / s.spec.radius_mm, s.profile.theta_deg, s.profile.corrected, s.profile.stderr,
                 s.profile.measured, s.profile.model_stderr) for s in spheres]
    try:
        fit = fit_material(rows, eta=fresnel_eta(falloff), forward="mc", draws=0)
    except ValueError as exc:
        return PoleFills({}, None, f"lit pole filled by the line in cos(theta): the material fit failed ({exc})")
    refused = [w for w in fit.warnings if w.code in _POLE_FILL_REFUSED]
    if refused or not fit.inside_model:
        why = refused[0].message if refused else "the medium lies outside the surrogate's grid"
        return PoleFills({}, fit, f"lit pole filled by the line in cos(theta), not from the fitted medium: {why}")
    fills = {}
    for s in gaps:
        p = s.profile
        idx = np.nonzero(p.measured)[0]
        lo, sel = int(idx[0]), idx[:bins(p)]
        pred = np.asarray(fit.predict(s.spec.radius_mm, p.theta_deg), dtype=np.float64)         # (T, C)
        se = np.asarray(p.stderr, dtype=np.float64)
        if p.model_stderr is not None:
            se = np.hypot(se, p.model_stderr)
        w = 1.0 / np.maximum(se[sel], 1e-300) ** 2
        den = np.sum(w * pred[sel] ** 2, axis=0)
        if not np.all(np.isfinite(pred)) or np.any(den <= 0):
            continue
        k = np.sum(w * pred[sel] * p.corrected[sel], axis=0) / den
        k_se = np.sqrt(np.sum((w * pred[sel]) ** 2 * se[sel] ** 2, axis=0)) / den
        line, line_se = pole_fill_line(p.theta_deg, p.corrected, p.stderr, p.measured, nfit=bins(p))
        fills[s.spec.id] = (np.maximum(0.5 * (k * pred[:lo] + line), 0.0),
                            0.5 * np.hypot(np.abs(pred[:lo]) * k_se, line_se))
    note = (f"lit pole of {len(fills)} sphere(s) filled by the mean of the fitted medium's row ({fit.model}; "
            f"every row within {100 * max(r.rel_rms for r in fit.rows):.1f} % RMS of it) and the line in "
            "cos(theta)") if fills else ""
    return PoleFills(fills, fit, note)


def material_flat_shape(spheres: Sequence, falloff: dict, *, fit=None) -> dict | None:
    """The flat limit's theta shape (kappa = 0) from the medium fitted to every sphere's rows, where every sphere's
    lit pole was photographed (a light sweep: no gap wider than :data:`FLAT_SHAPE_MAX_GAP_DEG`); None otherwise,
    or where the fit fails or the medium does not explain the rows (as :func:`material_pole_fills` refuses it).

    A slab's row is not Ft(theta) cos(theta) exactly: light enters obliquely nearer the surface and more of it comes
    back, so on Monte Carlo media the truth is broader (+5-9 % at 70-80 deg), and with a sweep that shape was most
    of the 500 mm rows' 2.4-2.5 % error. The fitted medium's row at the largest radius its surrogate holds for every
    channel (200 transport mean free paths, at most 500 mm: flat to within its curvature there) is that shape from
    physics, its level from the photographs. With one light the medium's lit pole is an extrapolation of the rows'
    own (their lit side reads 1-4 % steep through the view model) and took skin1's 500 mm row from 2.3 to 3.3 %,
    so there Ft cos(theta) stays. Returns summary.json's ``flat_shape``: ``source`` "material", ``radius_mm``,
    ``theta_deg`` (0, then the surrogate's bin centres), ``shape`` (the channels' mean, 1 at theta 0, even there)
    and ``note``. ``fit``: the medium :func:`material_pole_fills` already fitted to the same measured bins (its
    ``PoleFills.fit``), used instead of fitting again."""

    def gap_deg(p):
        return float(p.theta_deg[int(np.argmax(p.measured))]) if p.measured.any() else math.inf

    if not spheres or any(gap_deg(s.profile) > FLAT_SHAPE_MAX_GAP_DEG for s in spheres):
        return None
    if fit is None:
        rows = [_Row(1.0 / s.spec.radius_mm, s.profile.theta_deg, s.profile.corrected, s.profile.stderr,
                     s.profile.measured, s.profile.model_stderr) for s in spheres]
        try:
            fit = fit_material(rows, eta=fresnel_eta(falloff), forward="mc", draws=0)
        except ValueError:
            return None
    if not fit.inside_model or any(w.code in _POLE_FILL_REFUSED for w in fit.warnings):
        return None
    radius = float(min(FLAT_SHAPE_RADIUS_MM, 0.999 * TAU[-1] * min(fit.transport_mfp_mm)))
    theta = (np.arange(45) + 0.5) * 4.0
    pred = np.asarray(fit.predict(radius, theta), dtype=np.float64)                       # (T, C)
    if not (np.all(np.isfinite(pred)) and np.all(pred[0] > 0)):
        return None
    shape = np.mean(np.maximum(pred, 0.0) / pred[0], axis=1)
    # the bins nearest the pole hold the least solid angle, so the surrogate's noise is largest there (+-1.5 %
    # at 6-10 deg on the wax sweep): below POLE_SMOOTH_DEG the row is the quadratic in cos(theta) fitted to the
    # bins up to twice that (weights sin theta, the bins' solid angle), and the row is scaled to it at theta 0
    near = theta <= 2.0 * FLAT_SHAPE_POLE_SMOOTH_DEG
    ct = np.cos(np.radians(theta))
    w = np.sqrt(np.sin(np.radians(theta[near])))
    coef, *_ = np.linalg.lstsq(np.stack([np.ones(near.sum()), ct[near], ct[near] ** 2], axis=1) * w[:, None],
                               shape[near] * w, rcond=None)
    smooth = coef[0] + coef[1] * ct + coef[2] * ct ** 2
    shape = np.where(theta < FLAT_SHAPE_POLE_SMOOTH_DEG, smooth, shape)
    top = float(coef.sum())                                        # the quadratic at theta = 0
    if not top > 0:
        return None
    shape = np.maximum(shape / top, 0.0)
    return {"source": "material", "radius_mm": radius, "theta_deg": [0.0] + theta.tolist(),
            "shape": [1.0] + shape.tolist(),
            "note": (f"kappa = 0: the flat limit's theta shape from the fitted medium ({fit.model}) at r = "
                     f"{radius:.0f} mm (every sphere's lit pole photographed); its difference from Ft cos(theta) is "
                     "in lut_sigma's flat_limit term")}


#: the flat limit's shape is the fitted medium's row at this radius at most (calibrate.steps.material_flat_shape)
FLAT_SHAPE_RADIUS_MM = 500.0
#: ... where every sphere's first measured theta bin lies within this of the lit pole. A light sweep leaves
#: 0.5-2.5 deg there on the 15-25 mm spheres at 640 px (the pole's bins hold few pixels: their solid angle
#: goes as sin(theta)); one light at 90 deg never sees theta below 18-28 deg near the normal.
FLAT_SHAPE_MAX_GAP_DEG = 5.0
#: ... whose bins below this are the quadratic in cos(theta) through the bins up to twice this (the pole's noise)
FLAT_SHAPE_POLE_SMOOTH_DEG = 20.0
