"""``calib/report.html``: the calibration as a person checks it (IO: figures and one HTML file).

One self-contained page that opens from disk: every figure is a PNG embedded as a base64
``data:`` URI, the style sheet is inline, there are no scripts and no external files. Sections:

1. the spheres: each shot with the fitted silhouette and the theta / phi iso-lines over it;
2. theta profiles, raw and corrected to phi = 0, with error bands (paper Figs. 6, 9, 10, 12);
3. the view falloff with the fitted models and the separability residual (paper Figs. 7, 8);
4. the LUT as an image with its measured / filled / extrapolated mask (paper Fig. 13), and how far
   it can be trusted: the uncertainty budget per term and mask class (``BuiltLut.sigma_terms``,
   ``report["uncertainty"]``, ``report["flat_limit"]``), what it leaves out, and what would tighten it;
5. beta per sphere from the fitted distance and from the apparent size, beside the paper's Table 1;
6. the QA flags (warnings) with the numbers behind them;
7. the settings: options, the view model chosen and both fits' residuals, the LUT build.

The figures are drawn with matplotlib's object API on the Agg canvas (``matplotlib.figure.Figure``,
no pyplot, no global backend state), imported lazily. Coordinates on the sphere images are
full-resolution image pixels ``(x, y)``, x right, y down (``core.optics``); the half-resolution
preview's pixel ``j`` covers full-resolution pixels ``2j, 2j + 1`` (x_full = 2 x_half + 0.5).

``calibrate`` never imports ``lut``: ``built`` is used through the fields of ``lut.build.BuiltLut``
(``lut.values``, ``lut.kappa_centres_per_mm()``, ``lut.theta_centres_rad()``,
``lut.measured_kappa_per_mm``, ``sigma``, ``mask``, ``anchor_amplitude``, ``report``).
"""
from __future__ import annotations

import base64
import functools
import io
import math
from pathlib import Path

import numpy as np
from markupsafe import Markup, escape

from core.falloff import PAPER_C_DEG          # paper section 3.3: y = a + exp(-phi^2 / c^2), a = 0
from core.fileio import write_text_atomic
from core.optics import angle_between, intersect_sphere
from core.stats import MAD_SIGMA
from calibrate.profiles import view_falloff

# Paper Table 1: radius_mm -> (apparent diameter alpha on the graph paper, cm; beta, deg)
PAPER_TABLE1 = {50.0: (13.3, 8.79), 45.0: (12.3, 8.14), 40.0: (11.0, 7.29), 35.0: (9.53, 6.32),
                30.0: (8.15, 5.41), 25.0: (6.62, 4.40), 20.0: (5.45, 3.63), 15.0: (3.92, 2.61)}
MASK_NAMES = ("measured", "filled", "extrapolated", "on the view model")   # lut.build: MASK_MEASURED, ...
MASK_COLOURS = ("#1b7837", "#f1a340", "#c51b7d", "#7fbf7b")
ISO_THETA, ISO_PHI, SILHOUETTE_COLOUR, EDGE_COLOUR = "#ff9f1c", "#4cc9f0", "#ff2a2a", "#ffe600"
CHANNEL_COLOURS = {"gray": "#222222", "R": "#d62728", "G": "#2ca02c", "B": "#1f77b4"}
DPI = 90


# --------------------------------------------------------------------------- entry points
def write_report(result, built, path) -> Path:
    """Write the calibration report as one self-contained HTML file, whole or not at all.

    Parameters
    ----------
    result : calibrate.pipeline.CalibrationResult
    built : lut.build.BuiltLut
        The LUT built from ``result`` (``lut.products.build_products(result).built``).
    path : str or PathLike
        Usually ``SESSION/calib/report.html``; its folder is created if missing.

    Returns
    -------
    Path
        ``path``.
    """
    text = render_report(result, built)
    write_text_atomic(path, text)
    return Path(path)


def render_report(result, built, *, dpi: int = DPI) -> str:
    """The report's HTML text (see the module docstring for its sections)."""
    figs = render_figures(result, built, dpi=dpi)
    return _html_page(result, built, figs)


def render_figures(result, built, *, dpi: int = DPI) -> dict[str, bytes]:
    """Every figure of the report as PNG bytes, keyed ``sphere_<id>``, ``profiles_overview``,
    ``profiles_spheres``, ``falloff``, ``coverage``, ``lut``, ``beta`` and, where the build carries an
    uncertainty budget, ``trust``."""
    out = {}
    for s in result.spheres:
        out[f"sphere_{s.spec.id}"] = _png(_sphere_figure(result, s), dpi)
    out["profiles_overview"] = _png(_profiles_overview_figure(result, built), dpi)
    out["profiles_spheres"] = _png(_profiles_grid_figure(result, built), dpi)
    out["falloff"] = _png(_falloff_figure(result), dpi)
    out["coverage"] = _png(_coverage_figure(result), dpi)
    out["lut"] = _png(_lut_figure(result, built), dpi)
    out["beta"] = _png(_beta_figure(result), dpi)
    budget = trust_budget(built)
    if budget is not None:
        out["trust"] = _png(_trust_figure(result, built, budget), dpi)
    return out


# --------------------------------------------------------------------------- helpers
def _figure(w_in: float, h_in: float):
    """A figure on the Agg canvas with no layout engine (constrained layout would cost ~0.5 s a figure;
    margins are set by hand)."""
    from matplotlib.figure import Figure
    return Figure(figsize=(w_in, h_in))


def _png(fig, dpi: int) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


def _deg(x) -> float:
    return math.degrees(float(x))


def _radius_colours(result) -> dict[str, tuple]:
    """One viridis colour per sphere, by radius (small = dark purple, large = yellow-green)."""
    from matplotlib import colormaps
    cmap = colormaps["viridis"]
    radii = [s.spec.radius_mm for s in result.spheres]
    lo, hi = min(radii), max(radii)
    return {s.spec.id: cmap(0.1 + 0.75 * ((s.spec.radius_mm - lo) / (hi - lo) if hi > lo else 0.5))
            for s in result.spheres}


def _lut_scale(built, n_channels: int) -> np.ndarray:
    """Per-channel factor from calibration units (DN/s) to LUT units (flat Lambertian at theta = 0 is 1)."""
    amp = np.atleast_1d(np.asarray(getattr(built, "anchor_amplitude", [1.0]), dtype=np.float64))
    if amp.size not in (1, n_channels) or not np.all(np.isfinite(amp)) or np.any(amp <= 0):
        return np.ones(n_channels)
    return np.broadcast_to(1.0 / amp, (n_channels,)).copy()


