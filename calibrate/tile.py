"""The flat tile: the kappa = 0 row measured on a thick slab of the spheres' material.

A slab lit by a collimated beam is translation invariant, so its face is uniform but for the view,
and each shot sees the whole face at one theta (normal to light) and at the phi its pixels see it
from. The face's normal at turntable angle ``a`` is ``acquire.plan.light_direction_from_angle(a)``
(it faces the camera at 0, positive angles turn it to the camera's left, the turntable's axis the
camera's y axis: docs/FORMATS.md section 1).

Per group of shots at one (turntable angle, light) (their exposures merged as a sphere's,
``calibrate.hdr``): the face is found as the bright quadrilateral (threshold at half its level, the
largest connected region; its corners the region's extremes along the two diagonals, refined by a
straight-line fit to each edge's boundary pixels); only its inner part is used, the points of face
coordinates 25-75 % along each side (the inner 50 % of the side, a quarter of the area) mapped through
the corners' homography: within a few diffusion lengths of the edges a real slab loses light out of
its sides, and pixels there straddle the edge. Each pixel's phi comes from its own ray (perspective).
A shot whose face touches the frame's border, or whose inner part is clipped in every exposure, is
refused with one line.

After the view model is chosen (``calibrate.steps.choose_view_model``), :func:`tile_profile`
divides every pixel by V(phi) and takes the 4-sigma clipped mean per channel: P_0(theta) with its
standard error, at each measured theta. theta >= 90 deg is 0 (the unlit face of a slab emits
nothing: taken as measured, with no error); between the measured angles the row is filled along theta
by the spheres' spline (``calibrate.profiles.fill_theta``), on its ratio to a slab's first-order
shape cos(theta) T(theta) (:func:`flat_shape`). Its model terms as a sphere's
(``profile_model_terms``): ``view_model`` is the largest change when another fitted view model
replaces the chosen one, ``fill`` the largest change when another spline fills the gaps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import UserError
from core.stats import MAD_SIGMA
from acquire.plan import light_direction_from_angle
from calibrate.frames import camera_for, channel_values, exposure_of, linear_frame
from calibrate.hdr import Exposure, merge_exposures
from calibrate.profiles import ThetaProfile, channel_falloffs, fill_theta, fresnel_falloff, view_falloff
from calibrate.rawio import open_frame, superpixels
from calibrate.warnings import QaWarning

#: the part of the face used: face coordinates INNER_LO..INNER_HI along each side (see the module docstring)
INNER_LO, INNER_HI = 0.25, 0.75
#: a face smaller than this many quads in the image cannot be measured
MIN_FACE_QUADS = 40
#: sigma clipping of the inner pixels (as ``calibrate.profiles.bin_samples``)
CLIP_SIGMA = 4.0


@dataclass(frozen=True)
class FaceFit:
    """The face found in one shot: corners (4, 2) on the half-resolution (quad) plane, in order
    top-left, top-right, bottom-right, bottom-left; the face's level and how many quads it covers."""
    corners_px: np.ndarray
    level: float
    quads: int


@dataclass(frozen=True)
class TileSamples:
    """One (turntable angle, light) group of a tile: its inner pixels' values (N, C), phi and tilt (N,)."""
    turntable_deg: float
    light_direction: tuple
    theta_rad: float
    phi_rad: np.ndarray
    tilt: np.ndarray
    values: np.ndarray
    shots: tuple
    face: FaceFit
    radius: np.ndarray | None = None     # (N,) max(|u - 1/2|, |v - 1/2|) in face coordinates: 0 centre, 1/4 rim


#: the inner part's centre (face radius < 1/8) and rim (1/8 .. 1/4) may differ by this much, relative,
#: before a tile is taken as too small for its material (light lost out of its sides reaches the part used)
UNIFORMITY_LIMIT = 0.01


@dataclass(frozen=True)
class TileRow:
    """A tile's kappa = 0 row (:func:`tile_profile`): ``profile``, a ThetaProfile on the spheres' theta
    grid, its ``model_terms`` set; ``knots``, per measured angle: theta_deg, phi_deg, value, stderr,
    view-model term; the measured theta range."""
    profile: ThetaProfile
    knots: tuple[dict, ...]
    theta_measured_deg: tuple[float, float]


