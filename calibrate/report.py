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

The page is rendered from the Jinja2 templates ``calibrate/templates/*.j2`` (``report.html.j2``, one
include per section, shared macros in ``_macros.j2``), autoescaped: all of its HTML and prose is there.
This module prepares their data, plain numbers and strings (:func:`report_context`, one dict per section:
``falloff_data``, ``coverage_data``, ``lut_data``, ``trust_data``, ``qa_data``, ``settings_data``), and
draws the figures. The figures draw the numbers calibrate computed: the iso-lines are the angles it gave
the sampled quads (``SphereResult.angle_map``), the falloff's data the bins its fit used over each row's
fitted P(theta) (``FalloffFit.fitted_bins``). Warnings are shown by their text (``str()`` of a record).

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

from core import SOFTWARE
from core.falloff import PAPER_C_DEG          # paper section 3.3: y = a + exp(-phi^2 / c^2), a = 0
from core.fileio import write_text_atomic
from core.stats import MAD_SIGMA
from calibrate.profiles import PER_CHANNEL_MIN_SIGMA, RGB, channel_spread_sigma, view_falloff
from calibrate.qa import GEOMETRY_TOLERANCE_MM

# Paper Table 1: radius_mm -> (apparent diameter alpha on the graph paper, cm; beta, deg)
PAPER_TABLE1 = {50.0: (13.3, 8.79), 45.0: (12.3, 8.14), 40.0: (11.0, 7.29), 35.0: (9.53, 6.32),
                30.0: (8.15, 5.41), 25.0: (6.62, 4.40), 20.0: (5.45, 3.63), 15.0: (3.92, 2.61)}
MASK_NAMES = ("measured", "filled", "extrapolated", "on the view model", "from the fitted material")  # lut.build: MASK_MEASURED, ...; lut.extend: 4
MASK_COLOURS = ("#1b7837", "#f1a340", "#c51b7d", "#7fbf7b", "#5e3c99")
ISO_THETA, ISO_PHI, SILHOUETTE_COLOUR, EDGE_COLOUR = "#ff9f1c", "#4cc9f0", "#ff2a2a", "#ffe600"
CHANNEL_COLOURS = {"gray": "#222222", "R": "#d62728", "G": "#2ca02c", "B": "#1f77b4"}
DPI = 90


# --------------------------------------------------------------------------- entry points
def write_report(result, built, path, *, material: dict | None = None) -> Path:
    """Write the calibration report as one self-contained HTML file, whole or not at all.

    Parameters
    ----------
    result : calibrate.pipeline.CalibrationResult
    built : lut.build.BuiltLut
        The LUT built from ``result`` (``app.calibrate_job.build_products(result).built``).
    path : str or PathLike
        Usually ``SESSION/calib/report.html``; its folder is created if missing.
    material : dict, optional
        summary.json's ``material`` (``calibrate --material``); with ``engine_profiles`` in it the page has
        an "Engine profiles" section (:func:`engine_data`).

    Returns
    -------
    Path
        ``path``.
    """
    text = render_report(result, built, material=material)
    write_text_atomic(path, text)
    return Path(path)


def render_report(result, built, *, dpi: int = DPI, material: dict | None = None) -> str:
    """The report's HTML text (see the module docstring for its sections): the figures, and the page
    template rendered from :func:`report_context`."""
    figs = render_figures(result, built, dpi=dpi)
    return render_page(report_context(result, built, figs, material=material))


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


def _angle_grid(s):
    """The angles calibrate gave the sphere's sampled quads (``SphereResult.angle_map``), in degrees, with
    the full-resolution image points of those quads: (x (cols,), y (rows,), theta (rows, cols), phi), NaN
    where no quad was sampled; None where the result carries no map."""
    am = getattr(s, "angle_map", None)
    if am is None:
        return None
    (qy, qx), k = am["origin_quad"], am["stride"]
    theta, phi = np.degrees(am["theta_rad"]), np.degrees(am["phi_rad"])
    # quad j of the half-resolution plane covers full-resolution pixels 2j, 2j + 1: x_full = 2 x_half + 0.5
    x = 2.0 * (qx + k * np.arange(theta.shape[1])) + 0.5
    y = 2.0 * (qy + k * np.arange(theta.shape[0])) + 0.5
    return x, y, theta, phi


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
    # iso-lines of the angles calibrate gave the sampled quads (the fitted sphere, the sphere's camera and light)
    grid = _angle_grid(s)
    phi_max = float(getattr(result.options, "phi_max_deg", 80.0))
    if grid is not None:
        X, Y, theta, phi = grid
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
               Line2D([], [], color=col, lw=1.0, ls=(0, (2, 1.5)), label="filled ends (not measured)"),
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
def _normalised_rows(result, fit, *, theta_window_deg: tuple[float, float] | None = None):
    """The bins the view-falloff fit used (``FalloffFit.fitted_bins``), each its data over the row's fitted
    P(theta) and V(0): y / (P_row V(0)) = V(phi, tilt) / V(0) * exp(the fit's log residual).

    Returns (sphere, phi_deg (n,), y_norm (n,), count (n,)) per sphere with bins, channels averaged as the
    fit averaged them; with ``theta_window_deg`` only the bins whose mean theta lies inside it (the paper's
    ring at theta = 90 deg).
    """
    fb = getattr(fit, "fitted_bins", None)
    if not fb:
        return []
    phi, src = np.asarray(fb["phi_rad"], dtype=np.float64), np.asarray(fb["source"])
    v0 = float(np.asarray(view_falloff(np.zeros(1), fit.params))[0])
    yn = np.exp(fb["log_residual"]) * np.asarray(view_falloff(phi, fit.params, fb["tilt"])) / (v0 if v0 > 0 else 1.0)
    keep = np.ones(phi.size, dtype=bool)
    if theta_window_deg is not None:
        th = np.degrees(fb["theta_rad"])
        keep = (th >= theta_window_deg[0]) & (th <= theta_window_deg[1])
    out = []
    for i, s in enumerate(result.spheres):
        m = keep & (src == i)
        if m.any():
            out.append((s, np.degrees(phi[m]), yn[m], np.asarray(fb["weight"], dtype=np.float64)[m]))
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
    rows = _normalised_rows(result, chosen)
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
    ring = _normalised_rows(result, chosen, theta_window_deg=(88.0, 92.0))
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
    n_states = 5 if np.any(mask == 4) else 4          # the material state only where a LUT has it
    axs[2].imshow(mask, cmap=ListedColormap(MASK_COLOURS[:n_states]),
                  norm=BoundaryNorm([i - 0.5 for i in range(n_states + 1)], n_states), **kw)
    total = max(mask.size, 1)
    axs[2].legend(handles=[Patch(color=c, label=f"{nm}: {100 * np.mean(mask == i):.0f} % of cells")
                           for i, (nm, c) in enumerate(zip(MASK_NAMES[:n_states], MASK_COLOURS[:n_states]))],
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
#: The budget's terms (``lut.build.BuiltLut.sigma_terms``) in the order shown (their words: trust.html.j2).
BUDGET_TERMS = ("pixel", "view_model_and_fill", "flat_limit", "interpolation")
BUDGET_COLOURS = {"pixel": "#4c72b0", "view_model_and_fill": "#dd8452", "flat_limit": "#8172b3",
                  "interpolation": "#55a868"}
#: Mask classes as ``lut.build.uncertainty_budget`` names them (its ``by_mask`` keys) -> (code, words)
BUDGET_CLASSES = {"measured": (0, "measured"), "view_model": (3, "seen only obliquely (on the view model)"),
                  "filled": (1, "filled"), "material": (4, "from the fitted material"),
                  "extrapolated": (2, "extrapolated")}
#: lut.build.uncertainty_budget's strong cells: value >= this times the row's maximum
STRONG_FRACTION = 0.05
#: bench/bench_mc_accuracy.py (Monte Carlo wax, forward-scattering wax and skin1, 640 px, 2026-12-25): the share
#: of strong cells where |LUT - truth| <= 2 sqrt(lut_sigma^2 + SE_truth^2), the lowest over the media, one light
#: at 90 deg (wax 94.3 %, wax_forward 96.5 %, skin1 96.6 %) and a 5-angle light sweep (wax 98.9 %, wax_forward
#: 99.7 %, skin1 98.0 % at 0.25 + 1 s; the flat limit's shape from the fitted medium); the target is 90 %
MC_WITHIN_2SIGMA_ONE_LIGHT, MC_WITHIN_2SIGMA_SWEEP = 0.943, 0.980
#: bench/bench_material_mc.py --pipeline (the same sessions and bench_geometry --coverage's held-out ones, --channels
#: rgb, calibrate --material): the fitted medium's 3 mm row, worst relative RMS over the media, one light (wax 7.2,
#: wax_forward 5.4, skin1 4.4 %; held out, 640 / 1920 px: 8.6 / 6.5, 6.4 / 7.4, 8.7 / 6.5 %) and with a 5-angle
#: sweep (4.7, 3.8, 3.1 %); issue 17's target 5 %
MATERIAL_3MM_ONE_LIGHT, MATERIAL_3MM_SWEEP = 0.087, 0.047
#: the same benchmark: the median lut_sigma / value over the strong cells, the highest over the media
#: (one light: wax 4.3 %, wax_forward 4.9 %, skin1 7.7 %; sweep: 3.7-4.1 %)
MC_MEDIAN_SIGMA_ONE_LIGHT, MC_MEDIAN_SIGMA_SWEEP = 0.077, 0.041
#: the media those figures were measured on, in words
MC_MEDIA_WORDS = "Monte Carlo wax, forward-scattering wax and skin"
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


def _trust_said(result, built, budget) -> dict:
    """What the numbers say (the template's sentences), from ``budget``, the flat limit of
    ``built.report`` and the session's light directions."""
    unc = budget["uncertainty"]
    tot = (unc.get("terms") or {}).get("total") or {}
    classes, share, cvs = budget["classes"], budget["share"], budget["class_variance_share"]
    flat = (built.report or {}).get("flat_limit") or {}
    n_strong = int(unc.get("strong_cells", 0))
    worst = top = None
    if cvs:
        w = max(cvs, key=cvs.get)
        worst = {"share": cvs[w], "words": BUDGET_CLASSES[w][1], "cells": classes[w]["cells"],
                 "median_rel": (unc.get("by_mask") or {}).get(w, {}).get("median_rel")}
    if share:
        t = max(share, key=share.get)
        top = {"name": t.replace("_", " "), "share": share[t]}
    vm = classes.get("view_model")
    return {"strong_cells": n_strong, "strong_fraction": STRONG_FRACTION, "median_rel": tot.get("median_rel"),
            "p90_rel": tot.get("p90_rel"), "worst": worst, "top": top, "one_light": _one_light(result),
            "view_model_fraction": vm["cells"] / n_strong if vm and n_strong else 0.0,
            "view_model_cells": vm["cells"] if vm else 0,
            "mc_within_2sigma_one_light": MC_WITHIN_2SIGMA_ONE_LIGHT, "mc_within_2sigma_sweep": MC_WITHIN_2SIGMA_SWEEP,
            "material_3mm_one_light": MATERIAL_3MM_ONE_LIGHT, "material_3mm_sweep": MATERIAL_3MM_SWEEP,
            "mc_median_sigma_one_light": MC_MEDIAN_SIGMA_ONE_LIGHT, "mc_median_sigma_sweep": MC_MEDIAN_SIGMA_SWEEP,
            "mc_media": MC_MEDIA_WORDS,
            "flat_measured": str(flat.get("method", "?")) == "measured"}


def _one_light(result) -> bool:
    return all(int(getattr(s, "light_directions", 1)) <= 1 for s in result.spheres)


def _trust_advice(result, built, budget) -> list[dict]:
    """What would tighten the budget, in the order of what it would gain: one dict per advice, its
    ``kind`` (``sweep``, ``tile``, ``exposure``, ``sphere``, ``smaller``) and the numbers its sentence cites."""
    n_strong = int(budget["uncertainty"].get("strong_cells", 0))
    classes, share, cvs = budget["classes"], budget["share"], budget["class_variance_share"]
    flat = (built.report or {}).get("flat_limit") or {}
    vm = classes.get("view_model")
    advice = []
    if _one_light(result) and vm:
        advice.append({"kind": "sweep", "command": SWEEP_COMMAND, "view_model_fraction": vm["cells"] / n_strong
                       if n_strong else 0.0, "most": bool(cvs) and max(cvs, key=cvs.get) == "view_model",
                       "material_rows": int((built.report or {}).get("material_rows", 0))})
    method = str(flat.get("method", "?"))
    if method != "measured":
        srel = np.atleast_1d(np.asarray(flat.get("sigma_rel", [math.nan]), dtype=np.float64))
        advice.append({"kind": "tile", "command": TILE_COMMAND, "method": method,
                       "sigma_rel": float(np.max(srel)) if srel.size else None})
    if share.get("pixel", 0.0) >= DOMINANT_SHARE:
        exps = sorted({float(s.exposure_s) for s in result.session.shots
                       if getattr(s, "kind", "light") == "light" and getattr(s, "exposure_s", None)})
        advice.append({"kind": "exposure", "now_s": exps, "share": share["pixel"],
                       "longer_s": [exps[-1], 4 * exps[-1], 16 * exps[-1]] if exps else [0.25, 1, 4]})
    if share.get("interpolation", 0.0) >= DOMINANT_SHARE:
        k = np.sort(np.asarray(built.lut.measured_kappa_per_mm, dtype=np.float64))
        k = np.concatenate([[0.0], k]) if k.size and k[0] > 0 else k
        t = budget["interp_var_by_row"]
        if k.size >= 2 and np.nansum(t) > 0:
            # the gap between two knots that holds the most interpolation variance
            kap = np.asarray(built.lut.kappa_centres_per_mm(), dtype=np.float64)
            gap = np.clip(np.searchsorted(k, kap, side="right") - 1, 0, k.size - 2)
            i = int(np.argmax([np.nansum(t[gap == g]) for g in range(k.size - 1)]))
            advice.append({"kind": "sphere", "radius_mm": 2.0 / (k[i] + k[i + 1]), "kappa_lo_per_mm": k[i],
                           "kappa_hi_per_mm": k[i + 1], "share": share["interpolation"], "next_to_flat": k[i] == 0.0})
    ext = classes.get("extrapolated")
    if ext and cvs.get("extrapolated", 0.0) >= 0.25:
        small = min(result.spheres, key=lambda s: s.spec.radius_mm)
        advice.append({"kind": "smaller", "id": small.spec.id, "radius_mm": small.spec.radius_mm,
                       "cells": ext["cells"], "share": cvs["extrapolated"]})
    return advice


def trust_data(result, built) -> dict | None:
    """The data of the section "How far the LUT can be trusted" (``trust.html.j2``), None where the build
    carries no uncertainty budget."""
    budget = trust_budget(built)
    if budget is None:
        return None
    unc = budget["uncertainty"]
    keys = [k for k in BUDGET_CLASSES if k in budget["classes"]]
    by_mask = unc.get("by_mask") or {}
    terms = unc.get("terms") or {}
    total = terms.get("total") or {}
    flat = (built.report or {}).get("flat_limit") or {}
    return {
        "said": _trust_said(result, built, budget), "advice": _trust_advice(result, built, budget),
        "classes": [{"key": k, "words": BUDGET_CLASSES[k][1], "cells": budget["classes"][k]["cells"]} for k in keys],
        "terms": [{"name": n, "median_rel": (terms.get(n) or {}).get("median_rel"),
                   "p90_rel": (terms.get(n) or {}).get("p90_rel"),
                   "by_class": [budget["classes"][k]["median_rel"][n] for k in keys]} for n in budget["names"]],
        "total": {"median_rel": total.get("median_rel"), "p90_rel": total.get("p90_rel"),
                  "by_class": [by_mask.get(k, {}).get("median_rel") for k in keys]},
        "strong_cells": unc.get("strong_cells", "—"),
        "flat": {"method": flat.get("method", "—"), "checked_against": flat.get("checked_against"),
                 "sigma_rel": list(np.atleast_1d(flat.get("sigma_rel", []))),
                 "alternatives": [(n, list(np.atleast_1d(a))) for n, a in (flat.get("alternatives_rel") or {}).items()]},
    }


def trust_section(result, built, figs: dict[str, bytes]) -> str:
    """The report's section "How far the LUT can be trusted" alone (HTML text, every value escaped);
    ``figs["trust"]``: its figure's PNG bytes."""
    return render_section("trust", trust=trust_data(result, built), figs={"trust": _data_uri(figs["trust"])})


# --------------------------------------------------------------------------- 5. beta
def _beta_rows(result):
    rows = []
    for s in sorted(result.spheres, key=lambda s: -s.spec.radius_mm):
        paper = PAPER_TABLE1.get(float(s.spec.radius_mm))
        rows.append({"id": s.spec.id, "radius_mm": s.spec.radius_mm, "distance_mm": s.fit.distance_mm,
                     "nominal_mm": getattr(s.spec, "nominal_distance_mm", None),
                     "depth_se_mm": _finite_or_none(getattr(s.fit, "depth_stderr_mm", None)),
                     "lateral_se_mm": _finite_or_none(getattr(s.fit, "lateral_stderr_mm", None)),
                     "beta_fit_deg": _deg(s.fit.beta_rad), "beta_app_deg": _deg(s.beta_apparent_rad),
                     "paper_alpha_cm": paper[0] if paper else None, "paper_beta_deg": paper[1] if paper else None,
                     "theta_measured_deg": s.theta_measured_deg})
    for r in rows:
        # placed to the lab's tolerance at two standard uncertainties (the distance carries nearly all of it)
        r["beyond_tolerance"] = r["depth_se_mm"] is not None and 2.0 * r["depth_se_mm"] > GEOMETRY_TOLERANCE_MM
    return rows


def _finite_or_none(x):
    """A stated uncertainty for the tables: None where it is missing or could not be measured (infinite)."""
    return float(x) if x is not None and math.isfinite(float(x)) and float(x) > 0 else None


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


# --------------------------------------------------------------------------- HTML: data for the templates
# The page is calibrate/templates/report.html.j2 with one include per section; every piece of HTML and
# prose is there. Here: the data each section shows, plain numbers and strings (the templates format
# them with the filters below and escape every value: autoescape).

def report_context(result, built, figs: dict[str, bytes], *, material: dict | None = None) -> dict:
    """Everything ``report.html.j2`` shows, one entry per section, from ``result`` and ``built`` and the
    figures' PNG bytes (``render_figures``); ``engine`` only with a ``material`` that has engine profiles."""
    session_w, per = _all_warnings(result)
    n_warn = len(session_w) + sum(len(v) for v in per.values())
    opts = result.options
    chosen = result.falloff
    sess = result.session
    lut = built.lut
    return {
        "name": sess.name, "material": sess.material, "n_spheres": len(result.spheres), "channels": opts.channels,
        "software": SOFTWARE,
        "figs": {k: _data_uri(v) for k, v in figs.items()},
        "strip": {"n_warn": n_warn, "model": chosen.params.get("model", "?"), "params": _params(chosen),
                  "per_channel": "per_channel" in chosen.params, "rms_log": chosen.rms_log,
                  "lut_width": lut.width, "lut_height": lut.height, "kappa_min_per_mm": lut.kappa_min_per_mm,
                  "kappa_max_per_mm": lut.kappa_max_per_mm, "method": built.report.get("method", "?")},
        "spheres": {"phi_max_deg": float(getattr(opts, "phi_max_deg", 80.0)), "silhouette_colour": SILHOUETTE_COLOUR,
                    "theta_colour": ISO_THETA,
                    "cards": [{"id": s.spec.id, "src": _data_uri(figs[f"sphere_{s.spec.id}"]), "warnings": per[s.spec.id]}
                              for s in result.spheres]},
        "falloff": falloff_data(result),
        "coverage": coverage_data(result),
        "lut": lut_data(built),
        "trust": trust_data(result, built),
        "beta": _beta_rows(result),
        "geometry_tolerance_mm": GEOMETRY_TOLERANCE_MM,
        "qa": qa_data(result, session_w, per),
        "settings": settings_data(result, n_warn),
        "engine": engine_data(material) if material and material.get("engine_profiles") else None,
    }


def engine_data(material: dict) -> dict:
    """The "Engine profiles" section's numbers from summary.json's ``material`` (docs/FORMATS.md section 5):
    per channel the medium's surface albedo, mean free path, diffusion length and Burley d (each with its
    standard error), the d fitted to the LUT and their relative difference; both engines' settings; the
    channels in the order of their d (the bleed's reach, longest first)."""
    ep = material["engine_profiles"]
    med, fit = ep["medium"], ep["lut_fit"]
    names = list(med["d_mm"])
    rows = []
    for ch in names:
        ld = material.get("diffusion_length_mm", {}).get(ch, {})
        rows.append({"channel": ch, "albedo": med["surface_albedo"][ch]["value"],
                     "albedo_se": med["surface_albedo"][ch]["stderr"], "mfp_mm": med["mfp_mm"][ch]["value"],
                     "mfp_se": med["mfp_mm"][ch]["stderr"], "ld_mm": ld.get("value"), "ld_se": ld.get("stderr"),
                     "d_mm": med["d_mm"][ch]["value"], "d_se": med["d_mm"][ch]["stderr"],
                     "d_lut_mm": fit["d_mm"][ch], "d_lut_rms_steps": 255.0 * fit["rms_error"][ch],
                     "rel_diff_pct": 100.0 * ep["d_relative_difference"][ch],
                     "z": (med["d_mm"][ch]["value"] - fit["d_mm"][ch]) / med["d_mm"][ch]["stderr"]
                     if med["d_mm"][ch]["stderr"] > 0 else None})
    order = sorted(rows, key=lambda r: -r["d_mm"])
    diffs = [abs(r["rel_diff_pct"]) for r in rows]
    return {"rows": rows, "order": [r["channel"] for r in order], "longest": order[0], "shortest": order[-1],
            "n_channels": len(rows), "worst_diff_pct": max(diffs), "ratio": [r["d_lut_mm"] / r["d_mm"] for r in rows],
            "eta": med["eta"], "chi2": material.get("chi2_reduced"), "model": material.get("model", "?"),
            "hdrp": med["hdrp"], "hdrp_fit": fit["hdrp"], "unreal": med["unreal"],
            "kappa_top_per_mm": fit["kappa_top_per_mm"]}


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _warning_text(w) -> str:
    """A warning as the report prints it: a typed record by its ``str()`` (the message), a string as it is."""
    return w if isinstance(w, str) else str(w)


def _all_warnings(result) -> tuple[list[str], dict[str, list[str]]]:
    """(warnings not attributed to a sphere, {sphere id: its warnings}) as text; duplicates removed, order kept."""
    per = {s.spec.id: list(dict.fromkeys(_warning_text(w) for w in s.warnings)) for s in result.spheres}
    attributed = {w for ws in per.values() for w in ws}
    session = [w for w in dict.fromkeys(_warning_text(w) for w in result.warnings) if w not in attributed]
    return session, per


def _params(fit) -> list[tuple[str, float, float | None]]:
    """A view-model fit's parameters as (name, value, standard error or None), ``model`` left out."""
    return [(k, v, fit.stderr.get(f"{k}_stderr")) for k, v in fit.params.items() if k not in ("model", "per_channel")]


def _is_chosen(fit, chosen) -> bool:
    """``fit`` (an alternative) is the chosen model, whether or not that went per channel."""
    shared = {k: v for k, v in chosen.params.items() if k != "per_channel"}
    return fit is chosen or fit.params == shared


def _fit_row(name: str, fit, chosen: bool) -> dict:
    rb = fit.residual_by_phi or []
    return {"name": name, "chosen": chosen, "params": _params(fit), "rms_log": fit.rms_log,
            "worst_rms_log": max((r["rms_log"] for r in rb), default=None),
            "worst_mean_log": max((abs(r["mean_log"]) for r in rb), default=None),
            "n_rows": fit.n_rows, "n_bins": fit.n_bins}


def falloff_data(result) -> dict:
    """The view-model fits (the table under the falloff figure and in the settings) and, where the
    chosen model was fitted per channel, those fits and whether the correction used them."""
    chosen = result.falloff
    fits = [_fit_row(name, fit, _is_chosen(fit, chosen)) for name, fit in result.falloff_alternatives.items()]
    channels = None
    if chosen.channels:
        spread = channel_spread_sigma(chosen)
        used = "per_channel" in chosen.params
        rows = []
        for name, fit in [("R, G, B averaged", chosen)] + list(zip(RGB, chosen.channels)):
            row = _fit_row(name, fit, (name in RGB) == used)
            row["notes"] = "; ".join(_warning_text(w) for w in (*fit.warnings, *fit.at_bounds)) or "—"
            rows.append(row)
        channels = {"model": chosen.params.get("model", "?"), "used": used,
                    "asked": bool(result.options.per_channel_falloff), "min_sigma": PER_CHANNEL_MIN_SIGMA,
                    "worst_sigma": max(spread.values(), default=0.0), "spread_sigma": list(spread.items()),
                    "fits": rows}
    return {"fits": fits, "paper_c_deg": PAPER_C_DEG, "channels": channels}


def coverage_data(result) -> dict:
    """Per sphere, the share of its measured theta bins whose phi = 0 value rests on the view model."""
    total = sum(int(s.profile.modelled.sum()) for s in result.spheres)
    meas = max(sum(int(s.profile.measured.sum()) for s in result.spheres), 1)
    return {"near_normal_deg": result.options.near_normal_deg, "modelled_pct": 100 * total / meas,
            "spheres": [{"id": s.spec.id, "radius_mm": s.spec.radius_mm, "light_directions": s.light_directions,
                         "modelled_pct": 100 * s.profile.modelled.sum() / max(int(s.profile.measured.sum()), 1)}
                        for s in result.spheres]}


def lut_data(built) -> dict:
    """The LUT build's numbers (``lut.build.BuiltLut``: its report, size, knots, anchor, sigma)."""
    rep = built.report
    sig = np.asarray(built.sigma, dtype=np.float64)
    vals = np.asarray(built.lut.values, dtype=np.float64)
    mask = np.asarray(built.mask)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = sig / np.maximum(vals, 1e-12)
    meas_rel = rel[(mask == 0)[..., None].repeat(rel.shape[2], axis=2) & (vals > 0.05)]
    return {"method": rep.get("method", "?"), "width": built.lut.width, "height": built.lut.height,
            "kappa_max_per_mm": built.lut.kappa_max_per_mm,
            "measured_kappa_per_mm": list(built.lut.measured_kappa_per_mm),
            "anchor_amplitude": list(np.atleast_1d(built.anchor_amplitude)),
            "clamped_negative_cells": rep.get("clamped_negative_cells", "—"),
            "max_negative_clamped": rep.get("max_negative_clamped"), "extrapolated_rows": rep.get("extrapolated_rows", "—"),
            "median_rel_measured": float(np.median(meas_rel)) if meas_rel.size else None,
            "notes": list(rep.get("notes", []))}


def qa_data(result, session_w: list[str], per: dict[str, list[str]]) -> dict:
    """The warnings, and per sphere the numbers the checks look at."""
    spheres = []
    for s in result.spheres:
        f = s.fit
        nb = getattr(s.profile, "count", None)
        meas = getattr(s.profile, "measured", None)
        spheres.append({"id": s.spec.id, "rms_px": f.rms_px, "arc_fraction": getattr(f, "arc_fraction", None),
                        "edge_points": len(np.asarray(f.edge_points_px).reshape(-1, 2)), "pixels_used": s.pixels_used,
                        "pixel_stride": getattr(s, "pixel_stride", 1),
                        "fewest_in_bin": int(np.min(nb[meas])) if nb is not None and meas is not None and np.any(meas)
                        else None, "shots": len(s.shots), "n_warnings": len(per[s.spec.id])})
    return {"n_warn": len(session_w) + sum(len(v) for v in per.values()), "session_warnings": session_w,
            "sphere_warnings": [(sid, w) for sid, ws in per.items() for w in ws], "spheres": spheres}


def settings_data(result, n_warn: int) -> dict:
    """The options as given, the session, the camera and the view model chosen."""
    cam = result.camera
    return {"options": list(vars(result.options).items()), "name": result.session.name,
            "material": result.session.material, "light_direction": list(result.session.light.direction),
            "camera_width_px": cam.width_px, "camera_height_px": cam.height_px, "focal_px": cam.focal_px,
            "cx": cam.cx, "cy": cam.cy, "view_model": result.falloff.params.get("model", "?"),
            "view_model_auto": getattr(result.options, "view_model", "") == "auto", "n_warn": n_warn}


# --------------------------------------------------------------------------- HTML: rendering
def _mpl(text) -> str:
    """A sphere id or other session text for a matplotlib label: ``$`` would start mathtext."""
    return str(text).replace("$", r"\$")


def _num(x, fmt: str = ".2f", none: str = "—") -> str:
    """A number in ``fmt``; ``none`` where there is none or it is not finite; text as it is."""
    if x is None:
        return none
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    return format(xf, fmt) if math.isfinite(xf) else none


def _pm(value, stderr) -> str:
    """``value ± stderr`` with the value rounded to the error's second significant digit."""
    v = float(value)
    if stderr is None or not math.isfinite(float(stderr)) or float(stderr) <= 0 or not math.isfinite(v):
        return _num(v, ".4g") + ("" if stderr is None else f" ± {_num(stderr, '.2g')}")
    se = float(stderr)
    if v != 0 and se > abs(v):          # more uncertain than the value itself: no digit of it is known
        return f"{v:.3g} (not constrained: ± {se:.2g})"
    dec = max(0, 1 - math.floor(math.log10(se)))
    return f"{v:.{dec}f} ± {se:.{dec}f}"


@functools.cache
def _environment():
    """The templates' environment (package data ``calibrate/templates/*.j2``): autoescaping, strict
    about undefined names, with the number formats as filters: ``num`` (``_num``), ``pct`` (``_pct``),
    ``pm`` (``_pm``), ``fmt`` (``format``) and ``prefix`` (each item of a list after a prefix)."""
    import jinja2
    env = jinja2.Environment(loader=jinja2.PackageLoader("calibrate", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    env.filters.update(num=_num, pct=_pct, pm=_pm, fmt=format, prefix=lambda xs, p: [p + str(x) for x in xs])
    return env


def render_page(context: dict) -> str:
    """``report.html.j2`` rendered from ``context`` (``report_context``'s dict, or one made by hand)."""
    return _environment().get_template("report.html.j2").render(context)


def render_section(name: str, **data) -> str:
    """One section's template (``calibrate/templates/NAME.html.j2``) rendered from its data alone, e.g.
    ``render_section("coverage", coverage=..., figs={"coverage": uri})``."""
    return _environment().get_template(f"{name}.html.j2").render(data)