def _block_mean(img: np.ndarray, k: int) -> np.ndarray:
    """Mean over k x k blocks, ignoring NaN (NaN where a block is all NaN); trailing rows/cols dropped."""
    if k <= 1:
        return img
    h, w = (img.shape[0] // k) * k, (img.shape[1] // k) * k
    a = img[:h, :w].reshape(h // k, k, w // k, k)
    ok = np.isfinite(a)
    n = ok.sum(axis=(1, 3))
    s = np.where(ok, a, 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def _levels_in(values: np.ndarray, levels) -> list[float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return []
    lo, hi = float(v.min()), float(v.max())
    return [float(x) for x in levels if lo < x < hi]


def _sphere_angles(result, s, x_full: np.ndarray, y_full: np.ndarray):
    """theta and phi (degrees) of the fitted sphere at full-resolution image points; NaN off the sphere."""
    rays = result.camera.rays(x_full, y_full)
    _, n = intersect_sphere(rays, s.fit.centre_mm, s.spec.radius_mm)
    ld = np.asarray(result.session.light.direction, dtype=np.float64)
    ld = ld / np.linalg.norm(ld)
    theta = np.degrees(angle_between(n, np.broadcast_to(ld, n.shape)))
    phi = np.degrees(angle_between(n, -rays))
    return theta, phi


# --------------------------------------------------------------------------- 1. sphere images
def _sphere_figure(result, s):
    """The sphere's shot (log scale) with the fitted silhouette, its edge points, and theta / phi iso-lines.

    Axes are off and there is no legend or colour bar: the colour key is the report's caption (one
    for all spheres), which keeps each image to a tenth of a second.
    """
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Ellipse

    fit = s.fit
    (ex, ey), (ea, eb), eang = fit.ellipse_centre_px, fit.ellipse_axes_px, fit.ellipse_angle_deg
    fig = _figure(3.3, 3.62)
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.98 * 3.3 / 3.62))
    ax.set_axis_off()
    img = s.image_preview
    half = 1.2 * max(ea, eb) + 8.0                          # crop half-size, full-res px
    extent = (ex - half, ex + half, ey + half, ey - half)
    if img is not None and np.ndim(img) >= 2 and np.size(img):
        img = np.asarray(img, dtype=np.float64)
        if img.ndim == 3:
            img = img.mean(axis=2)
        scale = 2.0                                         # full-res px per preview px (2x2 quads)
        oy, ox = getattr(s, "preview_offset", (0, 0))       # the preview is a crop of the quad plane

        def to_prev(v, o):
            return (v + 0.5) / scale - 0.5 - o
        j0 = max(int(math.floor(to_prev(ex - half, ox))), 0)
        j1 = min(int(math.ceil(to_prev(ex + half, ox))) + 1, img.shape[1])
        i0 = max(int(math.floor(to_prev(ey - half, oy))), 0)
        i1 = min(int(math.ceil(to_prev(ey + half, oy))) + 1, img.shape[0])
        crop = img[i0:i1, j0:j1]
        k = max(1, math.ceil(max(crop.shape) / 320))       # keep what is drawn under ~320 px
        crop = _block_mean(crop, k)
        if crop.size:
            ext = ((ox + j0) * scale - 0.5, (ox + j0 + crop.shape[1] * k) * scale - 0.5,
                   (oy + i0 + crop.shape[0] * k) * scale - 0.5, (oy + i0) * scale - 0.5)
            # log display between the background noise and the lit side's 99.5th percentile
            yy, xx = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
            rr = np.hypot((ox + j0 + (xx + 0.5) * k) * scale - 0.5 - ex, (oy + i0 + (yy + 0.5) * k) * scale - 0.5 - ey)
            fin = np.isfinite(crop)
            inside = fin & (rr < 0.95 * min(ea, eb))
            bg = crop[fin & (rr > 1.08 * max(ea, eb))]
            vmax = float(np.percentile(crop[inside], 99.5)) if inside.any() else 1.0
            vmax = vmax if vmax > 0 else 1.0
            noise = float(MAD_SIGMA * np.median(np.abs(bg - np.median(bg)))) if bg.size > 10 else 0.0
            vmin = min(max(2.0 * noise, vmax * 1e-4), vmax * 0.5)
            show = np.clip(np.where(fin, crop, vmin), vmin, vmax)
            ax.imshow(show, extent=ext, origin="upper", cmap="gray", norm=LogNorm(vmin=vmin, vmax=vmax),
                      interpolation="nearest")
    ax.set_facecolor("black")
    # iso-lines on a fine grid over the crop (geometry of the fitted sphere, full-res camera)
    g = 160
    X, Y = np.meshgrid(np.linspace(extent[0], extent[1], g), np.linspace(extent[3], extent[2], g))
    theta, phi = _sphere_angles(result, s, X, Y)
    phi_max = float(getattr(result.options, "phi_max_deg", 80.0))
    tl = _levels_in(theta, range(30, 180, 30))
    if tl:
        cs = ax.contour(X, Y, np.ma.masked_invalid(theta), levels=tl, colors=ISO_THETA,
                        linewidths=[1.7 if abs(v - 90) < 1e-9 else 0.8 for v in tl])
        ax.clabel(cs, fmt=lambda v: f"θ{v:.0f}°", fontsize=6, inline=True, inline_spacing=1)
    pl = _levels_in(phi, [20.0, 40.0, 60.0, phi_max])
    if pl:
        cs = ax.contour(X, Y, np.ma.masked_invalid(phi), levels=pl, colors=ISO_PHI,
                        linewidths=0.8, linestyles=["--" if abs(v - phi_max) < 1e-9 else "-" for v in pl])
        ax.clabel(cs, fmt=lambda v: f"φ{v:.0f}°", fontsize=6, inline=True, inline_spacing=1)
    pts = np.asarray(fit.edge_points_px, dtype=np.float64).reshape(-1, 2)
    if pts.size:
        step = max(1, len(pts) // 90)
        ax.plot(pts[::step, 0], pts[::step, 1], "o", ms=1.3, color=EDGE_COLOUR, mew=0)
    ax.add_patch(Ellipse((ex, ey), 2 * ea, 2 * eb, angle=eang, fill=False, ec=SILHOUETTE_COLOUR, lw=1.0))
    # where the light comes from: its direction projected on the image (y down), in the top-left corner
    ld = np.asarray(result.session.light.direction, dtype=np.float64)
    u = np.array([ld[0], -ld[1]])
    if np.linalg.norm(u) > 0.2:
        u = u / np.linalg.norm(u)
        c0 = np.array([0.12, 0.9])
        ax.annotate("", xy=c0 - 0.07 * u, xytext=c0 + 0.07 * u, xycoords="axes fraction",
                    arrowprops={"arrowstyle": "->", "color": ISO_THETA, "lw": 1.4})
        ax.text(c0[0], c0[1] - 0.07, "light", color=ISO_THETA, fontsize=6.5, ha="center", va="top",
                transform=ax.transAxes)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    fig.text(0.5, 0.995, f"{_mpl(s.spec.id)}: r = {s.spec.radius_mm:g} mm, d = {fit.distance_mm:.1f} mm, "
             f"β = {_deg(fit.beta_rad):.2f}°\nsilhouette rms {fit.rms_px:.2f} px · centre ({ex:.1f}, {ey:.1f}) px",
             ha="center", va="top", fontsize=7.5)
    return fig


# --------------------------------------------------------------------------- 2. theta profiles
def _profile_arrays(result, built, s):
    p = s.profile
    c = p.corrected.shape[1]
    k = _lut_scale(built, c)
    return (np.asarray(p.theta_deg, dtype=np.float64), np.asarray(p.raw, dtype=np.float64) * k,
            np.asarray(p.corrected, dtype=np.float64) * k, np.asarray(p.stderr, dtype=np.float64) * k,
            np.asarray(p.measured, dtype=bool))


def _profiles_overview_figure(result, built):
    """All spheres together: raw (Fig. 6), corrected and filled (Figs. 10, 12), and the same on a log axis."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import NullLocator
    colours = _radius_colours(result)
    fig = _figure(12.0, 3.6)
    axs = fig.subplots(1, 3)
    fig.subplots_adjust(left=0.065, right=0.99, bottom=0.14, top=0.91, wspace=0.2)
    chan = "" if result.options.channels == "gray" else " (mean of R, G, B)"
    min_count = int(getattr(result.options, "min_count", 5))
    for s in sorted(result.spheres, key=lambda s: -s.spec.radius_mm):
        if s.profile is None:
            continue
        th, raw, corr, _, _ = _profile_arrays(result, built, s)
        raw, corr = raw.mean(axis=1), corr.mean(axis=1)
        lo, hi = s.theta_measured_deg
        span = (th >= lo) & (th <= hi)
        ends = ~span | np.convolve(~span, [1, 1, 1], mode="same").astype(bool)
        col = colours[s.spec.id]
        lab = f"r = {s.spec.radius_mm:g} mm"
        axs[0].plot(th, np.where(np.asarray(s.profile.count) >= min_count, raw, np.nan), color=col, lw=1.1, label=lab)
        for ax in axs[1:]:
            ax.plot(th, np.where(span, corr, np.nan), color=col, lw=1.2, label=lab)
            ax.plot(th, np.where(ends, corr, np.nan), color=col, lw=1.0, ls=(0, (2, 1.5)))
    axs[0].set_title(f"raw: mean over φ, as photographed (Fig. 6); bins ≥ {min_count} px", fontsize=9, y=1.0)
    axs[1].set_title("corrected to φ = 0 and filled (Figs. 10, 12)", fontsize=9, y=1.0)
    axs[2].set_title("the same, log scale: the dark side", fontsize=9, y=1.0)
    axs[2].set_yscale("log")
    axs[2].yaxis.set_minor_locator(NullLocator())
    top = max([np.nanmax(a.get_lines()[0].get_ydata()) for a in axs[1:2] if a.get_lines()] + [1.0])
    axs[2].set_ylim(top * 3e-4, top * 1.5)
    for ax in axs:
        ax.set_xlim(0, 180)
        ax.set_xticks(range(0, 181, 30))
        ax.axvline(90, color="0.6", lw=0.6, ls=":")
        ax.set_xlabel("θ, normal to light (°)")
        ax.grid(alpha=0.25, lw=0.5)
    axs[0].set_ylabel("relative radiance" + chan + "\n(flat Lambertian at θ = 0 is 1)")
    h, lab = axs[1].get_legend_handles_labels()
    h.append(Line2D([], [], color="0.3", ls=(0, (2, 1.5)), lw=1.0))
    lab.append("filled ends (not measured)")
    axs[1].legend(h, lab, fontsize=7, ncols=1, loc="upper right", framealpha=0.8)
    return fig


def _profiles_grid_figure(result, built):
    """One panel per sphere, log scale: raw, corrected (with a +-1 standard-error band) and filled.

    The corrected line is solid over the measured span and dashed where the ends are filled; bins
    inside the span that had too few pixels (filled by the same spline) are ticked along the bottom.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator
    spheres = [s for s in result.spheres if s.profile is not None]
    n = max(len(spheres), 1)
    ncols = min(4, n)
    nrows = math.ceil(n / ncols)
    leg_rows = 2 if ncols >= 3 else 3                      # the legend above the panels
    w_in, h_in = max(2.9 * ncols + 0.6, 6.4), 2.2 * nrows + 0.45 + 0.17 * leg_rows
    fig = _figure(w_in, h_in)
    axs = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)).ravel()
    fig.subplots_adjust(left=0.6 / w_in, right=1 - 0.1 / w_in, bottom=0.45 / h_in,
                        top=1 - (0.25 + 0.17 * leg_rows) / h_in, wspace=0.08, hspace=0.24)
    names = result.channel_names
    min_count = int(getattr(result.options, "min_count", 5))
    ymax = 1e-12
    for ax, s in zip(axs, spheres):
        th, raw, corr, se, meas = _profile_arrays(result, built, s)
        cnt = np.asarray(s.profile.count)
        lo, hi = s.theta_measured_deg
        span = (th >= lo) & (th <= hi)
        beta = _deg(s.fit.beta_rad)
        ax.axvspan(0, lo, color="0.9", lw=0)
        ax.axvspan(hi, 180, color="0.9", lw=0)
        ax.axvline(beta, color="0.45", lw=0.7, ls=":")
        ax.axvline(180 - beta, color="0.45", lw=0.7, ls=":")
        for c, name in enumerate(names):
            col = CHANNEL_COLOURS.get(name, "k")
            ax.plot(th, np.where(cnt >= min_count, raw[:, c], np.nan), color=col, lw=0.8, alpha=0.45)
            ax.fill_between(th, np.maximum(corr[:, c] - se[:, c], 1e-9), corr[:, c] + se[:, c], color=col,
                            alpha=0.3, lw=0)
            ax.plot(th, np.where(span, corr[:, c], np.nan), color=col, lw=1.2)
            ends = ~span | np.convolve(~span, [1, 1, 1], mode="same").astype(bool)
            ax.plot(th, np.where(ends, corr[:, c], np.nan), color=col, lw=1.0, ls=(0, (2, 1.5)))
            ymax = max(ymax, float(np.nanmax(corr[:, c], initial=0.0)))
        holes = span & ~meas
        if holes.any():
            ax.plot(th[holes], np.full(holes.sum(), 0.03), "|", ms=4, color="#b35806", mew=0.8,
                    transform=ax.get_xaxis_transform())
        rel = se[meas & (th <= 90)] / np.maximum(np.abs(corr[meas & (th <= 90)]), 1e-30)
        rel_lit = float(np.median(rel)) if rel.size else math.nan
        ax.set_title(f"{_mpl(s.spec.id)}  (r = {s.spec.radius_mm:g} mm)", fontsize=8.5, pad=3, y=1.0)
        ax.text(0.97, 0.96, f"measured {lo:.0f}–{hi:.0f}°, β = {beta:.2f}°\n"
                f"σ/value at θ ≤ 90°: {100 * rel_lit:.2g} %\n"
                f"bins filled inside: {int(holes.sum())}/{int(span.sum())}",
                transform=ax.transAxes, ha="right", va="top", fontsize=6.3, linespacing=1.25)
    for ax in axs[len(spheres):]:
        ax.set_visible(False)
    axs[0].set_yscale("log")
    axs[0].set_ylim(ymax * 2e-4, ymax * 8.0)
    for ax in axs:
        ax.set_xlim(0, 180)
        ax.xaxis.set_major_locator(FixedLocator(range(0, 181, 45)))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.25, lw=0.5)
    for r in range(nrows):
        axs[r * ncols].set_ylabel("relative radiance (log)", fontsize=7.5)
    for ax in axs[(nrows - 1) * ncols:]:
        ax.set_xlabel("θ (°)", fontsize=8)
    col = CHANNEL_COLOURS["gray"] if len(names) == 1 else "0.25"
    handles = [Line2D([], [], color=col, lw=0.8, alpha=0.45, label=f"raw (mean over φ; bins ≥ {min_count} px)"),
               Line2D([], [], color=col, lw=1.2, label="corrected to φ = 0"),
               Patch(color=col, alpha=0.3, label="± 1 standard error"),
               Line2D([], [], color=col, lw=1.0, ls=(0, (2, 1.5)), label="filled ends (spline)"),
               Line2D([], [], color="#b35806", ls="", marker="|", ms=5, label="bin filled inside the span"),
               Patch(color="0.9", label="not measured"),
               Line2D([], [], color="0.45", lw=0.7, ls=":", label="β and 180° − β")]
    if len(names) > 1:
        handles += [Line2D([], [], color=CHANNEL_COLOURS[nm], lw=1.3, label=nm) for nm in names]
    per_row = math.ceil(len(handles) / leg_rows)
    fig.legend(handles=handles, loc="upper center", ncols=per_row, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 1.0))
    return fig