@dataclass(frozen=True)
class TileResult:
    """A tile's kappa = 0 row (``profile``: a ThetaProfile on the spheres' theta grid, its ``model_terms``
    set) and what it rests on."""
    id: str
    size_mm: float
    samples: tuple[TileSamples, ...]
    profile: ThetaProfile | None = None
    knots: tuple[dict, ...] = ()       # per group: theta_deg, phi_deg, value, stderr, view-model term
    theta_measured_deg: tuple[float, float] = (math.nan, 180.0)
    warnings: tuple[QaWarning, ...] = ()


# --------------------------------------------------------------------------- finding the face
def find_face(gray: np.ndarray, *, where: str) -> FaceFit:
    """The tile's face in a half-resolution gray radiance image (NaN allowed: clipped or unknown).

    Raises
    ------
    UserError
        No bright region, too small a one, or a face touching the image border (out of frame).
    """
    from scipy import ndimage             # heavy: only where a tile is measured

    img = np.asarray(gray, dtype=np.float64)
    fin = np.isfinite(img)
    vals = img[fin]
    if vals.size == 0 or not np.any(vals > 0):
        raise UserError(where, "no face found (the frame is dark)", hint="check the tile is lit and in view")
    noise = MAD_SIGMA * float(np.median(np.abs(vals - np.median(vals))))
    peak = float(np.percentile(vals, 99.9))
    level = peak
    mask = None
    for _ in range(3):                              # threshold at half the face's level, the level its median
        mask = np.where(fin, img, np.inf) > max(0.5 * level, float(np.median(vals)) + 8 * noise)
        lab, n = ndimage.label(mask)
        if n == 0:
            raise UserError(where, "no face found (nothing stands out of the background)",
                            hint="check the tile is lit and in view; if it is dark at positive turntable angles, "
                                 "the turntable turns the other way (docs/FORMATS.md section 1): negate turntable_deg")
        sizes = ndimage.sum(mask, lab, index=np.arange(1, n + 1))
        mask = lab == (1 + int(np.argmax(sizes)))
        level = float(np.median(np.where(np.isfinite(img[mask]), img[mask], peak)))
    quads = int(mask.sum())
    if quads < MIN_FACE_QUADS:
        raise UserError(where, f"the face covers {quads} quads (need {MIN_FACE_QUADS})",
                        hint="turn the face more towards the camera, or move the camera closer")
    rows, cols = np.nonzero(mask)
    if rows.min() == 0 or cols.min() == 0 or rows.max() == img.shape[0] - 1 or cols.max() == img.shape[1] - 1:
        raise UserError(where, "the face touches the image border (out of frame)",
                        hint="centre the tile in the frame at every turntable angle")
    return FaceFit(corners_px=_corners(mask), level=level, quads=quads)


