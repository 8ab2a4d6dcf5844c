"""What ``calibrate`` writes beside the session: ``calib/summary.json`` and ``calib/profiles.csv`` (IO).

Formats: docs/FORMATS.md section 5 (``cdrf-calibration/1``). Every file is written whole or not at all.
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from acquire import SOFTWARE
from acquire.fileio import write_json_atomic, write_text_atomic
from calibrate.pipeline import CalibrationResult

CALIB_FORMAT = "cdrf-calibration/1"


def _r(x, nd=4):
    x = float(x)
    if not math.isfinite(x):
        raise ValueError("non-finite number in the calibration summary")
    return round(x, nd)


def summary_dict(result: CalibrationResult, *, lut_report: dict | None = None) -> dict:
    f = result.falloff
    vf = dict(f.params)
    vf.update(f.stderr)
    vf["rms_log"] = _r(f.rms_log, 5)
    vf["residual_by_phi"] = f.residual_by_phi
    vf["paper_c_deg"] = 93.32
    if f.channels:                      # fitted per channel: how far apart, and the fits where used
        from calibrate.profiles import RGB, channel_spread_sigma
        vf["channel_spread_sigma"] = channel_spread_sigma(f)
        if "per_channel" in vf:
            vf["per_channel"] = {ch: {**vf["per_channel"][ch], **c.stderr, "rms_log": _r(c.rms_log, 5)}
                                 for ch, c in zip(RGB, f.channels)}
    vf["alternatives"] = {m: {**fit.params, **fit.stderr, "rms_log": _r(fit.rms_log, 5)}
                          for m, fit in result.falloff_alternatives.items()}
    spheres = []
    for s in result.spheres:
        fit = s.fit
        spheres.append({
            "id": s.spec.id, "radius_mm": s.spec.radius_mm, "kappa_per_mm": _r(1.0 / s.spec.radius_mm, 6),
            "beta_deg": _r(math.degrees(fit.beta_rad)), "beta_apparent_deg": _r(math.degrees(s.beta_apparent_rad)),
            "distance_mm": _r(fit.distance_mm, 3),
            "centre_mm": [_r(v, 3) for v in fit.centre_mm],
            "theta_measured_deg": [_r(v, 2) for v in s.theta_measured_deg],
            "silhouette": {"centre_px": [_r(v, 3) for v in fit.ellipse_centre_px],
                           "axes_px": [_r(v, 3) for v in fit.ellipse_axes_px],
                           "angle_deg": _r(fit.ellipse_angle_deg, 2), "rms_px": _r(fit.rms_px, 4),
                           "edge_points": int(len(fit.edge_points_px)), "arc_fraction": _r(fit.arc_fraction, 3)},
            "pixels_used": s.pixels_used, "pixel_stride": s.pixel_stride, "shots": s.shots, "warnings": s.warnings,
            "light_directions": s.light_directions,
            "theta_on_view_model_fraction": _r(float(s.profile.modelled.sum()) / max(int(s.profile.measured.sum()), 1), 4),
            "turntable_spread_rel": None if s.spread_rel is None else _r(s.spread_rel, 5),
            "polarization_check": None if s.polarization is None else {
                "leak": _r(s.polarization.leak, 5), "leak_stderr": _r(s.polarization.leak_stderr, 5),
                "highlight_pixels": s.polarization.highlight_pixels,
                "light_direction_from_highlight": [_r(v, 6) for v in s.polarization.light_direction],
                "light_disagreement_deg": _r(s.polarization.light_disagreement_deg, 4),
                "specular_xy": [_r(v, 5) for v in s.polarization.specular_xy],
                "subsurface_xy": [_r(v, 5) for v in s.polarization.subsurface_xy],
                "specular_to_illuminant_xy": _r(s.polarization.specular_to_illuminant_xy, 5),
                "expected_leak_lens_only": _r(s.polarization.expected_leak_lens_only, 4)},
        })
    out = {
        "format": CALIB_FORMAT,
        "software": SOFTWARE,
        "session": result.session.name,
        "light_direction": [_r(v, 6) for v in result.session.light.direction],
        "view_falloff": vf,
        "channels": result.options.channels,
        "options": {k: v for k, v in vars(result.options).items()},
        "spheres": spheres,
        "warnings": result.warnings,
    }
    if getattr(result, "tiles", None):
        from calibrate.tile import tile_summary
        out["tiles"] = [tile_summary(t) for t in result.tiles]
    if lut_report:
        out["lut"] = lut_report
    return out


def profiles_csv(result: CalibrationResult) -> str:
    """One row per sphere, theta bin and channel (docs/FORMATS.md columns, plus ``channel``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["sphere_id", "radius_mm", "theta_deg", "radiance", "radiance_corrected", "stderr", "n_pixels",
                "state", "channel", "min_phi_deg", "on_view_model", "model_stderr"])
    names = result.channel_names
    for s in result.spheres:
        p = s.profile
        model = p.model_stderr if p.model_stderr is not None else np.zeros_like(p.corrected)
        for i, th in enumerate(p.theta_deg):
            for c, name in enumerate(names):
                raw = p.raw[i, c]
                w.writerow([s.spec.id, f"{s.spec.radius_mm:g}", f"{th:.2f}",
                            "" if not np.isfinite(raw) else f"{raw:.6g}", f"{p.corrected[i, c]:.6g}",
                            f"{p.stderr[i, c]:.4g}", int(p.count[i]), "measured" if p.measured[i] else "filled",
                            name, "" if not np.isfinite(p.min_phi_deg[i]) else f"{p.min_phi_deg[i]:.1f}",
                            int(bool(p.modelled[i])), f"{model[i, c]:.4g}"])
    for t in getattr(result, "tiles", ()):        # the kappa = 0 rows: radius "inf" (flat)
        p = t.profile
        for i, th in enumerate(p.theta_deg):
            for c, name in enumerate(names):
                raw = p.raw[i, c]
                w.writerow([t.id, "inf", f"{th:.2f}", "" if not np.isfinite(raw) else f"{raw:.6g}",
                            f"{p.corrected[i, c]:.6g}", f"{p.stderr[i, c]:.4g}", int(p.count[i]),
                            "measured" if p.measured[i] else "filled", name,
                            "" if not np.isfinite(p.min_phi_deg[i]) else f"{p.min_phi_deg[i]:.1f}",
                            int(bool(p.modelled[i])), f"{p.model_stderr[i, c]:.4g}"])
    return buf.getvalue()


def write_summary(result: CalibrationResult, out_dir: Path, *, lut_report: dict | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    summary = summary_dict(result, lut_report=lut_report)
    text = profiles_csv(result)
    write_json_atomic(out_dir / "summary.json", summary)
    write_text_atomic(out_dir / "profiles.csv", text)
    return [out_dir / "summary.json", out_dir / "profiles.csv"]
