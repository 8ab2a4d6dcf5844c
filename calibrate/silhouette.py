"""Sub-pixel silhouette of a sphere and its 3D centre from the known radius (core: pure numbers).

1. Background level and noise from the image border (median, MAD).
2. A rough mask (signal above the noise), its largest connected component, and a RANSAC circle on
   the mask's outline: the silhouette is the longest circular arc; the dim cut-off inside the
   unlit side is not circular about the same centre and has no step.
3. Radial profiles from the rough centre, sampled at 0.05 px (bilinear). On each, the edge is the
   first moment of the radial derivative within +-1.5 px of its steepest point. For an
   area-sampled step this moment is the edge exactly; the limb's Fresnel ramp inside it moves it
   by a small fraction of a pixel. Profiles whose step is below ``min_step_sigma`` noise sigmas
   (the sphere's unlit back) are dropped: the fit uses the visible arc.
4. The silhouette cone: unit rays u_i through the edge points satisfy u_i . c = cos(beta) for the
   sphere's direction c; w = c / cos(beta) is the linear least-squares solution of u_i . w = 1,
   refined by robust non-linear least squares on the angular residuals. Then d = r / sin(beta).
   The image ellipse is also fitted (OpenCV) and reported with its residual.
5. The centre's standard uncertainty: the jackknife over 12 sectors of the outline (what varies along
   it: noise, a hidden arc's rim, a limb unlike the model on part of it) combined with the half-range
   of the centres the limb correction gives under other plausible limb laws (what the whole outline
   shares, which the jackknife cannot see). ``calibrate.qa.check_geometry`` warns when it exceeds 0.3 mm and a cause is seen
   (a hidden arc, a soft edge, a limb unlike the model).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fresnel import fresnel_transmittance
from core.optics import PinholeCamera, conic_to_ellipse, intersect_sphere, sphere_conic
from core.radiance import SphereRadiance
from core.render import render_pixels
from core.stats import MAD_SIGMA


class SilhouetteError(ValueError):
    """The sphere could not be found, or it touches the frame edge. ``reason`` is a short tag."""

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


@dataclass(frozen=True)
class SphereFit:
    """A fitted sphere in one image.

    Attributes
    ----------
    centre_mm : ndarray (3,)
        Sphere centre, camera frame.
    distance_mm : float
    beta_rad : float
        Half-angle the sphere subtends at the camera.
    ellipse_centre_px, ellipse_axes_px, ellipse_angle_deg
        The silhouette ellipse implied by the fitted cone (on the fitting plane), semi-axes.
    rms_px : float
        RMS distance of the edge points from that ellipse.
    edge_points_px : ndarray (N, 2)
        The sub-pixel edge points used (x, y).
    arc_fraction : float
        Fraction of the silhouette's angle covered by usable edge points.
    background : float
        Background level; ``noise`` its robust standard deviation.
    """
    centre_mm: np.ndarray
    distance_mm: float
    beta_rad: float
    ellipse_centre_px: tuple[float, float]
    ellipse_axes_px: tuple[float, float]
    ellipse_angle_deg: float
    rms_px: float
    edge_points_px: np.ndarray
    arc_fraction: float
    background: float
    noise: float
    background_stderr: float = 0.0      # of the background level (the border's median)
    edge_width_px: float = 0.0          # a soft (defocused) edge's width, 4 sigma of its spread; 0: sharp
    centre_stderr_mm: float = 0.0       # the centre's standard uncertainty: jackknife over sectors of the outline
    occluded: bool = False              # part of the outline hidden (a cup): its rim left out, or lit edges missing
    limb_stderr_mm: float = 0.0         # the limb model's part of centre_stderr_mm (its alternatives' half-range)
    # the centre's stated standard uncertainty, split along the line of sight (depth: the distance, set by
    # the outline's apparent size) and across it (lateral): the jackknife's and the alternatives' parts
    # on each axis, and on depth the limb's own edge term (LIMB_EDGE_PX carried to depth). What
    # summary.json states; ``centre_stderr_mm`` above (outline and alternatives only) is the evidence
    # calibrate.qa.check_geometry warns on
    depth_stderr_mm: float = 0.0
    lateral_stderr_mm: float = 0.0
    limb_depth_stderr_mm: float = 0.0   # depth's part the whole outline and every light share (alternatives, edge term)
    limb_lateral_stderr_mm: float = 0.0  # lateral's part the same share (alternatives, edge term)

    @property
    def stated_stderr_mm(self) -> float:
        """The centre's whole standard uncertainty (3D: depth and lateral together)."""
        return float(np.hypot(self.depth_stderr_mm, self.lateral_stderr_mm))