def _corners(mask: np.ndarray) -> np.ndarray:
    """Corners (4, 2) of a quadrilateral region: extremes along the diagonals, then the intersections
    of straight lines fitted to the boundary pixels of each edge (its middle 70 %)."""
    from scipy import ndimage

    ys, xs = np.nonzero(mask)
    pts = np.column_stack([xs, ys]).astype(np.float64)
    s, d = pts.sum(axis=1), pts[:, 0] - pts[:, 1]
    rough = np.array([pts[np.argmin(s)], pts[np.argmax(d)], pts[np.argmax(s)], pts[np.argmin(d)]])
    edge = mask & ~ndimage.binary_erosion(mask)
    ey, ex = np.nonzero(edge)
    bpts = np.column_stack([ex, ey]).astype(np.float64)
    lines = []
    for k in range(4):
        a, b = rough[k], rough[(k + 1) % 4]
        ab = b - a
        length = float(np.linalg.norm(ab))
        if length < 4:
            return rough
        t = (bpts - a) @ ab / length ** 2
        off = np.abs((bpts - a) @ np.array([-ab[1], ab[0]]) / length)
        sel = (t > 0.15) & (t < 0.85) & (off < 3.0)
        if sel.sum() < 3:
            return rough
        p = bpts[sel]
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c)
        lines.append((c, vt[0]))
    out = []
    for k in range(4):
        (c1, d1), (c2, d2) = lines[k - 1], lines[k]
        m = np.column_stack([d1, -d2])
        if abs(np.linalg.det(m)) < 1e-9:
            return rough
        t = np.linalg.solve(m, c2 - c1)
        out.append(c1 + t[0] * d1)
    out = np.array(out)
    # the boundary pixels' centres lie half a quad inside the region's true edge: push each corner out
    centre = out.mean(axis=0)
    return out + 0.5 * np.sign(out - centre)


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 3x3 homography taking 4 points ``src`` (4, 2) to ``dst`` (4, 2) (direct linear solve)."""
    a, b = [], []
    for (x, y), (u, v) in zip(src, dst):
        a.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        a.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        b += [u, v]
    h = np.linalg.solve(np.array(a, dtype=np.float64), np.array(b, dtype=np.float64))
    return np.append(h, 1.0).reshape(3, 3)


def face_coordinates(shape: tuple[int, int], corners_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face coordinates (u, v) of every quad centre (rows, cols): the unit square on the corners."""
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    h = homography(np.asarray(corners_px, dtype=np.float64), unit)
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    w = h[2, 0] * xs + h[2, 1] * ys + h[2, 2]
    return (h[0, 0] * xs + h[0, 1] * ys + h[0, 2]) / w, (h[1, 0] * xs + h[1, 1] * ys + h[1, 2]) / w


def inner_mask(shape: tuple[int, int], corners_px: np.ndarray, lo: float = INNER_LO, hi: float = INNER_HI) -> np.ndarray:
    """Quads (rows, cols) whose centre maps into face coordinates [lo, hi]^2 (the unit square on the corners)."""
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    h = homography(np.asarray(corners_px, dtype=np.float64), unit)
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    w = h[2, 0] * xs + h[2, 1] * ys + h[2, 2]
    u = (h[0, 0] * xs + h[0, 1] * ys + h[0, 2]) / w
    v = (h[1, 0] * xs + h[1, 1] * ys + h[1, 2]) / w
    return (u >= lo) & (u <= hi) & (v >= lo) & (v <= hi)