# --------------------------------------------------------------------------- 3. view falloff
def _normalised_rows(result, params: dict, *, theta_window_deg: tuple[float, float] | None = None):
    """Per (sphere, theta row): y / A with A the row's count-weighted geometric mean of y / V(phi).

    Returns a list of (sphere, phi_deg (n,), y_norm (n,), count (n,)) for each row, channels
    averaged (the falloff is geometric). With ``theta_window_deg`` the rows inside it are pooled
    per phi bin first (the paper's ring at theta = 90 deg).
    """
    phi_max = float(getattr(result.options, "phi_max_deg", 80.0))
    min_count = int(getattr(result.options, "min_count_fit", 3))
    out = []
    for s in result.spheres:
        b = s.binned
        y = np.asarray(b.mean, dtype=np.float64).mean(axis=2)
        cnt = np.asarray(b.count, dtype=np.float64)
        ph = np.asarray(b.phi_mean_rad, dtype=np.float64)
        if theta_window_deg is not None:
            tc = b.theta_centres_deg
            rows = (tc >= theta_window_deg[0]) & (tc <= theta_window_deg[1])
            if not rows.any():
                continue
            w = np.where(np.isfinite(y[rows]) & np.isfinite(ph[rows]), cnt[rows], 0.0)
            n = w.sum(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                y = (np.nan_to_num(y[rows]) * w).sum(axis=0, keepdims=True) / n
                ph = (np.nan_to_num(ph[rows]) * w).sum(axis=0, keepdims=True) / n
            cnt = n[None, :]
        for i in range(y.shape[0]):
            ok = (cnt[i] >= min_count) & np.isfinite(y[i]) & (np.nan_to_num(y[i]) > 0) & np.isfinite(ph[i])
            fit_ok = ok & (ph[i] <= np.radians(phi_max))
            if fit_ok.sum() < 3:
                continue
            v = np.maximum(_shape(ph[i][fit_ok], params), 1e-12)
            log_a = np.average(np.log(y[i][fit_ok]) - np.log(v), weights=cnt[i][fit_ok])
            out.append((s, np.degrees(ph[i][ok]), y[i][ok] / math.exp(log_a), cnt[i][ok]))
    return out


def _shape(phi_rad, params: dict) -> np.ndarray:
    """V(phi) / V(0): the fit profiles each row's amplitude out, so only the shape is determined."""
    v0 = float(np.asarray(view_falloff(np.zeros(1), params))[0])
    return np.asarray(view_falloff(phi_rad, params)) / (v0 if v0 > 0 else 1.0)


def _model_label(name: str, fit) -> str:
    p, e = fit.params, fit.stderr
    if name == "gaussian":
        a = _pm(p["a"], e.get("a_stderr")) if "a_stderr" in e else _num(p.get("a", 0.0), ".3g")
        s = f"Gaussian c = {_pm(p.get('c_deg', math.nan), e.get('c_deg_stderr'))}°, a = {a}"
    elif name == "fresnel":
        s = f"Fresnel η = {_pm(p.get('eta', math.nan), e.get('eta_stderr'))}"
    else:
        s = name
    return s + f" (rms log {fit.rms_log:.3f})"


def _falloff_figure(result):
    """(a) the ring at theta = 90 deg per sphere and all rows pooled, against the fits (Figs. 7, 8);
    (b) the residual of the separable model by phi, for each model fitted."""
    colours = _radius_colours(result)
    chosen = result.falloff
    phi_max = float(getattr(result.options, "phi_max_deg", 80.0))
    fig = _figure(11.0, 3.9)
    ax, axr = fig.subplots(1, 2, width_ratios=[1.35, 1])
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.13, top=0.92, wspace=0.18)
    # all (sphere, theta) rows, normalised, as a 16-84 % band per 2-degree phi bin
    rows = _normalised_rows(result, chosen.params)
    if rows:
        ph = np.concatenate([r[1] for r in rows])
        yn = np.concatenate([r[2] for r in rows])
        w = np.concatenate([r[3] for r in rows])
        edges = np.arange(0.0, 92.0, 2.0)
        idx = np.digitize(ph, edges) - 1
        cen, q16, q50, q84 = [], [], [], []
        for j in range(edges.size - 1):
            m = idx == j
            if w[m].sum() < 20:
                continue
            order = np.argsort(yn[m])
            cw = np.cumsum(w[m][order]) / w[m].sum()
            qs = [yn[m][order][min(np.searchsorted(cw, q), m.sum() - 1)] for q in (0.16, 0.5, 0.84)]
            cen.append(edges[j] + 1.0)
            q16.append(qs[0]); q50.append(qs[1]); q84.append(qs[2])
        if cen:
            ax.fill_between(cen, q16, q84, color="0.75", alpha=0.6, lw=0, label="all θ rows: 16–84 %")
            ax.plot(cen, q50, color="0.45", lw=1.0, label="all θ rows: median")
    ring = _normalised_rows(result, chosen.params, theta_window_deg=(88.0, 92.0))
    for s, ph, yn, _ in sorted(ring, key=lambda r: -r[0].spec.radius_mm):
        ax.plot(ph, yn, "o", ms=3.0, color=colours[s.spec.id], alpha=0.85, mew=0)
    if ring:
        ax.plot([], [], "o", ms=3, color=colours[ring[0][0].spec.id],
                label="ring θ = 88–92°, per sphere\n(colour by radius, as in the θ profiles)")
    x = np.linspace(0.0, 90.0, 181)
    styles = {"gaussian": ("#d62728", "-"), "fresnel": ("#1f77b4", "-")}
    for name, fit in result.falloff_alternatives.items():
        col, _ = styles.get(name, ("k", "-"))
        is_chosen = _is_chosen(fit, chosen)
        ax.plot(x, _shape(np.radians(x), fit.params), color=col, lw=2.0 if is_chosen else 1.2,
                ls="-" if is_chosen else "--", label=("chosen: " if is_chosen else "") + _model_label(name, fit))
    for ch, fit in zip("RGB", chosen.channels if "per_channel" in chosen.params else ()):
        ax.plot(x, _shape(np.radians(x), fit.params), color=CHANNEL_COLOURS[ch], lw=1.0, ls="-.",
                label=f"{ch} on its own (used): " + _model_label(fit.params["model"], fit))
    ax.plot(x, view_falloff(np.radians(x), {"model": "gaussian", "c_deg": PAPER_C_DEG, "a": 0.0}), color="0.2",
            lw=1.0, ls=":", label=f"paper: Gaussian c = {PAPER_C_DEG}°, a = 0")
    ax.axvspan(phi_max, 90, color="0.92", lw=0)
    ax.text(phi_max + 0.8, 0.03, "not used", fontsize=6.5, color="0.4", rotation=90, va="bottom")
    ax.set_xlim(0, 90)
    ax.set_xticks(range(0, 91, 15))
    ax.set_ylim(0, 1.3)
    ax.set_xlabel("φ, normal to camera (°)")
    ax.set_ylabel("V(φ) / V(0): radiance / row amplitude")
    ax.set_title("view falloff: data normalised by each row's fitted amplitude", fontsize=9, y=1.0)
    ax.grid(alpha=0.25, lw=0.5)
    ax.legend(fontsize=6.5, loc="lower left", framealpha=0.85)
    # separability: residual by phi for each model
    for name, fit in result.falloff_alternatives.items():
        col, _ = styles.get(name, ("k", "-"))
        rb = fit.residual_by_phi or []
        if not rb:
            continue
        pp = [r["phi_deg"] for r in rb]
        is_chosen = _is_chosen(fit, chosen)
        axr.plot(pp, [r["rms_log"] for r in rb], color=col, lw=2.0 if is_chosen else 1.2, label=f"{name}: rms")
        axr.plot(pp, [r["mean_log"] for r in rb], color=col, lw=1.0, ls="--", label=f"{name}: mean")
    for ch, fit in zip("RGB", chosen.channels if "per_channel" in chosen.params else ()):
        rb = fit.residual_by_phi or []
        axr.plot([r["phi_deg"] for r in rb], [r["rms_log"] for r in rb], color=CHANNEL_COLOURS[ch], lw=0.8, ls="-.",
                 label=f"{ch} alone: rms")
    axr.axhline(0, color="0.5", lw=0.6)
    axr.set_xlim(0, 90)
    axr.set_xticks(range(0, 91, 15))
    axr.set_xlabel("φ (°)")
    axr.set_ylabel("log(data / model), per 2° bin")
    axr.set_title("separable model P(θ)·V(φ): residual by φ", fontsize=9, y=1.0)
    axr.grid(alpha=0.25, lw=0.5)
    if axr.get_lines():
        axr.legend(fontsize=7, ncols=2)
    return fig