def _border_stats(img: np.ndarray) -> tuple[float, float]:
    h, w = img.shape
    b = max(2, min(h, w) // 20)
    border = np.concatenate([img[:b].ravel(), img[-b:].ravel(), img[:, :b].ravel(), img[:, -b:].ravel()])
    border = border[np.isfinite(border)]
    if border.size > 500_000:                          # a large window's border: a subsample will do
        border = border[::-(-border.size // 250_000)]
    med = float(np.median(border))
    mad = float(np.median(np.abs(border - med))) * MAD_SIGMA
    return med, max(mad, 1e-6 * max(abs(med), 1.0), 1e-12)


def _kasa_circle(pts: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.column_stack([2 * pts[:, 0], 2 * pts[:, 1], np.ones(len(pts))])
    b = (pts ** 2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:2]
    r2 = sol[2] + c @ c
    return c, float(np.sqrt(max(r2, 0.0)))


def _ransac_circle(pts: np.ndarray, rng: np.random.Generator, *, tol_px: float = 1.0, iters: int = 300):
    """The circle through 3 of ``pts`` with the most points within ``tol_px``, refined on those (Kasa).

    The ``iters`` candidate triples are drawn and scored at once (in blocks), not one by one.
    """
    n = len(pts)
    if n < 3:
        raise SilhouetteError("not-found", "no circular outline found")
    p = pts[rng.integers(0, n, (iters, 3))]                        # (iters, 3, 2)
    x, y = p[..., 0], p[..., 1]
    d = 2 * (x[:, 0] * (y[:, 1] - y[:, 2]) + x[:, 1] * (y[:, 2] - y[:, 0]) + x[:, 2] * (y[:, 0] - y[:, 1]))
    ok = np.abs(d) >= 1e-9                                         # collinear or repeated points: no circle
    if not ok.any():
        raise SilhouetteError("not-found", "no circular outline found")
    x, y, d = x[ok], y[ok], d[ok]
    s2 = x * x + y * y
    ux = (s2[:, 0] * (y[:, 1] - y[:, 2]) + s2[:, 1] * (y[:, 2] - y[:, 0]) + s2[:, 2] * (y[:, 0] - y[:, 1])) / d
    uy = (s2[:, 0] * (x[:, 2] - x[:, 1]) + s2[:, 1] * (x[:, 0] - x[:, 2]) + s2[:, 2] * (x[:, 1] - x[:, 0])) / d
    r = np.hypot(x[:, 0] - ux, y[:, 0] - uy)
    counts = np.empty(ux.size, dtype=np.int64)
    block = max(1, 4_000_000 // max(n, 1))                         # at most ~4 M distances at a time
    for i in range(0, ux.size, block):
        dist = np.hypot(pts[None, :, 0] - ux[i:i + block, None], pts[None, :, 1] - uy[i:i + block, None])
        counts[i:i + block] = np.count_nonzero(np.abs(dist - r[i:i + block, None]) < tol_px, axis=1)
    k = int(np.argmax(counts))                                     # the first of the best, as before

    def outside(i0, i1):       # points more than 2 tol_px outside each candidate circle
        dist = np.hypot(pts[None, :, 0] - ux[i0:i1, None], pts[None, :, 1] - uy[i0:i1, None])
        return np.count_nonzero(dist - r[i0:i1, None] > 2 * tol_px, axis=1)

    if outside(k, k + 1)[0] > OUTSIDE_SHARE * n:
        # the blob is not inside its best circle: the inner side of a crescent (a sphere lit from behind:
        # on Monte Carlo skin1 the 45 mm sphere lit from 150 deg, its rough outline 22 % too large). Take
        # the circle with the most inliers less points outside it, among those with at least half the
        # inliers of the best: the outline holds the crescent, its inner side does not
        out = np.concatenate([outside(i, i + block) for i in range(0, ux.size, block)])
        score = np.where(counts >= 0.5 * counts[k], counts - out, np.iinfo(np.int64).min)
        k = int(np.argmax(score))
    inl = np.abs(np.hypot(pts[:, 0] - ux[k], pts[:, 1] - uy[k]) - r[k]) < tol_px
    return _kasa_circle(pts[inl])


#: the share of the blob's outline points that may lie outside the rough circle (more than 2 px of its
#: tolerance) before it is taken as a crescent's inner side, not the sphere's outline
OUTSIDE_SHARE = 0.25


def _rough_circle(img, bg, noise, rng, *, max_px: int = 1_500_000):
    """Centre (x, y), radius and accuracy (px) of the brightest blob's circular outline.

    Images of more than ``max_px`` pixels are searched on every s-th row and column (s chosen so
    at most ``max_px`` remain); the outline is then good to about s px, and ``accuracy`` is s.
    Nothing found that way (a sphere of a few px once subsampled): the search is repeated in full.
    """
    import cv2

    s = max(1, int(np.ceil(np.sqrt(img.size / max_px))))
    sub = img[::s, ::s]
    ok = np.isfinite(sub)
    # NaN marks clipped photosites: they are the brightest part of the sphere, not background
    brightest = float(sub[ok].max()) if ok.any() else bg
    finite = np.where(ok, sub, np.float32(brightest))
    step = max(1, int(np.sqrt(finite.size / 250_000)))     # the 99.9th percentile of a subsample will do
    peak = float(np.percentile(finite[::step, ::step], 99.9))
    thr = bg + max(8.0 * noise, 0.02 * (peak - bg))
    mask = (finite > thr).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) if n > 1 else 0
    if s > 1 and (n <= 1 or stats[k, cv2.CC_STAT_AREA] < 30):
        return _rough_circle(img, bg, noise, rng, max_px=img.size)
    if n <= 1:
        raise SilhouetteError("not-found", "no sphere found: nothing in the image rises above the background")
    if stats[k, cv2.CC_STAT_AREA] < 30:
        raise SilhouetteError("not-found", f"no sphere found: the brightest blob has only {stats[k, cv2.CC_STAT_AREA]} px")
    comp = (labels == k).astype(np.uint8)
    contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=len)[:, 0, :].astype(np.float64) * s
    c, r = _ransac_circle(pts, rng, tol_px=float(s))
    return c, r, s


def _bright_where_invalid(img: np.ndarray) -> np.ndarray:
    """``img`` with NaN (or Inf) photosites, which mark clipped, bright pixels, set to its brightest finite value."""
    ok = np.isfinite(img)
    if ok.all():
        return img
    top = float(img[ok].max()) if ok.any() else 0.0
    return np.where(ok, img, np.float32(top))


def _n_angles(radius: float) -> int:
    """Radial profiles about an outline of ``radius`` px: about one per pixel of its length, 180..2000."""
    return int(max(180, min(2000, 2 * np.pi * radius)))


def _profile_points(centre, radius, *, half_window=6.0, step=0.05, angles=None):
    """(psi, rho, xs, ys) of the radial profiles: angles psi (all ``_n_angles(radius)`` of them, or
    those of the indices ``angles``), radii rho, and the sample points (len(psi), len(rho))."""
    n = _n_angles(radius)
    psi = np.arange(n) * (2 * np.pi / n)
    if angles is not None:
        psi = psi[angles]
    rho = np.arange(radius - half_window, radius + half_window + step / 2, step)
    xs = centre[0] + np.cos(psi)[:, None] * rho[None, :]
    ys = centre[1] + np.sin(psi)[:, None] * rho[None, :]
    return psi, rho, xs, ys


#: an edge whose line spread (the gradient's standard deviation across it, px) is below this is sharp:
#: the fixed +-1.5 px moment window; above it, the window follows the edge's width
SOFT_SIGMA_PX = 1.0

#: ``_edge_sigma`` of a focused, area-sampled edge (0.57-0.74 px measured on simulated frames of
#: 640 px to 24 MP); a defocus disc adds its radius to the reach that estimate halves
SHARP_SIGMA_PX = 0.65

#: the widest edge (4 sigma of its line spread, px: a defocus disc's diameter) the search handles
MAX_EDGE_WIDTH_PX = 36.0


def _edge_window_px(soft_px: float) -> float:
    """Half-width (px) of the window of the gradient's first moment for an edge of line spread ``soft_px``."""
    return 1.5 if soft_px <= SOFT_SIGMA_PX else 2.5 * soft_px + 0.5


def _defocus_profiles(prof: np.ndarray, rho: np.ndarray, diameter_px: float, step: float) -> np.ndarray:
    """Radial profiles ``prof`` (n, len(rho)) of a round image as a defocus disc of ``diameter_px``
    blurs it, in 1-D: each tap x of the disc's line spread (weight its chord 2 sqrt(R^2 - x^2)) reads
    the profile at rho + x + (R^2 - x^2) / (6 rho), the chord's mean reach outwards across the
    curved outline (a point a lateral y off the radius lies y^2 / (2 rho) further out). Without that
    term a 15 mm sphere at 640 px with 6 px of defocus came out 2 mm off in depth (its outline
    0.27 px small); the profiles' ends are extended flat.
    """
    r = 0.5 * diameter_px
    if r < step:
        return prof
    x = np.arange(-r, r, 0.25) + 0.125                 # taps 0.25 px apart: the blur is smooth
    w = np.sqrt(np.maximum(r * r - x * x, 0.0))
    w /= w.sum()
    out = np.zeros_like(prof)
    n = rho.size
    for xj, wj in zip(x, w):
        f = np.arange(n) + (xj + (r * r - xj * xj) / (6.0 * rho)) / step
        f = np.clip(f, 0.0, n - 1.000001)
        i = f.astype(np.int64)
        a = f - i
        out += wj * (prof[:, i] * (1 - a) + prof[:, i + 1] * a)
    return out


def _radial_edges(img, centre, radius, bg, noise, *, min_step_sigma, half_window=6.0, step=0.05,
                  keep=None, angles=None, invalid=None, soft_px=0.0, defocus_px=0.0):
    """Edge points along radial profiles; ``keep`` (per angle, bool) forces which angles are used;
    ``angles`` (indices) restricts the profiles to those angles (``keep`` then has their length).
    ``img`` must be finite (see ``_bright_where_invalid``); ``invalid`` (same shape, bool) marks the
    pixels that were not (clipped): a profile that reads one within 3 px of its edge is left out,
    whatever ``keep`` says (a clipped step's half level sits outside the true edge: on a clean 640 px
    session whose 1 s shot clipped the lit side, the fitted centres moved 0.6 px towards the light).

    ``soft_px``: the edge's line spread (px, ``_edge_sigma``). A sharp edge's point is the first
    moment of the gradient within +-1.5 px of its steepest point; a soft one's within
    +-(2.5 soft_px + 0.5) px, about the steepest point of the gradient smoothed over soft_px, then
    about the moment itself (twice): for a symmetric blur of a step the moment is the edge, however
    wide. The step's two levels are read just outside that window. ``defocus_px``: the profiles
    are blurred first as a defocus disc of that diameter would blur the image (the limb model's
    blur, ``_defocus_profiles``).

    Returns (points (N, 2), fraction of angles used, the per-angle mask).
    """
    from scipy.ndimage import map_coordinates, uniform_filter1d

    psi, rho, xs, ys = _profile_points(centre, radius, half_window=half_window, step=step, angles=angles)
    prof = map_coordinates(img, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    prof = prof.astype(np.float64)                     # the profiles are small: do their arithmetic in float64
    if defocus_px > 0:
        prof = _defocus_profiles(prof, rho, defocus_px, step)
    # each profile's polarity: a sphere brighter than what is behind it (a black background: every
    # profile) or darker (its dark side before a grey one, a step of the other sign but as sharp)
    n_end = max(rho.size // 5, 1)
    sign = np.where(prof[:, :n_end].mean(axis=1) >= prof[:, -n_end:].mean(axis=1), 1.0, -1.0)
    grad = -np.gradient(prof, step, axis=1) * sign[:, None]     # positive where the step falls outwards
    win_px = _edge_window_px(soft_px)
    win = int(round(win_px / step))
    soft = soft_px > SOFT_SIGMA_PX
    idx = np.arange(rho.size)[None, :]
    pos = np.maximum(grad, 0.0)

    def moment(k):
        g = np.where(np.abs(idx - k[:, None]) <= win, pos, 0.0)
        return (g * rho[None, :]).sum(axis=1) / np.maximum(g.sum(axis=1), 1e-300)

    if soft:
        k = np.argmax(uniform_filter1d(grad, size=max(int(round(soft_px / step)), 1) | 1, axis=1), axis=1)
        for _ in range(2):
            edge_rho = moment(k)
            k = np.clip(np.rint((edge_rho - rho[0]) / step).astype(np.int64), 0, rho.size - 1)
        edge_rho = moment(k)
    else:
        k = np.argmax(grad, axis=1)
        edge_rho = moment(k)

    def at(offset):            # each profile linearly interpolated at its own edge + offset
        f = np.clip((edge_rho + offset - rho[0]) / step, 0.0, rho.size - 1.000001)
        i = f.astype(np.int64)
        w = f - i
        rows = np.arange(prof.shape[0])
        return prof[rows, i] * (1 - w) + prof[rows, i + 1] * w
    inside = at(-(win_px + 0.5))
    outside = at(win_px + 1.0)
    height = (inside - outside) * sign
    ok = (height > min_step_sigma * noise) & (np.abs(outside - bg) < 0.2 * np.maximum(height, 1e-300) + 6 * noise)
    ok &= (k > win) & (k < rho.size - 1 - win)
    if keep is not None:
        ok = keep & (k > win) & (k < rho.size - 1 - win)
    if invalid is not None and invalid.any():
        bad = map_coordinates(invalid.astype(np.float32), [ys.ravel(), xs.ravel()], order=1,
                              mode="nearest").reshape(xs.shape) > 0
        ok &= ~np.any(bad & (np.abs(rho[None, :] - edge_rho[:, None]) < win_px + 1.5), axis=1)
    pts = np.column_stack([centre[0] + np.cos(psi) * edge_rho, centre[1] + np.sin(psi) * edge_rho])
    return pts[ok], float(ok.mean()), ok


def _profile_spread(prof: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per radial profile (rows of ``prof``, at ``step``): half the distance from the steepest fall
    (the profiles smoothed over 0.5 px) outwards to where the gradient falls to 20 % of its peak.
    Returns (spread px, index of the steepest point, the smoothed profiles)."""
    from scipy.ndimage import uniform_filter1d

    prof = uniform_filter1d(prof, size=int(round(0.5 / step)) | 1, axis=1)
    grad = -np.gradient(prof, step, axis=1)
    k = np.argmax(grad, axis=1)
    idx = np.arange(prof.shape[1])[None, :]
    gmax = grad[np.arange(len(k)), k]
    below = (grad < 0.2 * gmax[:, None]) & (idx > k[:, None])
    j = np.where(below.any(axis=1), np.argmax(below, axis=1), prof.shape[1] - 1)
    rows = np.arange(len(k))
    g0, g1 = grad[rows, np.maximum(j - 1, 0)], grad[rows, j]
    frac = np.clip((g0 - 0.2 * gmax) / np.maximum(g0 - g1, 1e-300), 0.0, 1.0)
    return 0.5 * (j - 1 - k + frac) * step, k, prof     # a disc of radius R: 20 % at 0.98 R, sigma R / 2


def _edge_sigma(img, centre, radius, bg, noise, *, min_step_sigma, reach_px, step=0.05):
    """The edge's line spread (px): the median, over profiles with a clear step, of half the distance
    from the steepest point outwards to where the gradient falls to 20 % of its peak (the outer side
    only: inwards, the limb's own brightness ramp widens the gradient on a large sphere). D / 4 for
    a defocus disc of diameter D (its line spread's standard deviation), below 0.5 px for a
    focused edge. ``reach_px``: how far from ``radius`` the edge may be (the rough outline's accuracy).

    Returns (sigma px or 0.0 when no profile has a clear step, the step in noise sigmas that 15 % of
    the profiles reach).
    """
    from scipy.ndimage import map_coordinates

    hw = MAX_EDGE_WIDTH_PX / 2 + reach_px + 4.0
    n = _n_angles(radius)
    angles = np.arange(0, n, max(1, n // 180))
    _, rho, xs, ys = _profile_points(centre, radius, half_window=hw, step=step, angles=angles)
    prof = map_coordinates(img, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    prof = prof.astype(np.float64)
    sd, k, prof = _profile_spread(prof, step)
    span = int(round((MAX_EDGE_WIDTH_PX / 2 + 2.0) / step))
    ins = np.array([prof[i, max(kk - span, 0)] for i, kk in enumerate(k)])
    out = np.array([prof[i, min(kk + span, rho.size - 1)] for i, kk in enumerate(k)])
    height = (ins - out) / max(noise, 1e-300)
    clear = (height > min_step_sigma) & (np.abs(out - bg) < 0.2 * (ins - out) + 6 * noise)
    best = float(np.percentile(height, 85)) if height.size else 0.0     # the fit needs 15 % of the outline
    if clear.sum() < 5:
        return 0.0, best
    return float(np.median(sd[clear])), best


def _fit_cone(camera: PinholeCamera, pts: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    from scipy.optimize import least_squares

    u = camera.rays(pts[:, 0], pts[:, 1])
    w, *_ = np.linalg.lstsq(u, np.ones(len(u)), rcond=None)
    c0 = w / np.linalg.norm(w)
    b0 = float(np.arccos(np.clip(1.0 / np.linalg.norm(w), -1.0, 1.0)))

    def unpack(p):
        c = np.array([p[0], p[1], 1.0])
        return c / np.linalg.norm(c), p[2]

    def resid(p):
        c, beta = unpack(p)
        return (np.arctan2(np.linalg.norm(np.cross(u, c), axis=1), u @ c) - beta) * camera.focal_px

    p0 = np.array([c0[0] / c0[2], c0[1] / c0[2], b0])
    sol = least_squares(resid, p0, loss="soft_l1", f_scale=0.3, x_scale=[1e-3, 1e-3, 1e-3])
    c, beta = unpack(sol.x)
    return c, float(beta), resid(sol.x)


#: radial profiles the limb-bias model is measured on, at most (a sphere with fewer lit profiles uses all)
LIMB_PROFILES = 800


#: how much a focused edge's spread (``_profile_spread``) on the demosaicked green plane exceeds the
#: limb model's, rendered straight on the pixel grid (0.09-0.19 px measured on 5 simulated spheres,
#: 640 px and 24 MP)
DEMOSAIC_SPREAD_PX = 0.13


def _model_diameter(img, xs, ys, rho, soft_px: float, step: float = 0.05) -> float:
    """The defocus diameter whose blur gives the limb model's profiles the data's spread ``soft_px``
    (less ``DEMOSAIC_SPREAD_PX``): the limb's own ramp hides part of a blur's reach on a small
    sphere, so the spread is matched on the model rather than converted by a constant."""
    from scipy.ndimage import map_coordinates

    every = max(1, xs.shape[0] // 100)                 # a median over 100 profiles will do
    xs, ys = xs[::every], ys[::every]
    prof = map_coordinates(img, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    prof = prof.astype(np.float64)
    target = soft_px - DEMOSAIC_SPREAD_PX

    def spread(d):
        return float(np.median(_profile_spread(_defocus_profiles(prof, rho, d, step), step)[0]))

    lo, hi = 0.0, 4.0 * soft_px + 4.0
    if spread(lo) >= target:
        return 0.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spread(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def _limb_bias(camera: PinholeCamera, centre_mm: np.ndarray, radius_mm: float, eta: float, light_dir,
               centre_px, radius_px, keep, soft_px: float = 0.0, half_window: float = 6.0,
               background_ratio: float = 0.0, lit_power: float = 1.0, glow: float = 0.03,
               diameter_px: list | None = None, profile=None, edge_pts=None):
    """The edge estimator's own bias on a noiseless model of this sphere's limb.

    A dielectric sphere darkens towards its limb (Fresnel transmittance falls to 0 at grazing exit),
    and its brightness varies across the edge with theta, so the steepest-step moment sits a
    fraction of a pixel off the true outline. Rendering the fitted sphere with that limb law, a
    lit profile (``profile``: the sphere's own, ``image_profile``; without one the smooth
    max(cos theta, 0) + 0.03, lit side and glow), the session's light and an area-sampled edge,
    and running the same estimator on it at the same angles, measures the shift, which is then removed
    (a forward-model correction). A soft edge (``soft_px``, its line spread) is modelled as a defocus
    disc of diameter 4 (soft_px - SHARP_SIGMA_PX) (the focused edge's own reach taken out) blurring the model's profiles (``_defocus_profiles``). A background
    that is not black (``background_ratio``: its level over the sphere's just inside the edge) is
    put behind the model too (a grey level 1.5 % of the peak moved the centres 0.5-1.1 mm at 640 px:
    the dim limb then sits below the background, and the step's moment moves outwards).
    ``lit_power``, ``glow``: without ``profile``, the lit profile max(cos theta, 0)^lit_power + glow
    (the default 1, 0.03;
    ``LIMB_ALTERNATIVES`` are the others the geometry's uncertainty is judged on). ``edge_pts``: the
    image's edge points (one per kept profile) and which of them ``background_ratio`` was read at (bool,
    the sphere's bright side), needed with a ``background_ratio``: the model's level
    is read at the same points (a band median instead read 9 % lower on a 25 mm sphere at 640 px, and
    the modelled background with it). ``diameter_px``: an
    empty list receives the defocus diameter matched on this model; a list holding one is used as it.
    Returns (delta_direction (3,), delta_beta_rad).
    """
    t = np.linspace(0.0, np.pi, 181)
    shape = (np.maximum(np.cos(t), 0.0) ** lit_power + glow)[:, None] * np.ones(3)
    if profile is not None:
        t, shape = profile[0], profile[1][:, None] * np.ones(3)
    model = SphereRadiance(t, shape, eta, "fresnel")
    # the bias varies smoothly along the outline: up to 800 of the fit's profiles, evenly spread,
    # measure it (against all of them, up to 2000: 400 moved the fitted centres by up to 0.011 px,
    # which showed between a window and the whole frame; 800 by under 0.003 px at 1280 px), and
    # only the pixels those profiles read (bilinearly: the four about each sample) are shaded
    used = np.nonzero(keep)[0]
    sub = used[np.unique(np.linspace(0, len(used) - 1, min(len(used), LIMB_PROFILES)).round().astype(int))]
    diameter = 0.0
    hw0 = half_window
    soft = soft_px > SOFT_SIGMA_PX
    if soft:
        diameter = 4.0 * max(soft_px - SHARP_SIGMA_PX, 0.0)
        half_window = max(half_window + 0.5 * diameter, MAX_EDGE_WIDTH_PX / 2 + 6.0)
    _, rho, xs, ys = _profile_points(centre_px, radius_px, angles=sub, half_window=half_window)
    h, w = camera.height_px, camera.width_px
    x0, y0 = np.floor(xs).astype(np.int64).ravel(), np.floor(ys).astype(np.int64).ravel()
    px = np.concatenate([x0, x0 + 1, x0, x0 + 1]).clip(0, w - 1)
    py = np.concatenate([y0, y0, y0 + 1, y0 + 1]).clip(0, h - 1)
    flat = np.unique(py * w + px)
    img = np.zeros((h, w), dtype=np.float32)             # allocated lazily: only the profiles' pixels are set
    img.flat[flat] = render_pixels(camera, flat % w, flat // w, centre_mm=centre_mm, radius_mm=radius_mm,
                                   light_dir=light_dir, model=model, supersample=4)
    if background_ratio:
        fx, fy = (flat % w).astype(np.float64), (flat // w).astype(np.float64)
        axis = centre_mm / np.linalg.norm(centre_mm)
        ang = np.arccos(np.clip(camera.rays(fx, fy) @ axis, -1.0, 1.0))
        beta0 = float(np.arcsin(radius_mm / np.linalg.norm(centre_mm)))
        cov = np.clip(0.5 + (beta0 - ang) * camera.focal_px, 0.0, 1.0)
        # where the image's level was read: just inside the sub profiles' edges where the sphere is the brighter
        at = np.searchsorted(used, sub)
        p_at, b_at = edge_pts[0][at], edge_pts[1][at]
        level = float(np.median(_inner_levels(img, centre_px, p_at[b_at] if b_at.any() else p_at, hw0)))
        img.flat[flat] += np.float32(background_ratio * level) * (1.0 - cov).astype(np.float32)
    if soft:
        if diameter_px:             # the blur matched on the default model: the alternatives reuse it
            diameter = diameter_px[0]
        else:
            diameter = _model_diameter(img, xs, ys, rho, soft_px)
            if diameter_px is not None:
                diameter_px.append(diameter)
    pts, _, _ = _radial_edges(img, centre_px, radius_px, 0.0, 1e-6, min_step_sigma=0.0, keep=keep[sub],
                              angles=sub, soft_px=soft_px, defocus_px=diameter, half_window=half_window)
    beta = float(np.arcsin(radius_mm / np.linalg.norm(centre_mm)))
    c_dir, b_fit, _ = _fit_cone(camera, pts)
    return c_dir - centre_mm / np.linalg.norm(centre_mm), b_fit - beta


def fit_sphere_silhouette(image: np.ndarray, camera: PinholeCamera, radius_mm: float, *,
                          min_step_sigma: float = 12.0, edge_margin_px: float = 2.0,
                          limb_eta: float | None = 1.44, light_direction=(-1.0, 0.0, 0.0),
                          rng: np.random.Generator | None = None, origin_px=(0, 0),
                          frame_shape: tuple[int, int] | None = None, limb_uncertainty: bool = True) -> SphereFit:
    """Fit a sphere of known radius to its silhouette in ``image``.

    Parameters
    ----------
    image : ndarray (rows, cols)
        Linear brightness (black subtracted); NaN marks unusable pixels. The whole frame, or a
        window of it (``origin_px``, ``frame_shape``).
    camera : PinholeCamera
        Intrinsics of the whole frame's plane.
    radius_mm : float
    min_step_sigma : float
        Smallest edge step, in background noise sigmas, for an edge point to count.
    limb_eta : float or None
        Refractive index of the limb model used to remove the edge estimator's bias (see
        ``_limb_bias``); None fits the raw edge points.
    limb_uncertainty : bool
        Also correct with each of ``PROFILE_ALTERNATIVES`` (4 more limb models; ``LIMB_ALTERNATIVES``
        where the image gives no profile): their half-range is the limb model's part of
        ``centre_stderr_mm``. False: the jackknife part alone (faster).
    edge_margin_px : float
        A silhouette closer than this to the frame edge is rejected.
    origin_px : (x0, y0)
        Frame coordinates of the image's top-left pixel when it is a window of the frame.
    frame_shape : (rows, cols) or None
        The whole frame's size; None: ``image`` is the whole frame.

    Returns the fit in whole-frame coordinates. After the rough outline is found, the work is
    done on a window about it, so time and memory follow the sphere, not the frame.

    Raises
    ------
    SilhouetteError
        ``not-found`` when no sphere outline is found, ``frame-edge`` when it touches the frame,
        ``too-few-edges`` when the visible arc is too short to fit, ``window-edge`` when ``image``
        is a window of the frame and the outline comes too near one of its inner sides (pass a
        larger window).
    """
    if image.ndim != 2:
        raise ValueError(f"image: expected (rows, cols), got shape {image.shape}")
    if not radius_mm > 0:
        raise ValueError(f"radius_mm: expected > 0, got {radius_mm}")
    rng = rng or np.random.default_rng(0)
    img = np.asarray(image, dtype=np.float32)          # float32: a 24 MP frame is 96 MB, not 192
    fh, fw = frame_shape if frame_shape is not None else img.shape
    ox, oy = int(origin_px[0]), int(origin_px[1])
    bg, noise = _border_stats(img)
    b = max(2, min(img.shape) // 20)
    bg_se = 1.2533 * noise / np.sqrt(2 * b * (img.shape[0] + img.shape[1]))     # a median's standard error
    centre, radius, rough_px = _rough_circle(img, bg, noise, rng)
    # from here on, a window about the rough outline: the radial profiles reach 6 px (and the
    # refined centre a few px) beyond it
    h0, w0 = img.shape
    pad = 0.1 * radius + 16.0 + 2 * rough_px
    wx0, wy0 = int(max(centre[0] - radius - pad, 0)), int(max(centre[1] - radius - pad, 0))
    wx1, wy1 = int(min(centre[0] + radius + pad + 1, w0)), int(min(centre[1] + radius + pad + 1, h0))
    inner = (ox > 0, oy > 0, ox + w0 < fw, oy + h0 < fh)    # sides of the image that are not the frame's
    img = img[wy0:wy1, wx0:wx1]
    invalid = ~np.isfinite(img)
    img = _bright_where_invalid(img)
    centre = centre - (wx0, wy0)
    ox, oy = ox + wx0, oy + wy0
    h, w = img.shape
    cam = camera.cropped(ox, oy, w, h)
    # three passes, each centred on the last one's circle: with two, the fit still moved 0.013 mm
    # with the rough start (a window's border statistics, RANSAC's draw); with three, 0.001-0.004 mm
    # how soft the edge is (defocus): the windows of the edge search follow it
    soft_px, best_step = _edge_sigma(img, centre, radius, bg, noise, min_step_sigma=min_step_sigma,
                                     reach_px=2.0 * rough_px + 2.0)
    if 4.0 * soft_px > MAX_EDGE_WIDTH_PX:
        raise SilhouetteError("soft-edges", f"the outline's edge is {4 * soft_px:.0f} px wide (limit "
                              f"{MAX_EDGE_WIDTH_PX:g} px): focus the lens on the sphere's outline or stop down")
    base_hw = max(6.0, _edge_window_px(soft_px) + 4.5)
    for it in range(3):
        prev_centre, prev_radius = centre, radius
        # the first pass searches wider about a subsampled rough outline, on every 4th profile
        # (it only refines the outline the second pass is centred on)
        wide = it == 0 and rough_px > 1
        hw = base_hw + (2.0 * (rough_px - 1) if wide else 0.0)
        angles = np.arange(0, _n_angles(radius), 4) if wide else None
        pts, frac, keep = _radial_edges(img, centre, radius, bg, noise, min_step_sigma=min_step_sigma,
                                        half_window=hw, angles=angles, invalid=invalid, soft_px=soft_px)
        if len(pts) < 12 or frac < 0.15:
            raise SilhouetteError("too-few-edges", f"only {len(pts)} usable edge points "
                                  f"({100 * frac:.0f}% of the outline): "
                                  + _why_few_edges(radius, best_step, min_step_sigma, soft_px, invalid))
        centre, radius = _kasa_circle(pts)
    c_dir, beta, res = _fit_cone(cam, pts)
    inl = np.abs(res) < max(4.0 * MAD_SIGMA * np.median(np.abs(res)), 0.05)
    pts = pts[inl]
    keep = keep.copy()
    keep[np.nonzero(keep)[0][~inl]] = False
    c_dir, beta, res = _fit_cone(cam, pts)
    # the outline's normal at each edge point (perpendicular to its ray, away from the centre): lit or not
    u = cam.rays(pts[:, 0], pts[:, 1])
    c_mm = c_dir * radius_mm / np.sin(beta)
    nrm = u * (u @ c_mm)[:, None] - c_mm
    lit = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)) @ np.asarray(light_direction, dtype=np.float64) > 0.17
    hidden = _hidden_arc_ends(np.nonzero(keep)[0], res, len(keep), lit)
    if hidden.any():                # something in front of the outline (a support, a cup): its rim is not the edge
        pts = pts[~hidden]
        keep[np.nonzero(keep)[0][hidden]] = False
        c_dir, beta, res = _fit_cone(cam, pts)
    found = keep.copy()             # the outline's edges before those too near a grey background's level go
    levels = _background_levels(img, prev_centre, pts, bg, bg_se, base_hw)
    if levels is not None:          # a limb that fades into a grey background: no edge to measure there
        dim = (levels < BACKGROUND_CONTRAST_MIN * bg) & (levels > bg / BACKGROUND_CONTRAST_MIN)
        if dim.any() and (~dim).sum() >= 12:
            pts, levels = pts[~dim], levels[~dim]
            keep[np.nonzero(keep)[0][dim]] = False
            c_dir, beta, res = _fit_cone(cam, pts)
    centre_se, jk_depth, jk_lat = _jackknife_split(cam, pts, radius_mm, c_dir * radius_mm / np.sin(beta))
    # a hidden arc: its rim found, or a run of the lit outline without a usable edge (a dark cup whose rim
    # meets the outline at a slant shows no rim inside it)
    # (the points dropped against a grey background are not a gap: they had an edge)
    occluded = bool(hidden.any()) or _lit_gap_fraction(cam, prev_centre, prev_radius, found, c_dir * radius_mm /
                                                       np.sin(beta), light_direction) > LIT_GAP_FRACTION
    limb_se = 0.0
    limb_split = (0.0, 0.0)
    if limb_eta is not None:
        ratio, bright = _background_ratio(levels, bg, len(pts))
        fitted_mm = c_dir * radius_mm / np.sin(beta)     # the outline's centre before the limb's correction
        blur: list = []

        def corrected(eta=None, **shape):
            d_dir, d_beta = _limb_bias(cam, fitted_mm, radius_mm, eta or limb_eta,
                                       np.asarray(light_direction, dtype=np.float64), prev_centre, prev_radius, keep,
                                       soft_px=soft_px, half_window=base_hw, background_ratio=ratio,
                                       diameter_px=blur, edge_pts=(pts, bright), **shape)
            cd = (c_dir - d_dir) / np.linalg.norm(c_dir - d_dir)
            return cd, beta - d_beta

        soft_for_profile = soft_px if soft_px > SOFT_SIGMA_PX else 0.0
        prof = image_profile(img, cam, fitted_mm, radius_mm, light_direction, limb_eta, invalid,
                             soft_for_profile) if LIMB_PROFILE == "image" else None
        best = corrected(profile=prof)
        alts = []
        if limb_uncertainty and prof is None:
            alts = [corrected(lit_power=p, glow=g) for p, g in LIMB_ALTERNATIVES]
        elif limb_uncertainty:          # the image's profile steeper or flatter, the limb's exit law at other eta
            top = max(float(prof[1].max()), 1e-300)
            for p, e in PROFILE_ALTERNATIVES:    # another exit law: the image's profile read through it too
                pe = prof if e is None else image_profile(img, cam, fitted_mm, radius_mm, light_direction, e,
                                                          invalid, soft_for_profile) or prof
                alts.append(corrected(eta=e, profile=(pe[0], top * (pe[1] / top) ** p)))
        c_dir, beta = best
        if alts:
            cs = np.array([c * radius_mm / np.sin(b) for c, b in alts + [(c_dir, beta)]])
            limb_se = float(np.linalg.norm(0.5 * (cs.max(axis=0) - cs.min(axis=0))))
            limb_split = _half_range_split(cs, c_dir)
    distance = radius_mm / np.sin(beta)
    centre_mm = c_dir * distance
    # the limb's own edge term: the outline's radius (depth) and, where the limb differs between the lit
    # and the unlit side, its centre across the line of sight (LIMB_EDGE_PX at the sphere's distance)
    edge = limb_edge_px(soft_px) if limb_eta is not None else 0.0
    limb_depth = float(np.hypot(limb_split[0], edge * depth_per_px(cam, radius_mm, beta)))
    limb_lateral = float(np.hypot(limb_split[1], edge * distance / cam.focal_px))
    (ex, ey), axes, ang = conic_to_ellipse(sphere_conic(camera, centre_mm, radius_mm))
    a = axes[0]
    if ex - a < edge_margin_px or ey - a < edge_margin_px or ex + a > fw - 1 - edge_margin_px \
            or ey + a > fh - 1 - edge_margin_px:
        raise SilhouetteError("frame-edge", f"the silhouette (centre {ex:.1f}, {ey:.1f} px, radius {a:.1f} px) "
                              f"touches the frame edge")
    # the window handed in must hold the radial profiles (+-6 px, and 2.5 px beyond the edge): the
    # outline's extent from the conic and, where lens distortion bends it, from the edge points too
    ext = np.array([ex - a, ey - a, ex + a, ey + a])
    full_pts = pts + (ox, oy)
    if len(full_pts):
        ext = np.concatenate([np.minimum(ext[:2], full_pts.min(axis=0)), np.maximum(ext[2:], full_pts.max(axis=0))])
    x0, y0 = int(origin_px[0]), int(origin_px[1])
    if (inner[0] and ext[0] - 10 < x0) or (inner[1] and ext[1] - 10 < y0) or (inner[2] and ext[2] + 10 > x0 + w0 - 1) \
            or (inner[3] and ext[3] + 10 > y0 + h0 - 1):
        raise SilhouetteError("window-edge", f"the silhouette (centre {ex:.1f}, {ey:.1f} px, radius {a:.1f} px) "
                              f"comes within 10 px of the inner side of the {w0}x{h0} px window at ({x0}, {y0})")
    return SphereFit(centre_mm=centre_mm, distance_mm=float(distance), beta_rad=beta,
                     ellipse_centre_px=(ex, ey), ellipse_axes_px=axes, ellipse_angle_deg=ang,
                     rms_px=float(np.sqrt(np.mean(res ** 2))), edge_points_px=full_pts,
                     arc_fraction=float(frac), background=bg, noise=noise, background_stderr=float(bg_se),
                     edge_width_px=4.0 * soft_px if soft_px > SOFT_SIGMA_PX else 0.0,
                     centre_stderr_mm=float(np.hypot(centre_se, limb_se)), limb_stderr_mm=limb_se,
                     occluded=occluded, depth_stderr_mm=float(np.hypot(jk_depth, limb_depth)),
                     lateral_stderr_mm=float(np.hypot(jk_lat, limb_lateral)), limb_depth_stderr_mm=limb_depth,
                     limb_lateral_stderr_mm=limb_lateral)


#: the limb's own uncertainty on a sharp edge (px of the plane the outline is fitted on, one standard
#: uncertainty): how far the corrected outline's radius may still sit from the true one because the light
#: leaving the limb is not the limb model's (how the image's profile and the exit law carry on to the
#: grazing limb, light the medium carries there). The whole outline shares it: it moves the apparent size,
#: so the distance (``depth_per_px``); the jackknife cannot see it and the alternatives span only part of
#: it. Set on the dipole sample session and the Monte Carlo accuracy sessions of wax, wax_forward and skin1
#: at 640 px (one light and a 5-angle sweep, 56 spheres: the limb law's error differs by medium, skin1's
#: the largest): the RMS of the outline's radial residual (depth error / ``depth_per_px``, 0.037 px) less
#: the jackknife's depth part (0.031 px) in quadrature, as ``bench/bench_geometry.py --coverage`` prints
#: it. Set again each time the limb model or the simulator's limb changed: with the fixed lit profile
#: 0.041 px on the bin-by-bin field, 0.048 px on the cell-weighted one, 0.033 px on the pooled one (then
#: set on the sample and MC wax alone, whose radial residual was 0.044 px; the image's profile takes it to
#: 0.031 px there). Checked on other seeds, sizes and rig conditions (docs/METHOD.md, "How well the
#: sphere's centre is known": 97 % of 61 held-out depth errors within 2 sigma)
LIMB_EDGE_PX = 0.021
#: a soft edge's limb term grows as its moment window (``_edge_window_px``) over the sharp one's, to this
#: power: the wider window takes in more of the limb's ramp, which is where the model and the medium
#: differ. Set on the dipole sessions with 4 px of defocus, with and without a cup (6 spheres: 0.13 px
#: at a window 2.4 times the sharp one); checked on 2.5, 6 and 8 px of defocus and Monte Carlo media
SOFT_EDGE_POWER = 1.3


#: the widest line spread (px) of a focused edge measured on simulated frames, 640 px to 24 MP (see
#: SHARP_SIGMA_PX): an edge between this and SOFT_SIGMA_PX is blurred, yet fitted with the sharp window
#: and an unblurred limb model
FOCUSED_SIGMA_MAX_PX = 0.74


def limb_edge_px(soft_px: float) -> float:
    """The limb's own uncertainty (px, one standard uncertainty) on an edge of line spread ``soft_px``:
    ``LIMB_EDGE_PX`` on a sharp edge, more on a soft one (``SOFT_EDGE_POWER`` on the window's width).
    Between a focused edge's widest spread (``FOCUSED_SIGMA_MAX_PX``) and ``SOFT_SIGMA_PX`` the edge is
    blurred but fitted as sharp (a blur the limb model leaves out): the window's width the term is taken
    at goes linearly from the sharp one to the soft one's (on 2.5 px of defocus at 640 px the 25 mm
    sphere, spread 0.91 px, was 0.77 mm off in depth: 3.5 stated sigma with the sharp term, 2.2 with this)."""
    w0 = _edge_window_px(0.0)
    w = _edge_window_px(soft_px)
    if FOCUSED_SIGMA_MAX_PX < soft_px <= SOFT_SIGMA_PX:
        ramp = (soft_px - FOCUSED_SIGMA_MAX_PX) / (SOFT_SIGMA_PX - FOCUSED_SIGMA_MAX_PX)
        w = w0 + ramp * (2.5 * soft_px + 0.5 - w0)
    return LIMB_EDGE_PX * (w / w0) ** SOFT_EDGE_POWER


def depth_per_px(camera: PinholeCamera, radius_mm: float, beta: float) -> float:
    """|d distance / d apparent radius| (mm per px) of a sphere of ``radius_mm`` subtending ``beta``:
    distance r / sin(beta), apparent radius f tan(beta) (f the camera's focal length in px), so
    r cos(beta)^3 / (f sin(beta)^2); about d^2 / (f r): 7 mm per px for a 15 mm sphere at 320 mm on a
    640 px frame, 0.8 mm per px at 24 MP."""
    return float(radius_mm * np.cos(beta) ** 3 / (camera.focal_px * np.sin(beta) ** 2))


def _half_range_split(cs: np.ndarray, c_dir: np.ndarray) -> tuple[float, float]:
    """(depth, lateral) parts of the half-range of centres ``cs`` (n, 3): along the unit line of sight
    ``c_dir`` and across it (the norm of the two lateral components' half-ranges)."""
    los = np.asarray(c_dir, dtype=np.float64) / np.linalg.norm(c_dir)
    e1 = np.cross(los, [0.0, 1.0, 0.0] if abs(los[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(los, e1)
    half = 0.5 * np.array([np.ptp(cs @ los), np.ptp(cs @ e1), np.ptp(cs @ e2)])
    return float(half[0]), float(np.hypot(half[1], half[2]))


#: the limb laws, (lit_power, glow) of ``_limb_bias``, besides its default (1, 0.03), whose corrections'
#: half-range is the limb model's part of the centre's uncertainty: the lit side falling as sqrt(cos),
#: cos or cos^2 and a glow behind the terminator of 3 % to 30 % of the peak (a dark back, glow 0, is
#: left out: its unlit edge has no step to model)
LIMB_ALTERNATIVES = ((1.0, 0.1), (1.0, 0.3), (0.5, 0.03), (2.0, 0.03))
#: the limb model's lit profile: "image" (the default: the sphere's own, ``image_profile``, with the
#: limb's Fresnel law at ``limb_eta``) or "fixed" (max(cos theta, 0) + 0.03, and ``LIMB_ALTERNATIVES``).
#: Why the image's: with the true Monte Carlo field put in the limb model (the best any limb law can
#: do), the centres it gives are within 0.04 mm RMS of that field's on wax and wax_forward and 0.09 mm
#: on skin1 with one light (the fixed profile 0.12-0.15 mm), and 0.05-0.17 mm with a sweep (fixed
#: 0.16-0.43), over 5 placements of each medium's 8 spheres at 640 px (docs/METHOD.md)
LIMB_PROFILE = "image"
#: alternatives to the image's profile M, (p, eta): max M (M / max M)^p, the limb's exit Fresnel law at
#: eta. What the image leaves open is how the lit profile and the exit law carry on beyond the views it
#: reads (75 deg) to the grazing limb: steeper or flatter, and the Fresnel law of eta 1.3 (the measured
#: media of acquire/sim/media.py: skin, milk, marble) to 1.6 (a denser solid) about the default 1.44 (wax),
#: which moved the centres about as much as the true field did (on MC skin1 at 640 px, eta 1.3 against
#: 1.44: up to 0.1 mm). A glow added to M is not one: the
#: image measures the dark side, and a glow it does not show can make the model's dark side brighter
#: than a grey background where the image's is darker
PROFILE_ALTERNATIVES = ((0.7, None), (1.4, None), (1.0, 1.3), (1.0, 1.6))

#: the image's own profile: theta bins (deg), the steepest view (deg) and the depth inside the outline (px) read
PROFILE_BIN_DEG = 3.0
PROFILE_MAX_PHI_DEG = 75.0
PROFILE_INNER_PX = 3.0
#: the image's profile is carried beyond its bins as the lit side's cos theta, held flat within this of the pole
PROFILE_FLAT_POLE_DEG = 30.0


def image_profile(img, camera: PinholeCamera, centre_mm, radius_mm: float, light_dir, eta: float,
                  invalid=None, soft_px: float = 0.0):
    """The sphere's exitance profile M(theta) as its own image shows it: every pixel at least
    PROFILE_INNER_PX (plus a soft edge's half width) inside the outline and seen within
    PROFILE_MAX_PHI_DEG of its normal, divided by the exit Fresnel law T(phi) / T(0), the median per
    PROFILE_BIN_DEG of theta; beyond the bins measured, the lit side's shape (cos theta + 0.03, flat
    within PROFILE_FLAT_POLE_DEG of the pole) joined to the end bins; None with fewer than 10 bins. (theta rad,
    M) for ``_limb_bias``: the limb model's lit profile then is the medium's, not an assumed one.
    The frame's border level is not taken off: it is a background behind the sphere, which the
    sphere hides (``_limb_bias`` puts it behind the model); taken off, a grey cloth at 1 % of the
    peak zeroed skin1's dark side and moved its centres 1.5-2 mm."""
    c = np.asarray(centre_mm, dtype=np.float64)
    cpx = camera.project(c)
    rpx = camera.focal_px * np.tan(np.arcsin(radius_mm / np.linalg.norm(c)))
    r1 = rpx - PROFILE_INNER_PX - 2.0 * soft_px
    if r1 < 4:
        return None
    h, w = img.shape
    step = max(1, int(r1 // 60))                    # about 120 x 120 pixels will do
    x0, x1 = int(max(cpx[0] - r1, 0)), int(min(cpx[0] + r1, w - 1))
    y0, y1 = int(max(cpx[1] - r1, 0)), int(min(cpx[1] + r1, h - 1))
    ys, xs = np.mgrid[y0:y1 + 1:step, x0:x1 + 1:step]
    m = np.hypot(xs - cpx[0], ys - cpx[1]) <= r1
    if invalid is not None:
        m &= ~invalid[ys, xs]
    xs, ys = xs[m], ys[m]
    rays = camera.rays(xs.astype(np.float64), ys.astype(np.float64))
    _, n = intersect_sphere(rays, c, radius_mm)
    ok = np.all(np.isfinite(n), axis=1)
    n, rays, vals = n[ok], rays[ok], img[ys[ok], xs[ok]].astype(np.float64)
    mu = np.clip(-np.sum(n * rays, axis=1), 0.0, 1.0)
    keep = mu >= np.cos(np.radians(PROFILE_MAX_PHI_DEG))
    l = np.asarray(light_dir, dtype=np.float64)
    theta = np.degrees(np.arccos(np.clip(n[keep] @ (l / np.linalg.norm(l)), -1.0, 1.0)))
    m_val = vals[keep] / (fresnel_transmittance(mu[keep], eta) / fresnel_transmittance(1.0, eta))
    edges = np.arange(0.0, 180.0 + PROFILE_BIN_DEG, PROFILE_BIN_DEG)
    idx = np.digitize(theta, edges) - 1
    cen, med = [], []
    for k in range(len(edges) - 1):
        v = m_val[idx == k]
        if v.size >= 5:
            cen.append(0.5 * (edges[k] + edges[k + 1]))
            med.append(float(np.median(v)))
    if len(cen) < 10:
        return None
    t = np.radians(np.linspace(0.0, 180.0, 181))
    c, m = np.radians(cen), np.maximum(med, 0.0)
    prof = np.interp(t, c, m)
    # beyond the bins measured, the lit side's shape joined to the end bins (not flat):
    # min(max(cos theta, 0), cos PROFILE_FLAT_POLE_DEG) + 0.03, the fixed limb law's cos theta + glow, flat
    # near the pole. With the light near the camera the outline is the terminator (theta 85-95 deg),
    # which the image shows only beyond 75 deg of view: held flat from 80 deg, that limb read 5-7 times
    # too bright and the centres came out 0.8-1.6 mm off (7 sigma) on the dipole at 640 px. With the
    # light behind (150 deg) the outline's lit side (theta 60-75 deg) lies before the first bin (held
    # flat: 0.26 mm off; carried on: 0.04-0.07 mm). Near the pole, where a side light leaves the first
    # 18-28 deg to grazing views, flat: rising there (as cos theta, or along the end bins' own trend)
    # took the centres of MC skin1 with one light from 0.42 to 0.45 mm and of 4 px of defocus from 0.30
    # to 0.44 mm (the exit at grazing over the lit pole is dimmer than a separable M(theta) T(phi) says)
    def shape(x):
        return np.minimum(np.maximum(np.cos(x), 0.0), np.cos(np.radians(PROFILE_FLAT_POLE_DEG))) + 0.03
    lo, hi = t < c[0], t > c[-1]
    prof[lo] = m[0] * shape(t[lo]) / shape(c[0])
    prof[hi] = m[-1] * shape(t[hi]) / shape(c[-1])
    return t, prof


#: the share of the lit outline's profiles without a usable edge above which part of it is taken as hidden
LIT_GAP_FRACTION = 0.05


def _lit_gap_fraction(camera: PinholeCamera, centre_px, radius_px: float, keep: np.ndarray, centre_mm,
                      light_direction) -> float:
    """The fraction of the outline's lit profiles (its normal within 80 deg of the light) that gave no
    usable edge: near 0 on a whole sphere, whose lit edge is its brightest."""
    n = len(keep)
    psi = np.arange(n) * (2 * np.pi / n)
    xs, ys = centre_px[0] + radius_px * np.cos(psi), centre_px[1] + radius_px * np.sin(psi)
    u = camera.rays(xs, ys)
    c = np.asarray(centre_mm, dtype=np.float64)
    nrm = u * (u @ c)[:, None] - c
    lit = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)) @ np.asarray(light_direction, dtype=np.float64) > 0.17
    return float(np.mean(~keep[lit])) if lit.any() else 0.0


#: sectors of the kept outline the centre's jackknife leaves out one at a time
JACKKNIFE_SECTORS = 12


def _jackknife_centre_stderr(camera: PinholeCamera, pts: np.ndarray, radius_mm: float, centre_mm: np.ndarray,
                             k: int = JACKKNIFE_SECTORS) -> float:
    """The centre's standard uncertainty (mm, the norm of its three components' jackknife standard
    errors): the cone fitted again without each of ``k`` sectors of the edge points (equal counts,
    in order of their angle about the outline's centre), se^2 = (k - 1) / k sum (c_i - mean)^2.

    Unlike the residuals' RMS through the fit's Jacobian it sees what varies along the outline: the
    edge points' noise (correlated over neighbouring profiles) and any bias that differs between
    parts of the outline (a hidden arc's rim, a limb the model does not match). A bias the whole
    outline shares it does not see. With fewer than 4 points per sector, fewer sectors (at least 3);
    with fewer than 12 points, infinite (nothing to jackknife: the centre is not known).
    """
    cs = _jackknife_centres(camera, pts, radius_mm, centre_mm, k)
    if cs is None:
        return float(np.inf)
    k = len(cs)
    se = np.sqrt((k - 1) / k * np.sum((cs - cs.mean(axis=0)) ** 2, axis=0))
    return float(np.linalg.norm(se))


def _jackknife_split(camera: PinholeCamera, pts: np.ndarray, radius_mm: float, centre_mm: np.ndarray,
                     k: int = JACKKNIFE_SECTORS) -> tuple[float, float, float]:
    """The jackknife's standard uncertainty of the centre: (``_jackknife_centre_stderr``'s value, its
    part along the line of sight (depth), across it (lateral: both components together)); all three
    infinite where the first is. The norm of the three camera axes' errors and the depth and lateral
    parts in quadrature are the same number (the covariance's trace)."""
    cs = _jackknife_centres(camera, pts, radius_mm, centre_mm, k)
    if cs is None:
        return float(np.inf), float(np.inf), float(np.inf)
    k = len(cs)
    d = cs - cs.mean(axis=0)
    cov = (k - 1) / k * d.T @ d
    los = np.asarray(centre_mm, dtype=np.float64) / np.linalg.norm(centre_mm)
    depth = float(los @ cov @ los)
    tr = float(np.trace(cov))
    return float(np.sqrt(tr)), float(np.sqrt(max(depth, 0.0))), float(np.sqrt(max(tr - depth, 0.0)))


def _jackknife_centres(camera: PinholeCamera, pts: np.ndarray, radius_mm: float, centre_mm: np.ndarray,
                       k: int = JACKKNIFE_SECTORS) -> np.ndarray | None:
    """The centres (k, 3) of the cone fitted without each of ``k`` sectors of the edge points
    (``_jackknife_centre_stderr``); None with fewer than 3 sectors of 4 points."""
    k = min(k, len(pts) // 4)
    if k < 3:
        return None
    c_px = camera.project(np.asarray(centre_mm, dtype=np.float64))
    ang = np.arctan2(pts[:, 1] - c_px[1], pts[:, 0] - c_px[0])
    order = np.argsort(ang)
    # start the sectors at the widest gap between points (a hidden or unlit arc), not at -180 deg
    gaps = np.diff(np.concatenate([ang[order], [ang[order][0] + 2 * np.pi]]))
    order = np.roll(order, -(int(np.argmax(gaps)) + 1))
    grp = np.empty(len(pts), dtype=np.int64)
    grp[order] = np.arange(len(pts)) * k // len(pts)
    cs = []
    for i in range(k):
        c, b, _ = _fit_cone(camera, pts[grp != i])
        cs.append(c * radius_mm / np.sin(b))
    return np.array(cs)


def _inner_levels(img, centre, pts, half_window: float) -> np.ndarray:
    """The image just inside each edge point, (half_window - 1) / 2 px towards ``centre`` (bilinear):
    the depth the limb model's level is read at."""
    from scipy.ndimage import map_coordinates

    d = pts - np.asarray(centre)
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    inner = pts - (half_window - 1.0) * 0.5 * d
    return map_coordinates(img, [inner[:, 1], inner[:, 0]], order=1, mode="nearest").astype(np.float64)


def _background_levels(img, centre, pts, bg: float, bg_se: float, half_window: float) -> np.ndarray | None:
    """The sphere's level just inside each edge point (``_inner_levels``: the depth the limb model reads)
    where the background behind it is not black, None where it is (within 5 standard errors: a clean
    session, whose limb model is unchanged)."""
    if abs(bg) <= 5.0 * bg_se or len(pts) == 0:
        return None
    return _inner_levels(img, centre, pts, half_window)


def _background_ratio(levels: np.ndarray | None, bg: float, n_pts: int) -> tuple[float, np.ndarray]:
    """The background's level over the sphere's just inside its edge (the median of ``levels``,
    ``_background_levels``, over the points where the sphere is the brighter), 0 where the background is
    black (``levels`` None); and those points (bool per point). The sphere's level is taken as it is, not
    less the background: the sphere hides what is behind it, and the limb model is rendered that way (its
    level read at the same points, the background put behind it only)."""
    if levels is None:
        return 0.0, np.ones(n_pts, dtype=bool)
    bright = levels >= BACKGROUND_CONTRAST_MIN * bg
    if not bright.any():
        bright = np.ones(n_pts, dtype=bool)
    level = float(np.median(levels[bright]))
    return (bg / level if level > 0 else 0.0), bright


#: where the background behind the sphere is not black, an edge point counts only where the sphere
#: just inside it is at least this many times brighter or darker than that background: where the dim
#: limb comes near the background's level the profile holds two steps of opposite sign, and where its
#: moment lands swings with a percent of either level (on a noiseless render of the limb model itself
#: with a background at 1.5 % of the peak, a 4 % change of the modelled background moved a 15 mm
#: sphere's centre 0.6 mm at 640 px). A dark side clearly darker than the background is an edge of
#: the other sign (``_radial_edges``) and is kept.
BACKGROUND_CONTRAST_MIN = 4.0


def _hidden_arc_ends(angles: np.ndarray, res: np.ndarray, n_angles: int, lit: np.ndarray | None = None, *,
                     first_sigma: float = 3.0, walk_sigma: float = 2.0, min_gap: int = 3) -> np.ndarray:
    """Edge points (``angles``: their profile indices, ascending; ``res``: their residuals from the
    fitted outline, px, negative inside) that are the rim of something hiding part of the outline.

    An occluder can only make an edge appear inside the outline, and only where the outline itself
    is hidden: next to a gap of at least ``min_gap`` profiles without a usable edge. From each end
    of each gap, a point more than ``first_sigma`` (then, walking on, ``walk_sigma``) scatters inside
    is the rim (two such points at least); the walk stops at the first point that is not, and 6 deg of the outline beyond it
    are left out too (the rim meets the outline at a slant: there its points are inside by less
    than the scatter, yet all on one side; at 640 px they held a 25 mm sphere's centre 0.12 px off). The scatter is that of the points outside the median (no
    occluder reaches them). Only gaps whose end is on the lit part of the outline (``lit``, per
    point) count: where the outline's unlit back fades out, its last edges sit inside on a clean
    sphere too. Returns the mask of points to leave out.
    """
    out = np.zeros(len(angles), dtype=bool)
    if len(angles) < 12:
        return out
    med = float(np.median(res))
    up = res[res > med] - med
    sigma = max(MAD_SIGMA * float(np.median(up)) / 0.6745 * 0.6745, 1e-6) if up.size else 1e-6
    gaps = (np.diff(np.concatenate([angles, [angles[0] + n_angles]])) > min_gap)     # a gap after point i
    n = len(angles)
    for i in np.nonzero(gaps)[0]:
        for start, step in ((i, -1), ((i + 1) % n, 1)):          # the gap's two ends, walking away from it
            if lit is not None and not lit[start]:
                continue
            j, limit, rim = start, first_sigma, []
            for _ in range(n // 4):
                if res[j] < med - limit * sigma:
                    rim.append(j)
                    limit = walk_sigma
                    j = (j + step) % n
                    continue
                if len(rim) >= 2:   # a rim (one point alone may be chance); it meets the outline at a
                    out[rim] = True     # slant: a margin of 6 deg beyond it
                    for _ in range(max(1, n_angles // 60)):
                        out[j] = True
                        j = (j + step) % n
                break
    return out


#: an outline smaller than this (radius, px on the fitting plane) is too small to fit
MIN_RADIUS_PX = 8.0


def _why_few_edges(radius_px: float, best_step: float, min_step_sigma: float, soft_px: float, invalid) -> str:
    """The cause of too few edge points, in the words a technician acts on."""
    if radius_px < MIN_RADIUS_PX:
        return f"the sphere is too small in the image (radius {radius_px:.1f} px, need {MIN_RADIUS_PX:g}): move closer"
    if best_step < min_step_sigma:
        return (f"the sphere is too dark: its edge rises {best_step:.1f} noise sigmas above the background on "
                f"15% of the outline (need {min_step_sigma:g}): lengthen the exposure")
    if invalid is not None and invalid.mean() > 0.05:
        return "the sphere is clipped along most of its outline: shorten the exposure"
    return (f"the edge is {4 * soft_px:.1f} px wide and bright enough, but irregular along most of the outline: "
            "something in front of the sphere or touching it (a support, dust), or a bright background?")


def rough_outline(image: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (x, y) and radius (px) of the brightest blob's circular outline, roughly (a pixel or two).

    For locating a sphere on a subsampled frame before the fit proper. Raises SilhouetteError
    ``not-found`` as :func:`fit_sphere_silhouette`.
    """
    img = np.asarray(image, dtype=np.float32)
    bg, noise = _border_stats(img)
    return _rough_circle(img, bg, noise, np.random.default_rng(0))[:2]