# --------------------------------------------------------------------------- measuring the shots
def tile_samples(session, tile, shots, corr, opts, progress) -> list[TileSamples]:
    """The inner pixels of every (turntable angle, light) group of a tile's cross-polarized shots."""
    groups: dict[tuple, list] = {}
    for s in shots:
        groups.setdefault((s.turntable_deg, s.light_direction), []).append(s)
    out = []
    for (angle, light), group in groups.items():
        where = str(session.shot_path(group[0]))
        if angle is None:
            raise UserError(where, f"tile {tile.id}: the shot has no turntable_deg; the face's normal comes from it",
                            hint="add turntable_deg to the tile's shots in session.toml")
        ld = np.asarray(light or session.light.direction, dtype=np.float64)
        ld = ld / np.linalg.norm(ld)
        exps, frame0 = [], None
        for shot in sorted(group, key=lambda s: -(s.exposure_s or 0.0)):
            w = str(session.shot_path(shot))
            mos, notes = open_frame(session.shot_path(shot), allow_srgb=opts.allow_srgb)
            frame = linear_frame(session, shot, mos, corr)
            if frame0 is not None and frame.frame_shape != frame0.frame_shape:
                raise UserError(w, f"tile {tile.id}: the shots of one turntable angle differ in size")
            frame0 = frame0 or frame
            rgb, sat = superpixels(frame, centre_rb=opts.channels == "rgb")
            exps.append(Exposure(rgb, sat, exposure_of(shot, w)))
            progress(f"decoded {shot.file}")
        merged = merge_exposures(exps, white_dn=frame0.white_dn * frame0.wb, read_noise_dn=corr.read_noise_dn)
        rad = merged.radiance
        if corr.flat is not None:
            rad = rad / corr.flat[..., None]
        gray = np.where(merged.all_clipped, np.inf, rad.mean(axis=2))     # clipped: as bright as can be
        face = find_face(gray, where=f"{where}: tile {tile.id}")
        inner = inner_mask(gray.shape, face.corners_px)
        fu, fv = face_coordinates(gray.shape, face.corners_px)
        radius = np.maximum(np.abs(fu - 0.5), np.abs(fv - 0.5))[inner]
        clipped = float(merged.all_clipped[inner].mean()) if inner.any() else 1.0
        if clipped > opts.clip_limit:
            raise UserError(where, f"tile {tile.id}: {100 * clipped:.1f}% of the face's inner part is clipped in "
                            f"every exposure (limit {100 * opts.clip_limit:.1f}%)", hint="add a shorter exposure")
        half = camera_for(session, frame0).scaled(0.5)
        ys, xs = np.nonzero(inner)
        v = -half.rays(xs.astype(np.float64), ys.astype(np.float64))
        n = np.asarray(light_direction_from_angle(angle), dtype=np.float64)
        cos_t = float(np.clip(n @ ld, -1.0, 1.0))
        cos_p = np.clip(v @ n, -1.0, 1.0)
        norm = np.sqrt(max(1.0 - cos_t ** 2, 0.0) * np.maximum(1.0 - cos_p ** 2, 0.0))
        tilt = np.clip(np.where(norm > 1e-9, (v @ ld - cos_t * cos_p) / np.maximum(norm, 1e-300), 0.0), -1.0, 1.0)
        vals = channel_values(rad[inner], opts.channels, frame0)
        keep = np.all(np.isfinite(vals), axis=1)
        if cos_t <= 0:
            raise UserError(where, f"tile {tile.id}: turntable {angle:g} deg leaves the face unlit "
                            f"(theta {math.degrees(math.acos(cos_t)):.1f} deg)", hint="take the tile at theta < 90 deg")
        out.append(TileSamples(turntable_deg=float(angle), light_direction=tuple(ld), theta_rad=math.acos(cos_t),
                               phi_rad=np.arccos(cos_p)[keep], tilt=tilt[keep], values=vals[keep],
                               shots=tuple(s.file for s in group), face=face, radius=radius[keep]))
    return out


# --------------------------------------------------------------------------- the row
def uniformity(s: TileSamples, falloff: dict) -> tuple[float, float] | None:
    """(relative difference rim - centre, its standard error) of one group's view-corrected inner part,
    channels averaged; None without face coordinates or with too few pixels in either part."""
    if s.radius is None:
        return None
    v = np.stack([view_falloff(s.phi_rad, f, s.tilt) for f in channel_falloffs(falloff, s.values.shape[1])], axis=1)
    y = (s.values / np.maximum(v, 1e-12)).mean(axis=1)
    centre, rim = y[s.radius < 0.125], y[s.radius >= 0.125]
    if centre.size < 5 or rim.size < 5:
        return None
    mc = float(centre.mean())
    if mc <= 0:
        return None
    d = float(rim.mean()) / mc - 1.0
    se = math.hypot(rim.std(ddof=1) / math.sqrt(rim.size), centre.std(ddof=1) / math.sqrt(centre.size)) / mc
    return d, se