# --------------------------------------------------------------------------- 4. the LUT
def _coverage_figure(result):
    """For each theta: the smallest view angle phi at which it was observed, and how many pixels.

    A single light at 90 deg to the camera sees theta near 0 only at grazing phi: there the phi = 0
    value rests on the view model. A sweep of light angles brings every theta near the normal.
    """
    fig = _figure(10.0, 3.4)
    colours = _radius_colours(result)
    near = result.options.near_normal_deg
    ax = fig.add_axes([0.07, 0.16, 0.42, 0.72])
    ax2 = fig.add_axes([0.57, 0.16, 0.41, 0.72])
    ax.axhspan(near, 90, color="0.92", zorder=0)
    ax.text(2, 87, f"grey: φ > {near:g}°, the φ = 0 value rests on the view model", ha="left",
            va="top", fontsize=7, color="0.35")
    for s in result.spheres:
        p = s.profile
        c = colours[s.spec.id]
        # minimum over 3 neighbouring bins: small spheres leave 1-degree bins empty between quads
        mp = np.where(np.isfinite(p.min_phi_deg), p.min_phi_deg, np.inf)
        mp = np.minimum(np.minimum(mp, np.roll(mp, 1)), np.roll(mp, -1))
        mp = np.where(np.isfinite(mp), mp, np.nan)
        ax.plot(p.theta_deg, mp, color=c, lw=1.2, label=f"{_mpl(s.spec.id)} ({s.light_directions} light dir.)")
        ax2.semilogy(p.theta_deg, np.maximum(p.count, 0.5), color=c, lw=1.0)
    ax.set_xlim(0, 180)
    ax.set_ylim(0, 90)
    ax.set_xlabel("θ (°)")
    ax.set_ylabel("smallest φ observed (°)")
    ax.set_title("coverage: how close to the normal each θ was seen", fontsize=9)
    ax.legend(fontsize=6.5, ncol=1, loc="center left")
    ax2.set_xlim(0, 180)
    ax2.set_xlabel("θ (°)")
    ax2.set_ylabel("pixels per 1° θ bin")
    ax2.set_title("pixels behind each θ", fontsize=9)
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.tick_params(labelsize=7)
    return fig


def _lut_figure(result, built):
    """The LUT (linear, as the texture; log, for the dark side) and its measured / filled / extrapolated mask."""
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm
    from matplotlib.patches import Patch
    from matplotlib.ticker import NullLocator
    lut = built.lut
    v = np.asarray(lut.values, dtype=np.float64)
    kap = np.asarray(lut.kappa_centres_per_mm(), dtype=np.float64)
    th = np.degrees(np.asarray(lut.theta_centres_rad(), dtype=np.float64))
    dk = (kap[1] - kap[0]) if kap.size > 1 else (lut.kappa_max_per_mm - lut.kappa_min_per_mm)
    dt = (th[1] - th[0]) if th.size > 1 else 180.0
    extent = (th[0] - dt / 2, th[-1] + dt / 2, kap[0] - dk / 2, kap[-1] + dk / 2)
    rgb = result.options.channels != "gray"
    fig = _figure(12.5, 3.7)
    axs = fig.subplots(1, 3)
    fig.subplots_adjust(left=0.055, right=0.965, bottom=0.13, top=0.92, wspace=0.3)
    kw = {"extent": extent, "origin": "lower", "aspect": "auto", "interpolation": "nearest"}
    if rgb:
        peak = max(float(v.max()), 1e-12)
        lin = np.clip(v / peak, 0.0, 1.0)
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
        im = axs[0].imshow(srgb, **kw)
        fig.colorbar(im, ax=axs[0], pad=0.01).ax.set_visible(False)      # same panel widths as gray
        axs[0].set_title(f"LUT, R G B (shown sRGB-encoded, / {peak:.3g})", fontsize=9, y=1.0)
        gray = v.mean(axis=2)
    else:
        gray = v[..., 0]
        im = axs[0].imshow(gray, cmap="gray", vmin=0.0, **kw)
        cb = fig.colorbar(im, ax=axs[0], pad=0.01)
        cb.set_label("relative radiance", fontsize=8)
        cb.ax.tick_params(labelsize=7)
        axs[0].set_title("LUT(κ, θ), linear: the texture (Fig. 13)", fontsize=9, y=1.0)
    top = max(float(np.nanmax(gray)), 1e-12)
    im = axs[1].imshow(np.clip(gray, top * 1e-4, None), cmap="viridis", norm=LogNorm(vmin=top * 1e-4, vmax=top), **kw)
    cb = fig.colorbar(im, ax=axs[1], pad=0.01)
    cb.ax.yaxis.set_minor_locator(NullLocator())
    cb.set_label("relative radiance (log)" + (", mean of R G B" if rgb else ""), fontsize=8)
    cb.ax.tick_params(labelsize=7)
    axs[1].set_title("LUT, log scale", fontsize=9, y=1.0)
    mask = np.asarray(built.mask, dtype=np.int64)
    axs[2].imshow(mask, cmap=ListedColormap(MASK_COLOURS), norm=BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], 4), **kw)
    total = max(mask.size, 1)
    axs[2].legend(handles=[Patch(color=c, label=f"{nm}: {100 * np.mean(mask == i):.0f} % of cells")
                           for i, (nm, c) in enumerate(zip(MASK_NAMES, MASK_COLOURS))],
                  fontsize=7, loc="lower center", framealpha=0.9)
    axs[2].set_title(f"mask ({total} cells)", fontsize=9, y=1.0)
    by_k = {round(1.0 / s.spec.radius_mm, 9): _mpl(s.spec.id) for s in result.spheres}
    for ax in axs:
        for k in lut.measured_kappa_per_mm:
            ax.axhline(k, color="w" if ax is not axs[2] else "k", lw=0.5, ls=":", alpha=0.7)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xticks(range(0, 181, 30))
        ax.set_xlabel("θ (°)")
        ax.tick_params(labelsize=7)
    axs[0].set_ylabel("κ = 1/r (1/mm)")
    for k in lut.measured_kappa_per_mm:
        name = by_k.get(round(float(k), 9), f"{1 / k:.0f} mm" if k > 0 else "")
        axs[2].text(extent[1] + 1.5, k, name, fontsize=6, va="center", ha="left", clip_on=False)
    return fig


# --------------------------------------------------------------------------- 4c. how far the LUT can be trusted
#: The budget's terms (``lut.build.BuiltLut.sigma_terms``), in the order shown, with what each is in plain words.
BUDGET_TERMS = {
    "pixel": "pixel noise: the photographs' shot and read noise, averaged over the pixels of each θ bin",
    "view_model_and_fill": "the view model (where a θ was seen only obliquely, its φ = 0 value is inferred) and "
                           "the spline that fills the θ ends no sphere showed",
    "flat_limit": "the flat limit κ = 0: how the flat row's brightness was set",
    "interpolation": "interpolation across κ between the measured spheres (two splines' disagreement)",
}
BUDGET_COLOURS = {"pixel": "#4c72b0", "view_model_and_fill": "#dd8452", "flat_limit": "#8172b3",
                  "interpolation": "#55a868"}
#: Mask classes as ``lut.build.uncertainty_budget`` names them (its ``by_mask`` keys) -> (code, words)
BUDGET_CLASSES = {"measured": (0, "measured"), "view_model": (3, "seen only obliquely (on the view model)"),
                  "filled": (1, "filled"), "extrapolated": (2, "extrapolated")}
#: lut.build.uncertainty_budget's strong cells: value >= this times the row's maximum
STRONG_FRACTION = 0.05
#: bench/bench_mc_accuracy.py (Monte Carlo wax, 640 px): the share of strong cells whose truth lies
#: within 2 lut_sigma, one light at 90 deg and a 5-angle light sweep (the target is 90 %)
MC_WITHIN_2SIGMA_ONE_LIGHT, MC_WITHIN_2SIGMA_SWEEP = 0.26, 0.69
SWEEP_COMMAND, TILE_COMMAND = "acquire plan --light-angles 30 60 90 120 150", "acquire plan --tile 30"
#: a term is said to dominate where it holds at least this share of the variance (sigma^2 / value^2)
DOMINANT_SHARE = 0.5


