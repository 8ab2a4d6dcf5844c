"""What ``calibrate`` writes beside the session: ``calib/summary.json`` and ``calib/profiles.csv`` (IO).

Formats: docs/FORMATS.md section 5 (``cdrf-calibration/1``). Every file is written whole or not at all.
"""
from __future__ import annotations

import contextlib
import csv
import errno
import io
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from core import SOFTWARE
from core.errors import UserError
from core.falloff import PAPER_C_DEG
from core.fileio import fsync_dir, write_json_atomic, write_text_atomic
from calibrate.profiles import RGB, channel_spread_sigma
from calibrate.results import CalibrationResult
from calibrate.tile import tile_summary
from calibrate.warnings import messages

CALIB_FORMAT = "cdrf-calibration/1"


def _r(x, nd=4):
    x = float(x)
    if not math.isfinite(x):
        raise ValueError("non-finite number in the calibration summary")
    return round(x, nd)


def _r_or_none(x, nd=4):
    """``_r``, or None where the value could not be measured (infinite: too few edge points to jackknife)."""
    return _r(x, nd) if math.isfinite(float(x)) else None


def centre_stderr(fit) -> dict:
    """A sphere's stated centre uncertainty for summary.json (docs/FORMATS.md section 5): the whole (3D),
    along the line of sight (depth) and across it (lateral), mm, one standard uncertainty each."""
    depth, lateral = float(getattr(fit, "depth_stderr_mm", 0.0)), float(getattr(fit, "lateral_stderr_mm", 0.0))
    return {"centre_stderr_mm": _r_or_none(math.hypot(depth, lateral)),
            "centre_depth_stderr_mm": _r_or_none(depth), "centre_lateral_stderr_mm": _r_or_none(lateral)}


def summary_dict(result: CalibrationResult, *, lut_report: dict | None = None, material: dict | None = None) -> dict:
    f = result.falloff
    vf = dict(f.params)
    vf.update(f.stderr)
    vf["rms_log"] = _r(f.rms_log, 5)
    vf["residual_by_phi"] = f.residual_by_phi
    vf["paper_c_deg"] = PAPER_C_DEG
    if f.channels:                      # fitted per channel: how far apart, and the fits where used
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
            **centre_stderr(fit),
            "theta_measured_deg": [_r(v, 2) for v in s.theta_measured_deg],
            "silhouette": {"centre_px": [_r(v, 3) for v in fit.ellipse_centre_px],
                           "axes_px": [_r(v, 3) for v in fit.ellipse_axes_px],
                           "angle_deg": _r(fit.ellipse_angle_deg, 2), "rms_px": _r(fit.rms_px, 4),
                           "edge_points": int(len(fit.edge_points_px)), "arc_fraction": _r(fit.arc_fraction, 3)},
            "pixels_used": s.pixels_used, "pixel_stride": s.pixel_stride, "shots": list(s.shots),
            "warnings": messages(s.warnings),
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
        "warnings": messages(result.warnings),
        "waived_checks": list(result.waived_checks),
    }
    if getattr(result, "tiles", None):
        out["tiles"] = [tile_summary(t) for t in result.tiles]
    if getattr(result, "pole_fill", None):           # how the lit pole's gap was filled (calibrate --pole-fill)
        out["pole_fill"] = dict(result.pole_fill)
    if getattr(result, "flat_shape", None):          # the flat limit's shape from the fitted medium
        out["flat_shape"] = dict(result.flat_shape)
    if lut_report:
        out["lut"] = lut_report
    if material:                        # calibrate --material: the fitted medium (calibrate.material)
        out["material"] = material
    return out


def _state(p, i: int) -> str:
    """profiles.csv's ``state`` of bin ``i``: measured, filled (a spline or the line), or material (the fitted
    medium's fill of the lit pole)."""
    if p.measured[i]:
        return "measured"
    return "material" if p.material is not None and p.material[i] else "filled"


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
                            f"{p.stderr[i, c]:.4g}", int(p.count[i]), _state(p, i), name,
                            "" if not np.isfinite(p.min_phi_deg[i]) else f"{p.min_phi_deg[i]:.1f}",
                            int(bool(p.modelled[i])), f"{model[i, c]:.4g}"])
    for t in getattr(result, "tiles", ()):        # the kappa = 0 rows: radius "inf" (flat)
        p = t.profile
        for i, th in enumerate(p.theta_deg):
            for c, name in enumerate(names):
                raw = p.raw[i, c]
                w.writerow([t.id, "inf", f"{th:.2f}", "" if not np.isfinite(raw) else f"{raw:.6g}",
                            f"{p.corrected[i, c]:.6g}", f"{p.stderr[i, c]:.4g}", int(p.count[i]), _state(p, i), name,
                            "" if not np.isfinite(p.min_phi_deg[i]) else f"{p.min_phi_deg[i]:.1f}",
                            int(bool(p.modelled[i])), f"{p.model_stderr[i, c]:.4g}"])
    return buf.getvalue()