def _clipped_mean(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column: the CLIP_SIGMA-clipped mean and its standard error."""
    mean, sd = x.mean(axis=0), x.std(axis=0, ddof=1)
    keep = np.all(np.abs(x - mean) <= CLIP_SIGMA * sd + 1e-12, axis=1)
    y = x[keep]
    return y.mean(axis=0), y.std(axis=0, ddof=1) / math.sqrt(max(y.shape[0], 1))


def group_value(s: TileSamples, falloff: dict) -> tuple[np.ndarray, np.ndarray]:
    """P_0(theta) of one group: its inner pixels divided by V(phi) (the chosen model), clipped mean and stderr."""
    c = s.values.shape[1]
    v = np.stack([view_falloff(s.phi_rad, f, s.tilt) for f in channel_falloffs(falloff, c)], axis=1)
    return _clipped_mean(s.values / np.maximum(v, 1e-12))


def flat_shape(theta_deg, eta: float | None) -> np.ndarray:
    """A lit slab's profile to first order, 1 at theta = 0: max(cos theta, 0), times the entry Fresnel
    transmittance T(theta) / T(0) where a refractive index is known (the light it lets in; the LUT's
    anchor shape, ``lut.build.LutFunction.anchor_shape``)."""
    c = np.cos(np.radians(np.asarray(theta_deg, dtype=np.float64)))
    out = np.maximum(c, 0.0)
    if eta is not None:
        out = out * np.where(c > 0, fresnel_falloff(np.arccos(np.clip(c, 0.0, 1.0)), eta=eta), 0.0)
    return out


def _fill_row(theta_grid: np.ndarray, knots_theta: np.ndarray, knots_val: np.ndarray, knots_se: np.ndarray,
              method: str = "knot-aware", eta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The row on ``theta_grid`` through measured knots (theta < 90), 0 at theta >= 90.

    Filled by ``fill_theta`` (the spheres' spline, mirrored about 0) on the ratio to
    :func:`flat_shape`, nearly constant for a slab, then multiplied back: on the profile itself a
    spline through knots 10 deg apart misses the curvature at theta = 0 by about 0.8 % (a cosine),
    and theta = 0 sets the LUT's scale."""
    grid = np.asarray(theta_grid, dtype=np.float64)
    sk = np.maximum(flat_shape(knots_theta, eta), 1e-12)[:, None]
    sg = flat_shape(grid, eta)[:, None]
    lit = grid < 90.0
    on_knot = np.array([np.any(np.abs(knots_theta - g) < 1e-9) for g in grid])
    free = lit & ~on_knot
    c = knots_val.shape[1]
    xs = np.concatenate([knots_theta, grid[free]])
    ys = np.concatenate([knots_val / sk, np.zeros((free.sum(), c))])
    ss = np.concatenate([knots_se / sk, np.zeros((free.sum(), c))])
    meas = np.concatenate([np.ones(knots_theta.size, bool), np.zeros(free.sum(), bool)])
    order = np.argsort(xs, kind="stable")
    xs, ys, ss, meas = xs[order], ys[order], ss[order], meas[order]
    filled, err = fill_theta(xs, ys, ss, meas, method=method)
    idx = np.array([int(np.argmin(np.abs(xs - g))) for g in grid])
    return np.where(lit[:, None], filled[idx] * sg, 0.0), np.where(lit[:, None], err[idx] * sg, 0.0)


def fit_variants(falloff: dict, stderr: dict) -> list[dict]:
    """The chosen view model with each fitted parameter moved by one standard error either way (the
    ``view_fit`` term: where the other models are not usable, the one model's own uncertainty)."""
    out = []
    for name, value in falloff.items():
        se = stderr.get(f"{name}_stderr")
        if name == "model" or not isinstance(value, (int, float)) or se is None or not math.isfinite(se) or se <= 0:
            continue
        out += [{**falloff, name: value + se}, {**falloff, name: value - se}]
    return out


def tile_profile(samples, falloff: dict, alternatives: list[dict], theta_grid_deg: np.ndarray, *,
                 near_normal_deg: float = 25.0, falloff_stderr: dict | None = None) -> TileRow:
    """A tile's groups of samples -> its row: the kappa = 0 row on the bin centres ``theta_grid_deg`` and its knots.

    Model terms (name -> (T, C)): ``view_model`` (the other fitted view models), ``view_fit`` (the
    chosen model's parameters one standard error off, ``falloff_stderr``), ``fill`` (other splines
    between the measured angles)."""
    if not samples:
        raise ValueError("samples: expected at least one group")
    groups = sorted(samples, key=lambda s: s.theta_rad)
    th = np.degrees([s.theta_rad for s in groups])
    vals, ses = zip(*(group_value(s, falloff) for s in groups))
    vals, ses = np.array(vals), np.array(ses)
    # groups at one theta (within 0.05 deg) are one knot: their inverse-variance mean
    kt, kv, ks, members = [], [], [], []
    for i, t in enumerate(th):
        if kt and abs(t - kt[-1]) < 0.05:
            members[-1].append(i)
        else:
            kt.append(t)
            members.append([i])
    for m in members:
        w = 1.0 / np.maximum(ses[m], 1e-300) ** 2
        kv.append((w * vals[m]).sum(axis=0) / w.sum(axis=0))
        ks.append(np.sqrt(1.0 / w.sum(axis=0)))
    kt, kv, ks = np.array(kt), np.array(kv), np.array(ks)
    grid = np.asarray(theta_grid_deg, dtype=np.float64)
    eta = float(falloff["eta"]) if falloff.get("model") in ("fresnel", "fresnel-tilt") else None
    filled, err = _fill_row(grid, kt, kv, ks, eta=eta)
    terms = {}
    knot_view = np.zeros_like(kv)            # per knot: the largest change another view model makes
    for name, alts in (("view_model", alternatives), ("view_fit", fit_variants(falloff, falloff_stderr or {}))):
        terms[name] = np.zeros_like(filled)
        for alt in alts:
            av = []
            for m in members:                       # the knots' inverse-variance means, as above
                w = 1.0 / np.maximum(ses[m], 1e-300) ** 2
                av.append((w * np.array([group_value(groups[i], alt)[0] for i in m])).sum(axis=0) / w.sum(axis=0))
            av = np.array(av)
            knot_view = np.maximum(knot_view, np.abs(av - kv))
            terms[name] = np.maximum(terms[name], np.abs(_fill_row(grid, kt, av, ks, eta=eta)[0] - filled))
    half = 0.5 * (grid[1] - grid[0]) if grid.size > 1 else 0.5
    # each knot's bin: the one whose [lo, hi) holds it (a knot on a bin edge belongs to the bin above)
    kbin = np.clip(np.searchsorted(grid - half, kt + 1e-9) - 1, 0, grid.size - 1)
    in_bin = np.zeros((kt.size, grid.size), bool)
    in_bin[np.arange(kt.size), kbin] = True
    measured = (grid >= 90.0) | in_bin.any(axis=0)
    # every grid point off a knot is interpolated, a measured bin's centre too (half a bin from its knot)
    fill_term = np.zeros_like(filled)
    for method in ("pchip", "centripetal"):
        alt = _fill_row(grid, kt, kv, ks, method=method, eta=eta)[0]
        fill_term = np.maximum(fill_term, np.abs(alt - filled))
    min_phi = np.full(grid.size, np.nan)
    for k, m in enumerate(members):
        ph = min(float(np.degrees(groups[i].phi_rad.min())) for i in m)
        min_phi[in_bin[k]] = np.fmin(min_phi[in_bin[k]], ph)
    modelled = measured & (grid < 90.0) & ~(min_phi <= near_normal_deg)
    count = np.zeros(grid.size, np.int64)
    for k, m in enumerate(members):
        count[in_bin[k]] += sum(groups[i].values.shape[0] for i in m)
    raw = np.full_like(filled, np.nan)
    for k, m in enumerate(members):
        raw[in_bin[k]] = np.mean([groups[i].values.mean(axis=0) for i in m], axis=0)
    profile = ThetaProfile(theta_deg=grid, raw=raw, corrected=filled, stderr=err, count=count,
                           measured=measured, min_phi_deg=min_phi, modelled=modelled,
                           model_terms={**terms, "fill": fill_term})
    knots = tuple({"theta_deg": float(kt[k]), "turntable_deg": [groups[i].turntable_deg for i in m],
                   "phi_deg": float(np.mean([np.degrees(groups[i].phi_rad.mean()) for i in m])),
                   "pixels": int(sum(groups[i].values.shape[0] for i in m)),
                   "value": kv[k].tolist(), "stderr": ks[k].tolist(), "view_model_stderr": knot_view[k].tolist()}
                  for k, m in enumerate(members))
    return TileRow(profile=profile, knots=knots, theta_measured_deg=(float(kt.min()), 180.0))


def calibrate_tiles(session, corr, opts, falloff, alternatives: list[dict], theta_grid_deg, progress
                    ) -> tuple[list[TileResult], list[QaWarning]]:
    """Every tile of the session with cross-polarized shots: its samples and its kappa = 0 row; and
    the warnings, in the order found.

    ``falloff``: the chosen view model's ``calibrate.profiles.FalloffFit``; ``alternatives``: the
    other usable models' parameter dicts."""
    out, warnings = [], []
    for tile in session.tiles:
        shots = [s for s in session.tile_shots(tile.id) if s.polarization == "cross"]
        if not shots:
            warnings.append(QaWarning(code="no_cross_shot", sphere=tile.id,
                                      message=f"tile {tile.id}: no cross-polarized light shot; left out"))
            continue
        samples = tuple(tile_samples(session, tile, shots, corr, opts, progress))
        row = tile_profile(samples, falloff.params, alternatives, theta_grid_deg, near_normal_deg=opts.near_normal_deg,
                           falloff_stderr=falloff.stderr)
        found = []
        for smp in samples:                        # edge losses reaching the inner part: too small a tile
            u = uniformity(smp, falloff.params)
            if u is not None and abs(u[0]) > max(UNIFORMITY_LIMIT, 4.0 * u[1]):
                found.append(QaWarning(
                    code="tile_uniformity", sphere=tile.id, value=u[0], limit=UNIFORMITY_LIMIT,
                    message=f"tile {tile.id}: at turntable {smp.turntable_deg:g} deg the inner part's rim "
                            f"reads {100 * u[0]:+.1f}% against its centre (limit {100 * UNIFORMITY_LIMIT:g}%): "
                            "light lost out of the sides reaches it; use a tile several diffusion lengths wider"))
        lo = row.theta_measured_deg[0]
        if lo > 30.0:
            found.append(QaWarning(
                code="tile_theta_low", sphere=tile.id, value=lo, limit=30.0,
                message=f"tile {tile.id}: measured from theta {lo:.1f} deg only; below it the row is filled "
                        "(take the tile nearer the light: acquire plan --tile-angles)"))
        progress(f"tile {tile.id}: {len(row.knots)} angles, theta {lo:.1f}-90 deg measured")
        warnings += found
        out.append(TileResult(id=tile.id, size_mm=tile.size_mm, samples=samples, profile=row.profile,
                              knots=row.knots, theta_measured_deg=row.theta_measured_deg, warnings=tuple(found)))
    return out, warnings


def tile_summary(t: TileResult) -> dict:
    """summary.json's entry for a tile (docs/FORMATS.md section 5, ``tiles[]``)."""
    p = t.profile
    lit = (p.theta_deg < 90.0) & (np.max(p.corrected, axis=1) > 0)
    peak = np.maximum(np.max(p.corrected, axis=0), 1e-300)

    def rel(a):                      # relative to the row's maximum, worst channel, over the lit side
        a = np.asarray(a)[lit] / peak
        return round(float(a.max()), 5) if a.size else 0.0
    return {"id": t.id, "size_mm": t.size_mm, "kappa_per_mm": 0.0,
            "inner_fraction": [INNER_LO, INNER_HI],
            "theta_measured_deg": [round(float(v), 2) for v in t.theta_measured_deg],
            "angles": [{**k, "theta_deg": round(k["theta_deg"], 3), "phi_deg": round(k["phi_deg"], 3),
                        "value": [round(v, 6) for v in k["value"]], "stderr": [round(v, 6) for v in k["stderr"]],
                        "view_model_stderr": [round(v, 6) for v in k["view_model_stderr"]]} for k in t.knots],
            "shots": [f for s in t.samples for f in s.shots],
            "uncertainty_rel_max": {"pixel": rel(p.stderr),
                                    **{name: rel(term) for name, term in (p.model_terms or {}).items()}},
            "warnings": [str(w) for w in t.warnings]}