def trust_budget(built) -> dict | None:
    """The budget as the report shows it, from ``built`` alone (``lut.build.BuiltLut``; nothing recomputed).

    Overall figures are ``built.report["uncertainty"]`` as the build wrote them. Per mask class and
    term, and the shares, come from ``built.sigma_terms`` on the build's own strong cells (value at
    least 5 % of its row's maximum): per class, each term's median sigma / value, and its share of
    the variance, the mean of (sigma_term / value)^2 over the class's strong cells divided by the
    sum over the terms (the terms add in quadrature, so the shares add up to 1).

    Returns None where the build carries no budget (``sigma_terms`` empty or no ``uncertainty``).
    """
    unc = (getattr(built, "report", None) or {}).get("uncertainty")
    terms = getattr(built, "sigma_terms", None) or {}
    if not unc or not terms:
        return None
    v = np.asarray(built.lut.values, dtype=np.float64).mean(axis=2)
    strong = v >= STRONG_FRACTION * np.maximum(v.max(axis=1, keepdims=True), 1e-300)
    mask = np.asarray(built.mask)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        rel = {n: np.where(strong, np.asarray(t, dtype=np.float64).mean(axis=2) / np.maximum(v, 1e-300), np.nan)
               for n, t in terms.items()}
    names = [n for n in BUDGET_TERMS if n in rel] + [n for n in rel if n not in BUDGET_TERMS]
    classes = {}
    for key, (code, _) in BUDGET_CLASSES.items():
        sel = strong & (mask == code)
        if not sel.any():
            continue
        msq = {n: float(np.mean(rel[n][sel] ** 2)) for n in names}
        tot = sum(msq.values())
        classes[key] = {"cells": int(sel.sum()),
                        "median_rel": {n: float(np.median(rel[n][sel])) for n in names},
                        "share": {n: (msq[n] / tot if tot > 0 else 0.0) for n in names},
                        "variance_sum": float(np.sum(sum(rel[n][sel] ** 2 for n in names)))}
    msq = {n: float(np.mean(rel[n][strong] ** 2)) if strong.any() else 0.0 for n in names}
    tot = sum(msq.values())
    all_var = sum(c["variance_sum"] for c in classes.values())
    return {"names": names, "uncertainty": unc, "classes": classes,
            "share": {n: (msq[n] / tot if tot > 0 else 0.0) for n in names},
            "class_variance_share": {k: (c["variance_sum"] / all_var if all_var > 0 else 0.0)
                                     for k, c in classes.items()},
            "strong": strong, "total_rel": np.sqrt(sum(r ** 2 for r in rel.values())),
            "interp_var_by_row": (np.nansum(rel["interpolation"] ** 2, axis=1) if "interpolation" in rel
                                  else np.zeros(v.shape[0]))}


def _pct(x, fmt: str = ".3g") -> str:
    """A relative figure as a percentage (``0.0123`` -> ``1.23 %``); a dash where there is none."""
    if x is None:
        return "—"
    xf = float(x)
    return f"{100 * xf:{fmt}} %" if math.isfinite(xf) else "—"