def write_summary(result: CalibrationResult, out_dir: Path, *, lut_report: dict | None = None,
                  material: dict | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    summary = summary_dict(result, lut_report=lut_report, material=material)
    text = profiles_csv(result)
    write_json_atomic(out_dir / "summary.json", summary)
    write_text_atomic(out_dir / "profiles.csv", text)
    return [out_dir / "summary.json", out_dir / "profiles.csv"]


# --------------------------------------------------------------------------- calib/ as one set
#: What calibrate writes into its output folder; a folder holding anything else is not replaced.
PRODUCT_FILES = ("summary.json", "profiles.csv", "lut.exr", "lut.json", "lut_sigma.exr", "lut_sigma.json",
                 "lut_mask.png", "report.html")
STAGING_MARK = ".tmp-"      # calib.tmp-<pid>-<random>: the new set while it is written
ASIDE_MARK = ".old-"        # .calib.old-<pid>-<random>: the old set between two renames (no RENAME_EXCHANGE)


def leftover_outputs(out: Path) -> list[Path]:
    """Folders an interrupted calibrate left beside ``out`` (its staging and set-aside folders)."""
    out = Path(out)
    try:
        entries = list(out.parent.iterdir())
    except OSError:
        return []
    return sorted(p for p in entries if p.is_dir() and not p.is_symlink()
                  and (p.name.startswith(out.name + STAGING_MARK) or p.name.startswith(f".{out.name}{ASIDE_MARK}")))


@contextlib.contextmanager
def output_set(out: Path, *, say=None) -> Iterator[Path]:
    """Write calibrate's products as one set: yields a fresh folder beside ``out`` to write into,
    and on success swaps it in whole; on any exception (or a kill) ``out`` is left as it was.

    - a lock: an flock on the folder that holds ``out`` (the session folder for ``calib/``; no lock
      file, so a refused run leaves nothing behind; the kernel drops it when the process dies, and
      ``acquire run`` takes the same one, so a session is not calibrated while it is captured). A
      second calibrate into the same folder is refused at once with one line rather than made to
      wait: a calibration takes seconds to minutes and its result would replace the first's
      anyway, so the person is told another one is running instead of seeing a silent pause;
    - leftovers of killed runs (``NAME.tmp-*``, ``.NAME.old-*``) are removed under that lock and
      reported through ``say``; ``acquire status`` lists them too;
    - the swap is one ``renameat2(RENAME_EXCHANGE)`` where the kernel has it (a reader sees the old
      set or the new, never neither), else two renames (old aside, new in) with a window in which
      ``out`` is missing, never mixed; the old set is then removed;
    - ``out`` must be absent, or a folder holding only :data:`PRODUCT_FILES`: a folder with other
      files (``--out ~/Desktop``) is refused, not replaced.

    Raises
    ------
    UserError
        Another calibrate holds the lock; ``out`` is a file; ``out`` holds other files.
    """
    import fcntl
    import os
    import secrets
    import shutil

    out = Path(out)
    if out.is_symlink():                 # calib/ linked to another disk: replace the folder it points to
        out = Path(os.path.realpath(out))
    say = say or (lambda text: None)
    if out.exists() and not out.is_dir():
        raise UserError(str(out), "exists and is not a folder", hint="choose another --out")
    if out.is_dir():
        others = sorted(p.name for p in out.iterdir() if p.name not in PRODUCT_FILES)
        if others:
            raise UserError(str(out), f"holds files calibrate did not write ({', '.join(others[:3])}"
                            f"{', ...' if len(others) > 3 else ''}); the output folder is replaced as a whole",
                            hint="move them away, or choose an empty or new --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(out.parent, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise UserError(str(out), f"another 'calibrate' (or an 'acquire run') is using {out.parent}",
                                hint="wait for it to finish (a calibrate's results replace this folder), "
                                     "then run again") from None
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):   # no locks here: go on
                raise
        for old in leftover_outputs(out):
            shutil.rmtree(old, ignore_errors=True)
            say(f"removed a leftover of an interrupted calibrate: {old}")
        staging = out.parent / f"{out.name}{STAGING_MARK}{os.getpid()}-{secrets.token_hex(4)}"
        staging.mkdir()
        try:
            yield staging
            _fsync_tree(staging)
            _swap_in(staging, out)
        finally:
            shutil.rmtree(staging, ignore_errors=True)     # the new set on failure, the old one after a swap
    finally:
        os.close(fd)


def _fsync_tree(folder: Path) -> None:
    import os
    for p in folder.iterdir():
        with open(p, "rb") as fh:
            os.fsync(fh.fileno())
    fsync_dir(folder)


def _swap_in(staging: Path, out: Path) -> None:
    """Put ``staging`` at ``out``; the old ``out`` (if any) ends at ``staging`` (removed by the caller)."""
    import os
    import secrets

    if out.exists() and _rename_exchange(staging, out):
        fsync_dir(out.parent)
        return
    if out.exists():
        aside = out.parent / f".{out.name}{ASIDE_MARK}{os.getpid()}-{secrets.token_hex(4)}"
        os.rename(out, aside)
        os.rename(staging, out)
        os.rename(aside, staging)
    else:
        os.rename(staging, out)
    fsync_dir(out.parent)


def _rename_exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    import ctypes
    import os
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))