def _trust_figure(result, built, budget):
    """(a) sigma / value over the LUT, strong cells only (the LUT image's axes); (b) each term's share
    of the variance per mask class, a stacked bar each."""
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Patch
    from matplotlib.ticker import NullLocator
    lut = built.lut
    kap = np.asarray(lut.kappa_centres_per_mm(), dtype=np.float64)
    th = np.degrees(np.asarray(lut.theta_centres_rad(), dtype=np.float64))
    dk = (kap[1] - kap[0]) if kap.size > 1 else (lut.kappa_max_per_mm - lut.kappa_min_per_mm)
    dt = (th[1] - th[0]) if th.size > 1 else 180.0
    extent = (th[0] - dt / 2, th[-1] + dt / 2, kap[0] - dk / 2, kap[-1] + dk / 2)
    fig = _figure(12.5, 3.7)
    ax = fig.add_axes((0.055, 0.13, 0.46, 0.79))
    cax = fig.add_axes((0.525, 0.13, 0.012, 0.79))
    axb = fig.add_axes((0.72, 0.13, 0.265, 0.6))
    rel = np.where(budget["strong"], budget["total_rel"], np.nan)
    fin = rel[np.isfinite(rel) & (rel > 0)]
    lo, hi = (float(np.percentile(fin, 1)), float(fin.max())) if fin.size else (1e-4, 1e-2)
    lo = min(max(lo, 1e-5), hi / 1.01) if hi > 0 else 1e-5
    ax.set_facecolor("0.85")
    norm = LogNorm(vmin=100 * lo, vmax=100 * max(hi, lo * 1.01))
    im = ax.imshow(100 * np.clip(rel, lo, None), cmap="magma_r", norm=norm, extent=extent, origin="lower",
                   aspect="auto", interpolation="nearest")
    cb = fig.colorbar(im, cax=cax)
    ticks = [t for t in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100) if 100 * lo <= t <= 100 * hi]
    if ticks:
        cb.set_ticks(ticks, labels=[f"{t:g}" for t in ticks])
        cb.ax.yaxis.set_minor_locator(NullLocator())
    cb.set_label("σ / value (%)", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    for k in lut.measured_kappa_per_mm:
        ax.axhline(k, color="k", lw=0.5, ls=":", alpha=0.6)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xticks(range(0, 181, 30))
    ax.set_xlabel("θ (°)")
    ax.set_ylabel("κ = 1/r (1/mm)")
    ax.tick_params(labelsize=7)
    ax.set_title(f"total relative uncertainty σ / value (grey: value < {100 * STRONG_FRACTION:g} % of its row's "
                 "maximum)", fontsize=9, y=1.0)
    keys = [k for k in BUDGET_CLASSES if k in budget["classes"]]
    labels = [f"{BUDGET_CLASSES[k][1].replace(' (on the view model)', chr(10) + '(on the view model)')}\n"
              f"{budget['classes'][k]['cells']} cells" for k in keys]
    left = np.zeros(len(keys))
    for n in budget["names"]:
        w = np.array([budget["classes"][k]["share"][n] for k in keys])
        axb.barh(range(len(keys)), 100 * w, left=100 * left, color=BUDGET_COLOURS.get(n, "0.5"), height=0.6)
        left += w
    axb.set_yticks(range(len(keys)))
    axb.set_yticklabels(labels, fontsize=7)
    axb.invert_yaxis()
    axb.set_xlim(0, 100)
    axb.set_xlabel("share of the variance (σ² / value²), %", fontsize=8)
    axb.tick_params(labelsize=7)
    axb.grid(axis="x", alpha=0.3, lw=0.5)
    axb.legend(handles=[Patch(color=BUDGET_COLOURS.get(n, "0.5"), label=n.replace("_", " ")) for n in budget["names"]],
               fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=2, frameon=False)
    axb.set_title("which term the uncertainty comes from", fontsize=9, y=1.2)
    return fig


def _trust_advice(result, built, budget) -> tuple[list[Markup], list[tuple[str, Markup]]]:
    """(what the numbers say, [(kind, what would tighten it)]), every sentence derived from ``budget``,
    the flat limit of ``built.report`` and the session (light directions, exposures); values escaped."""
    unc = budget["uncertainty"]
    tot = (unc.get("terms") or {}).get("total") or {}
    classes, share, cvs = budget["classes"], budget["share"], budget["class_variance_share"]
    flat = (built.report or {}).get("flat_limit") or {}
    one_light = all(int(getattr(s, "light_directions", 1)) <= 1 for s in result.spheres)
    n_strong = int(unc.get("strong_cells", 0))
    said, advice = [], []
    said.append(Markup("Over the {} strong cells (value at least {} % of its row's maximum) the stated relative "
                       "uncertainty (1 σ) is <b>{}</b> at the median; 90 % of them are within <b>{}</b>.").format(
        n_strong, f"{100 * STRONG_FRACTION:g}", _pct(tot.get("median_rel")), _pct(tot.get("p90_rel"))))
    if cvs:
        worst = max(cvs, key=cvs.get)
        c = classes[worst]
        said.append(Markup("Most of it ({} of the variance) sits in the <b>{}</b> cells ({} cells, median {}).").format(
            _pct(cvs[worst], ".0f"), BUDGET_CLASSES[worst][1], c["cells"],
            _pct((unc.get("by_mask") or {}).get(worst, {}).get("median_rel"))))
    if share:
        top = max(share, key=share.get)
        said.append(Markup("The largest term is <b>{}</b>, {} of the variance over the strong cells.").format(
            top.replace("_", " "), _pct(share[top], ".0f")))
    vm = classes.get("view_model")
    vm_frac = vm["cells"] / n_strong if vm and n_strong else 0.0
    if one_light:
        said.append(Markup('<b class="bad">Not in the budget:</b> this session has one light direction, so {} of the '
                           "strong cells ({} cells) rest on the view model, and the view model's tilt part (the view "
                           "leaning towards or away from the light, not a function of φ alone; it darkens the back of "
                           "small spheres by up to 20–25 % seen obliquely) cannot be measured with one light and is "
                           "not in σ. Cells on the view model may be off by more than stated: on Monte Carlo wax "
                           "(bench/bench_mc_accuracy.py) the truth lay within 2 σ in only {} of the strong cells "
                           "with one light, and {} with a 5-angle sweep (the aim is 90 %).").format(
            _pct(vm_frac, ".0f"), vm["cells"] if vm else 0, _pct(MC_WITHIN_2SIGMA_ONE_LIGHT, ".0f"),
            _pct(MC_WITHIN_2SIGMA_SWEEP, ".0f")))
    else:
        said.append(Markup("This session has a light-angle sweep, so the view model's tilt part is measured. Even so, "
                           "on Monte Carlo wax (bench/bench_mc_accuracy.py) the truth lay within 2 σ in {} of the strong "
                           "cells with a 5-angle sweep (the aim is 90 %): read σ as a lower bound.").format(
            _pct(MC_WITHIN_2SIGMA_SWEEP, ".0f")))
    # what would tighten it, in the order of what it would gain
    if one_light and vm:
        most = cvs and max(cvs, key=cvs.get) == "view_model"
        advice.append(("sweep", Markup("<b>A light-angle sweep</b> (<code>{}</code>): {} of the strong cells were "
                                       "seen only obliquely{}; a sweep sees every θ near the normal and measures the "
                                       "view model's tilt part that this budget leaves out.").format(
            SWEEP_COMMAND, _pct(vm_frac, ".0f"),
            Markup(" and hold most of the stated uncertainty") if most else "")))
    method = str(flat.get("method", "?"))
    if method == "measured":
        said.append(Markup("The flat limit κ = 0 was measured on a flat tile of the material: its uncertainty is "
                           "that row's own (pixels and view model), not a guess from the spheres."))
    else:
        srel = np.atleast_1d(np.asarray(flat.get("sigma_rel", [math.nan]), dtype=np.float64))
        how = {"trend": "from the trend of the spheres' total brightness across κ",
               "energy": "from the flattest sphere's total brightness, which reads high on real media"}.get(method)
        advice.append(("tile", Markup("<b>A flat tile of the material</b> (<code>{}</code>): κ = 0 was set {} "
                                      "(± {}); a tile measures that row instead.").format(
            TILE_COMMAND, how or Markup("by <b>{}</b>").format(method),
            _pct(float(np.max(srel)) if srel.size else None))))
    if share.get("pixel", 0.0) >= DOMINANT_SHARE:
        exps = sorted({float(s.exposure_s) for s in result.session.shots
                       if getattr(s, "kind", "light") == "light" and getattr(s, "exposure_s", None)})
        now = ", ".join(f"{e:g}" for e in exps) or "?"
        longer = " ".join(f"{e:g}" for e in ([exps[-1], 4 * exps[-1], 16 * exps[-1]] if exps else [0.25, 1, 4]))
        advice.append(("exposure", Markup("<b>Longer exposures or a bracket</b> (<code>acquire plan --exposures {}"
                                          "</code>; now {} s): pixel noise holds {} of the variance.").format(
            longer, now, _pct(share["pixel"], ".0f"))))
    if share.get("interpolation", 0.0) >= DOMINANT_SHARE:
        k = np.sort(np.asarray(built.lut.measured_kappa_per_mm, dtype=np.float64))
        k = np.concatenate([[0.0], k]) if k.size and k[0] > 0 else k
        t = budget["interp_var_by_row"]
        if k.size >= 2 and np.nansum(t) > 0:
            # the gap between two knots that holds the most interpolation variance
            kap = np.asarray(built.lut.kappa_centres_per_mm(), dtype=np.float64)
            gap = np.clip(np.searchsorted(k, kap, side="right") - 1, 0, k.size - 2)
            i = int(np.argmax([np.nansum(t[gap == g]) for g in range(k.size - 1)]))
            r_mid = 2.0 / (k[i] + k[i + 1])
            advice.append(("sphere", Markup("<b>Another sphere</b> of about r = {} mm (κ midway between {} and {} /mm, "
                                            "the gap where the interpolation across κ, {} of the variance, is "
                                            "largest){}.").format(
                f"{r_mid:.0f}", f"{k[i]:.4f}", f"{k[i + 1]:.4f}", _pct(share["interpolation"], ".0f"),
                Markup(": the gap next to the flat limit, where two splines through the same rows disagree most")
                if k[i] == 0.0 else "")))
    ext = classes.get("extrapolated")
    if ext and cvs.get("extrapolated", 0.0) >= 0.25:
        small = min(result.spheres, key=lambda s: s.spec.radius_mm)
        advice.append(("smaller", Markup("<b>A smaller sphere</b> than {} (r = {} mm): the {} extrapolated cells above "
                                         "it hold {} of the variance.").format(
            small.spec.id, f"{small.spec.radius_mm:g}", ext["cells"], _pct(cvs["extrapolated"], ".0f"))))
    return said, advice


def trust_section(result, built, figs: dict[str, bytes]) -> str:
    """The report's section "How far the LUT can be trusted" (HTML text, every value escaped)."""
    budget = trust_budget(built)
    head = '<h2 id="trust">How far the LUT can be trusted</h2>'
    if budget is None:
        return head + '<p class="note">This LUT build carries no uncertainty budget.</p>'
    unc = budget["uncertainty"]
    said, advice = _trust_advice(result, built, budget)
    keys = [k for k in BUDGET_CLASSES if k in budget["classes"]]
    by_mask = unc.get("by_mask") or {}
    header = (["term", "what it is", "median σ / value", "90th percentile"]
              + [f"median: {BUDGET_CLASSES[k][1]}" for k in keys])
    rows = []
    for n in budget["names"]:
        st = (unc.get("terms") or {}).get(n) or {}
        rows.append([_e(n), _e(BUDGET_TERMS.get(n, "—")), _pct(st.get("median_rel")), _pct(st.get("p90_rel"))]
                    + [_pct(budget["classes"][k]["median_rel"][n]) for k in keys])
    st = (unc.get("terms") or {}).get("total") or {}
    rows.append([Markup("<b>total</b>"), _e("root sum of squares of the terms (lut_sigma.exr)"),
                 _pct(st.get("median_rel")), _pct(st.get("p90_rel"))]
                + [_pct(by_mask.get(k, {}).get("median_rel")) for k in keys])
    rows.append(["cells", _e("strong cells (value ≥ 5 % of its row's maximum)"),
                 _e(unc.get("strong_cells", "—")), ""]
                + [_e(budget["classes"][k]["cells"]) for k in keys])
    flat = (built.report or {}).get("flat_limit") or {}
    alts = flat.get("alternatives_rel") or {}
    alt_text = ", ".join(f"{n}: {', '.join(_num(x, '.4f') for x in np.atleast_1d(a))}" for n, a in alts.items())
    frows = [["how κ = 0 was set", _e(flat.get("method", "—"))],
             ["checked against", _e(flat.get("checked_against") or "—")],
             ["relative uncertainty of the flat row",
              _e(", ".join(_pct(x) for x in np.atleast_1d(flat.get("sigma_rel", []))) or "—")],
             ["the estimates, relative to the one used", _e(alt_text or "—")]]
    out = [head, '<p class="note">Every LUT cell carries a standard uncertainty σ (lut_sigma.exr), the root sum of '
           'squares of the terms in the table below (figures: σ / value over the strong cells, per mask class as in the '
           'LUT\'s mask). The figure: left, σ / value over the LUT (the LUT image\'s axes); right, each term\'s '
           'share of σ² per class.</p>',
           str(_template().module.trust(said, advice)),
           _img(figs["trust"], "relative uncertainty map and budget shares"),
           '<div id="trust-budget">' + _table(header, rows, left=2) + "</div>",
           '<div id="trust-flat">' + _table(["flat limit (κ = 0)", "value"], frows, left=1) + "</div>"]
    return "".join(out)


# --------------------------------------------------------------------------- 5. beta
def _beta_rows(result):
    rows = []
    for s in sorted(result.spheres, key=lambda s: -s.spec.radius_mm):
        paper = PAPER_TABLE1.get(float(s.spec.radius_mm))
        rows.append({"id": s.spec.id, "radius_mm": s.spec.radius_mm, "distance_mm": s.fit.distance_mm,
                     "nominal_mm": getattr(s.spec, "nominal_distance_mm", None),
                     "beta_fit_deg": _deg(s.fit.beta_rad), "beta_app_deg": _deg(s.beta_apparent_rad),
                     "paper_alpha_cm": paper[0] if paper else None, "paper_beta_deg": paper[1] if paper else None,
                     "theta_measured_deg": s.theta_measured_deg})
    return rows


def _beta_figure(result):
    rows = _beta_rows(result)
    fig = _figure(4.4, 3.1)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.14, right=0.98, bottom=0.15, top=0.91)
    r = np.linspace(10, 55, 50)
    ax.plot([p for p in PAPER_TABLE1], [b for _, b in PAPER_TABLE1.values()], "s", mfc="none", color="0.3",
            ms=6, label="paper, Table 1")
    ax.plot(r, np.degrees(np.arcsin(r / 300.0)), color="0.6", lw=0.8, ls=":", label="asin(r / 300 mm), nominal")
    ax.plot([x["radius_mm"] for x in rows], [x["beta_fit_deg"] for x in rows], "o", color="#1f77b4", ms=4,
            label="asin(r / d), fitted d")
    ax.plot([x["radius_mm"] for x in rows], [x["beta_app_deg"] for x in rows], "x", color="#d62728", ms=5,
            label="apparent size, atan(a / f)")
    ax.set_xlabel("sphere radius r (mm)")
    ax.set_ylabel("β (°)")
    ax.set_title("β: the sphere's half-angle at the camera", fontsize=9, y=1.0)
    ax.grid(alpha=0.25, lw=0.5)
    ax.legend(fontsize=7)
    return fig


# --------------------------------------------------------------------------- HTML
CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1280px;
 padding:0 18px 40px;color:#222;background:#fff}
h1{font-size:1.5em;margin:18px 0 4px}
h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:3px;margin-top:30px}
p.note{color:#555;font-size:.9em;max-width:960px;margin:4px 0 10px}
nav a{margin-right:14px} .strip{display:flex;gap:12px;flex-wrap:wrap;margin:10px 0}
.badge{padding:6px 10px;border-radius:6px;background:#f2f2f2;font-size:.92em}
.badge.warn{background:#fde2c8;color:#7a3600} .badge.ok{background:#d9f2dc;color:#1b5e20}
.cards{display:flex;flex-wrap:wrap;gap:10px} .card{border:1px solid #ddd;border-radius:6px;padding:6px;max-width:300px}
.card img{max-width:100%;display:block} .card .w{font-size:.8em;margin:4px 2px;overflow-wrap:anywhere}
.key span{font-weight:600} .ok{color:#1b7837} .bad{color:#b35806}
img.fig{max-width:100%;display:block;margin:6px 0}
table{border-collapse:collapse;font-size:.88em;margin:6px 0 12px}
th,td{border:1px solid #ddd;padding:3px 7px;text-align:right}
th{background:#f5f5f5} td.l,th.l{text-align:left} tr.chosen td{background:#eef6ff;font-weight:600}
ul.warn li{margin:3px 0;color:#7a3600} code{font-size:.92em}
.flex{display:flex;gap:18px;flex-wrap:wrap;align-items:flex-start}
"""


def _e(x) -> Markup:
    """``x`` as HTML text: escaped (``<``, ``&``, quotes), unless it is already :class:`Markup`."""
    return escape(x)


def _mpl(text) -> str:
    """A sphere id or other session text for a matplotlib label: ``$`` would start mathtext."""
    return str(text).replace("$", r"\$")


def _img(png: bytes, alt: str, cls: str = "fig") -> str:
    """An ``<img>`` with the PNG inline, as HTML text (``alt`` escaped). A plain str, so that adding
    literal HTML to it does not escape that (``Markup + str`` would)."""
    return str(Markup('<img class="{}" alt="{}" src="data:image/png;base64,{}">').format(
        cls, alt, base64.b64encode(png).decode("ascii")))


def _num(x, fmt: str = ".2f", none: str = "—") -> str:
    if x is None:
        return none
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return _e(x)
    return format(xf, fmt) if math.isfinite(xf) else none


def _table(header: list[str], rows: list[list[str]], *, left: int = 1, row_class=None) -> str:
    """A table from the ``table`` macro of the report template: every header and cell is escaped
    unless it is :class:`Markup` (HTML this module built, its inserted values escaped). Returned as
    HTML text, a plain str (``str + Markup`` would escape the str)."""
    return str(_template().module.table(header, rows, left, row_class or [""] * len(rows)))


def _all_warnings(result) -> tuple[list[str], dict[str, list[str]]]:
    """(warnings not attributed to a sphere, {sphere id: its warnings}); duplicates removed, order kept."""
    per = {s.spec.id: list(dict.fromkeys(s.warnings)) for s in result.spheres}
    attributed = {w for ws in per.values() for w in ws}
    session = [w for w in dict.fromkeys(result.warnings) if w not in attributed]
    return session, per


def _pm(value, stderr) -> str:
    """``value ± stderr`` with the value rounded to the error's second significant digit."""
    v = float(value)
    if stderr is None or not math.isfinite(float(stderr)) or float(stderr) <= 0 or not math.isfinite(v):
        return _num(v, ".4g") + ("" if stderr is None else f" ± {_num(stderr, '.2g')}")
    se = float(stderr)
    dec = max(0, 1 - math.floor(math.log10(se)))
    return f"{v:.{dec}f} ± {se:.{dec}f}"


def _param_text(fit) -> Markup:
    parts = [Markup("{} = {}").format(k, _pm(v, fit.stderr.get(f"{k}_stderr"))) for k, v in fit.params.items()
             if k not in ("model", "per_channel")]
    return Markup(", ").join(parts) or Markup("—")


def _is_chosen(fit, chosen) -> bool:
    """``fit`` (an alternative) is the chosen model, whether or not that went per channel."""
    shared = {k: v for k, v in chosen.params.items() if k != "per_channel"}
    return fit is chosen or fit.params == shared


def _html_page(result, built, figs: dict[str, bytes]) -> str:
    from core import SOFTWARE
    session_w, per = _all_warnings(result)
    n_warn = len(session_w) + sum(len(v) for v in per.values())
    opts = result.options
    chosen = result.falloff
    chosen_name = chosen.params.get("model", "?")
    sess = result.session
    out = []
    out.append(str(_template().module.strip(
        n_warn, chosen_name, _param_text(chosen), "per_channel" in chosen.params, _num(chosen.rms_log, ".4f"),
        built.lut.width, built.lut.height, _num(built.lut.kappa_min_per_mm, "g"), _num(built.lut.kappa_max_per_mm, "g"),
        built.report.get("method", "?"))))
    out.append('<nav><a href="#spheres">Spheres</a><a href="#profiles">θ profiles</a>'
               '<a href="#falloff">View falloff</a><a href="#lut">LUT</a><a href="#trust">Trust</a><a href="#beta">β (Table 1)</a>'
               '<a href="#qa">QA flags</a><a href="#settings">Settings</a></nav>')

    # 1. spheres
    phi_max = float(getattr(opts, "phi_max_deg", 80.0))
    out.append('<h2 id="spheres">Spheres: silhouette fit and angles</h2><p class="note key">Each sphere\'s shot '
               '(half resolution; log scale from twice the background noise to the brightest pixel) with the '
               f'<span style="color:{SILHOUETTE_COLOUR}">fitted silhouette</span> through the detected '
               f'<span style="color:#b8a600">edge points</span>. <span style="color:{ISO_THETA}">θ</span>: the '
               'angle between the surface normal and the direction to the light, every 30° (thick: the '
               f'terminator, θ = 90°). <span style="color:#1a9ac0">φ</span>: the angle between the normal and '
               f'the view ray, at 20°, 40°, 60° and, dashed, φ max = {phi_max:g}° (pixels beyond it are not '
               'used). The lines come from the fitted 3D sphere and the camera model: where they sit on the '
               'picture is the geometry check.</p><div class="cards">')
    out.append(str(_template().module.sphere_cards(
        [(s.spec.id, Markup(_img(figs[f"sphere_{s.spec.id}"], f"sphere {s.spec.id}", cls="sphere")), per[s.spec.id])
         for s in result.spheres])))
    out.append("</div>")

    # 2. profiles
    out.append('<h2 id="profiles">θ profiles</h2><p class="note">Brightness against θ. <b>Raw</b> is the mean over '
               'all view angles, as photographed: it peaks near θ = 30° because the lit side is seen at grazing '
               'angles (paper Fig. 6). <b>Corrected</b> divides every (θ, φ) bin by the fitted view falloff '
               'V(φ), as if seen along the normal (Figs. 9, 10); the unmeasured ends are filled by a Catmull-Rom '
               'spline with mirrored end knots (Fig. 12). Units: the LUT\'s, where a flat Lambertian surface of '
               'the same albedo at θ = 0 is 1; all spheres share one scale.</p>')
    out.append(_img(figs["profiles_overview"], "theta profiles, all spheres"))
    out.append('<p class="note">Per sphere; the band is ± 1 standard error (pixel statistics propagated through '
               'the correction and the fill). Grey: θ outside the measured range; dotted: the geometric limits '
               'β and 180° − β (paper eq. 2).</p>')
    out.append(_img(figs["profiles_spheres"], "theta profiles per sphere"))

    # 3. falloff
    out.append('<h2 id="falloff">View falloff V(φ)</h2><p class="note">Left: brightness against φ, each (sphere, θ) '
               'row divided by its own fitted amplitude; dots are the paper\'s ring at θ = 90° (Fig. 7), the '
               'grey band all rows the fit used; lines are the fitted models and the paper\'s Gaussian (Fig. 8). '
               'Right: how far the separable model P(θ)·V(φ) misses, by φ (rms and mean of log(data / model)); '
               'a mean drifting from 0 means the falloff is not a function of φ alone.</p>')
    out.append(_img(figs["falloff"], "view falloff"))
    out.append(_view_model_table(result))
    out.append(_channel_falloff_table(result))

    # 3b. coverage
    near = result.options.near_normal_deg
    rows = [[s.spec.id, f"{s.spec.radius_mm:g}", str(s.light_directions),
             f"{100 * s.profile.modelled.sum() / max(int(s.profile.measured.sum()), 1):.0f} %"] for s in result.spheres]
    total = sum(int(s.profile.modelled.sum()) for s in result.spheres)
    meas = max(sum(int(s.profile.measured.sum()) for s in result.spheres), 1)
    out.append('<h2 id="coverage">Coverage: what was seen near the normal</h2><p class="note">The LUT holds '
               'brightness seen along the normal (φ = 0). Where a θ was only seen obliquely, that value comes from '
               'the view model. With one light at 90° to the camera the lit pole is only ever seen at grazing '
               f'angles; a sweep of light angles fixes that. <b>{100 * total / meas:.0f} % of the measured θ bins '
               f'rest on the view model</b> (smallest φ above {near:g}°).</p>')
    out.append(_img(figs["coverage"], "coverage: smallest phi per theta"))
    out.append(_table(["sphere", "r mm", "light directions", "θ on the view model"], rows))

    # 4. LUT
    rep = built.report
    out.append('<h2 id="lut">The LUT</h2><p class="note">Rows κ = 1/r from 0 (flat, the max(cos θ, 0) anchor) to '
               f'{_num(built.lut.kappa_max_per_mm, "g")} /mm, columns θ 0–180°. Dotted: the measured spheres\' '
               'curvatures. <b>Measured</b>: between two measured rows, inside both measured θ ranges; '
               '<b>filled</b>: resting on a θ fill or on the flat anchor; <b>extrapolated</b>: above the most '
               'curved sphere (that sphere\'s row held).</p>')
    out.append(_img(figs["lut"], "LUT image and mask"))
    sig = np.asarray(built.sigma, dtype=np.float64)
    vals = np.asarray(built.lut.values, dtype=np.float64)
    mask = np.asarray(built.mask)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = sig / np.maximum(vals, 1e-12)
    meas_rel = rel[(mask == 0)[..., None].repeat(rel.shape[2], axis=2) & (vals > 0.05)]
    out.append(_table(["LUT build", "value"], [
        ["interpolation across κ", _e(rep.get("method", "?"))],
        ["size (θ columns × κ rows)", f"{built.lut.width} × {built.lut.height}"],
        ["measured κ (1/mm)", ", ".join(_num(k, ".4f") for k in built.lut.measured_kappa_per_mm)],
        ["flat-anchor amplitude (DN/s)", ", ".join(_num(a, ".5g") for a in np.atleast_1d(built.anchor_amplitude))],
        ["cells clamped from negative", _e(rep.get("clamped_negative_cells", "—"))
         + f" (largest {_num(rep.get('max_negative_clamped'), '.2g')})"],
        ["extrapolated rows", _e(rep.get("extrapolated_rows", "—"))],
        ["median σ / value, measured cells with value > 0.05",
         f"{_num(100 * np.median(meas_rel), '.2g')} %" if meas_rel.size else "—"],
        ["notes", _e("; ".join(rep.get("notes", [])) or "—")],
    ], left=1))

    # 4c. how far the LUT can be trusted
    out.append(trust_section(result, built, figs))

    # 5. beta
    out.append('<h2 id="beta">β per sphere (Table 1)</h2><p class="note">β is the half-angle the sphere subtends '
               'at the camera; only β ≤ θ ≤ 180° − β is measurable (paper eq. 2). '
               '<b>From the fitted distance</b>: β = asin(r / d), d from the camera\'s centre of projection to '
               'the fitted sphere centre. <b>From the apparent size</b>: β = atan(a / f), a the silhouette\'s '
               'semi-major axis and f the focal length in pixels (the image-plane version of the paper\'s '
               'graph-paper reading). The paper\'s Table 1 '
               'values stand beside the spheres of its radii.</p><div class="flex">')
    rows = []
    for x in _beta_rows(result):
        pb = x["paper_beta_deg"]
        lo, hi = x["theta_measured_deg"]
        rows.append([_e(x["id"]), _num(x["radius_mm"], "g"), _num(x["nominal_mm"], "g"), _num(x["distance_mm"], ".1f"),
                     _num(x["beta_fit_deg"], ".2f"), _num(x["beta_app_deg"], ".2f"),
                     _num(x["paper_alpha_cm"], "g"), _num(pb, ".2f"),
                     _num(None if pb is None else x["beta_fit_deg"] - pb, "+.2f"),
                     f"{_num(x['beta_fit_deg'], '.1f')}–{_num(180 - x['beta_fit_deg'], '.1f')}",
                     f"{_num(lo, '.0f')}–{_num(hi, '.0f')}"])
    out.append(_table(["sphere", "r (mm)", "d nominal (mm)", "d fitted (mm)", "β fitted d (°)", "β apparent (°)",
                       "paper α (cm)", "paper β (°)", "β fitted − paper (°)", "measurable θ (°)",
                       "measured θ (°)"], rows))
    out.append(_img(figs["beta"], "beta against radius") + "</div>")

    # 6. QA
    out.append('<h2 id="qa">QA flags</h2>')
    if n_warn == 0:
        out.append('<p class="ok">✓ No warnings: every check passed.</p>')
    out.append(str(_template().module.warnings(session_w, [(sid, w) for sid, ws in per.items() for w in ws])))
    out.append('<p class="note">The numbers the checks look at, per sphere:</p>')
    qa = []
    for s in result.spheres:
        f = s.fit
        nb = getattr(s.profile, "count", None)
        meas = getattr(s.profile, "measured", None)
        min_n = int(np.min(nb[meas])) if nb is not None and meas is not None and np.any(meas) else None
        ws = per[s.spec.id]
        qa.append([_e(s.spec.id), _num(f.rms_px, ".3f"), _num(getattr(f, "arc_fraction", None), ".2f"),
                   _e(len(np.asarray(f.edge_points_px).reshape(-1, 2))),
                   _e(s.pixels_used if getattr(s, "pixel_stride", 1) == 1
                      else f"{s.pixels_used} (1 in {s.pixel_stride}x{s.pixel_stride})"),
                   _num(min_n, ".0f"), _e(len(s.shots)),
                   Markup('<span class="bad">{}</span>').format(len(ws)) if ws else Markup('<span class="ok">0</span>')])
    out.append(_table(["sphere", "silhouette rms (px)", "arc fraction", "edge points", "quads used",
                       "fewest pixels in a measured θ bin", "shots", "warnings"], qa))

    # 7. settings
    out.append('<h2 id="settings">Settings</h2><div class="flex">')
    orows = [[_e(k), _e(v)] for k, v in vars(opts).items()]
    out.append(_table(["option", "value"], orows, left=2))
    cam = result.camera
    ld = result.session.light.direction
    out.append(_table(["session", "value"], [
        ["name", _e(sess.name)], ["material", _e(sess.material)],
        ["light direction (camera frame, towards the light)", _e(", ".join(f"{v:.4g}" for v in ld))],
        ["camera image (px)", f"{cam.width_px} × {cam.height_px}"],
        ["focal length (px)", _num(cam.focal_px, ".2f")],
        ["principal point (px)", f"{cam.cx:.2f}, {cam.cy:.2f}"],
        ["view model chosen", _e(chosen_name)
         + (" (auto: smaller residual)" if getattr(opts, "view_model", "") == "auto" else " (as asked)")],
        ["warnings", _e(n_warn)],
    ], left=2))
    out.append("</div>")
    out.append(_view_model_table(result, title=False))
    body = Markup("\n").join(Markup(x) for x in out)      # fragments built here, their values escaped
    return str(_template().module.page(sess.name, sess.material, len(result.spheres), opts.channels, SOFTWARE,
                                       Markup(CSS), body)) + "\n"


@functools.cache
def _template():
    """The report's Jinja2 template (package data ``calibrate/templates/report.html.j2``), autoescaping."""
    import jinja2
    env = jinja2.Environment(loader=jinja2.PackageLoader("calibrate", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=False)
    return env.get_template("report.html.j2")


def _channel_falloff_table(result) -> str:
    """The chosen model fitted to R, G and B on their own, and whether the correction used them."""
    from calibrate.profiles import PER_CHANNEL_MIN_SIGMA, RGB, channel_spread_sigma

    chosen = result.falloff
    if not chosen.channels:
        return ""
    spread = channel_spread_sigma(chosen)
    worst = max(spread.values(), default=0.0)
    used = "per_channel" in chosen.params
    verdict = (f"<b>used</b>: the channels differ by up to {worst:.1f} standard errors (more than "
               f"{PER_CHANNEL_MIN_SIGMA:g}), so each channel is divided by its own V(φ), and the LUT's shader "
               "snippets carry one V per channel" if used else
               (f"<b>not used</b>: the channels differ by up to {worst:.1f} standard errors (limit "
                f"{PER_CHANNEL_MIN_SIGMA:g}, and every channel's fit clean), so the channel-averaged fit "
                "corrects all three" if result.options.per_channel_falloff else
                f"<b>not used</b> (the default; --per-channel-falloff uses them beyond {PER_CHANNEL_MIN_SIGMA:g} "
                "standard errors): on simulated waxes the per-channel fits differ mostly by the fit's own bias, "
                "and correcting with them made the rows no closer to the truth"))
    rows, cls = [], []
    for name, fit in [("R, G, B averaged", chosen)] + list(zip(RGB, chosen.channels)):
        rb = fit.residual_by_phi or []
        rows.append([_e(name), _param_text(fit), _num(fit.rms_log, ".4f"),
                     _num(max((r["rms_log"] for r in rb), default=None), ".4f"),
                     _num(max((abs(r["mean_log"]) for r in rb), default=None), ".4f"),
                     _e(fit.n_rows), _e(fit.n_bins), _e("; ".join(fit.warnings + fit.at_bounds) or "—")])
        cls.append("chosen" if (name in RGB) == used else "")
    spread_text = ", ".join(f"{_e(k)} {v:.1f}" for k, v in spread.items()) or "—"
    return (f'<p class="note" id="falloff-channels">The {_e(chosen.params.get("model", "?"))} model fitted to each '
            f"channel on its own ({verdict}). Largest difference between two channels, in standard errors: "
            f"{spread_text}.</p>"
            + _table(["channel", "parameters ± standard error", "rms log residual", "worst rms by φ",
                      "worst |mean| by φ", "rows", "bins", "notes"], rows, row_class=cls))


def _view_model_table(result, *, title: bool = True) -> str:
    chosen = result.falloff
    rows, cls = [], []
    for name, fit in result.falloff_alternatives.items():
        is_chosen = _is_chosen(fit, chosen)
        rows.append([_e(name) + (" ✓ chosen" if is_chosen else ""), _param_text(fit), _num(fit.rms_log, ".4f"),
                     _num(max((r["rms_log"] for r in fit.residual_by_phi), default=None), ".4f"),
                     _num(max((abs(r["mean_log"]) for r in fit.residual_by_phi), default=None), ".4f"),
                     _e(fit.n_rows), _e(fit.n_bins)])
        cls.append("chosen" if is_chosen else "")
    rows.append(["paper (section 3.3)", f"c_deg = {PAPER_C_DEG}, a = 0", "—", "—", "—", "—", "—"])
    cls.append("")
    t = _table(["view model", "parameters ± standard error", "rms log residual", "worst rms by φ",
                "worst |mean| by φ", "rows", "bins"], rows, row_class=cls)
    return t if title else "<p class=\"note\">View-model fits:</p>" + t
