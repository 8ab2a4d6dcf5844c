"""The composition of the ``calibrate`` command: a ``CalibrationResult`` to profile rows, the LUT
built from them, and every product written whole.

This is where calibration (images to profiles) hands over to the LUT (profile rows to tables to
files); calibrate never imports lut, and lut never sees a calibration result, only its rows.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from calibrate.material import fit_material
from core.engine_profiles import engine_profile, relative_difference
from core.errors import UserError
from calibrate.outputs import write_summary
from calibrate.pipeline import CalibrationResult
from lut.build import DEFAULT_METHOD, BuiltLut, ProfileRow, anchor_eta_from, build_lut
from lut.extend import extend_with_material
from lut.fits import fit_burley
from lut.writers import write_lut_files


@dataclass(frozen=True)
class Products:
    built: BuiltLut
    rows: list
    material: Material | None = None          # with calibrate --material


def profile_rows(result: CalibrationResult) -> list[ProfileRow]:
    rows = []
    for s in sorted(result.spheres, key=lambda s: 1.0 / s.spec.radius_mm):
        p = s.profile
        rows.append(ProfileRow(kappa_per_mm=1.0 / s.spec.radius_mm, theta_deg=p.theta_deg, values=p.corrected,
                               stderr=p.stderr, measured=p.measured, theta_measured_deg=s.theta_measured_deg,
                               modelled=p.modelled, model_stderr=p.model_stderr, material=p.material))
    for t in getattr(result, "tiles", ()):       # a flat tile: the kappa = 0 row, measured (the builder's anchor)
        p = t.profile
        rows.insert(0, ProfileRow(kappa_per_mm=0.0, theta_deg=p.theta_deg, values=p.corrected, stderr=p.stderr,
                                  measured=p.measured, theta_measured_deg=t.theta_measured_deg, modelled=p.modelled,
                                  model_stderr=p.model_stderr))
    return rows


def flat_shape_of(result: CalibrationResult):
    """The flat limit's theta shape calibrate found (``result.flat_shape``, from the fitted medium with a light
    sweep) as lut.build takes it, (theta_deg, shape), or None (the slab's Ft cos(theta))."""
    fs = getattr(result, "flat_shape", None)
    return (fs["theta_deg"], fs["shape"]) if fs else None


def fit_rows_material(rows: list[ProfileRow], view_falloff: dict | None, *, mode: str = "global",
                      forward: str = "mc"):
    """The medium fitted to the rows (calibrate.material), eta from the Fresnel view fit where there is one
    (forward "mc": the surrogate nearest to it)."""
    eta = anchor_eta_from(view_falloff) if view_falloff else None
    if forward == "mc":
        src = (f"(the surrogate's nearest the Fresnel view fit's {eta:.3g})" if eta is not None else None)
    else:
        src = "from the Fresnel view fit" if eta is not None else None
    return fit_material(rows, eta=eta, eta_source=src, mode=mode, forward=forward)


@dataclass(frozen=True)
class Material:
    """calibrate --material: the fitted medium. Forward "mc" (default): one fit, one global scale, whose own
    rows fill the LUT above the spheres. Forward "dipole": the medium fitted with one scale (``medium``: its
    absolute theta shape) and with one scale per theta bin (``curvature``: how the rows change with
    curvature, which the LUT above the spheres comes from; docs/METHOD.md)."""
    medium: object
    curvature: object | None = None
    engine_profiles: dict | None = None       # summary.json material.engine_profiles (engine_profiles_summary)

    @property
    def extension_fit(self):
        """The fit the LUT above the spheres comes from."""
        return self.curvature if self.curvature is not None else self.medium

    @property
    def fits(self) -> tuple:
        return (self.medium,) if self.curvature is None else (self.medium, self.curvature)

    @property
    def warnings(self) -> tuple:
        """Every fit's warnings (the curvature fit's are the LUT extension's), each message once."""
        seen, out = set(), []
        for w in (w for f in self.fits for w in f.warnings):
            if str(w) not in seen:
                seen.add(str(w))
                out.append(w)
        return tuple(out)

    def to_summary(self) -> dict:
        out = self.medium.to_summary()
        if self.curvature is not None:
            out["curvature"] = self.curvature.to_summary()
        if self.engine_profiles is not None:
            out["engine_profiles"] = self.engine_profiles
        return out


def medium_profile(fit):
    """The engines' Burley parameters of a fitted medium (core.engine_profiles), with the fit's covariance
    of (ln diffusion length, ln transport mfp) per channel carried to A, the mean free path and d."""
    c = len(fit.channels)
    cov = np.asarray(fit.covariance, dtype=np.float64)
    per = np.stack([cov[np.ix_([k, c + k], [k, c + k])] for k in range(c)])
    return engine_profile(fit.sigma_s_prime_per_mm, fit.sigma_a_per_mm, fit.eta, channels=fit.channels,
                          log_covariance=per)


def engine_profiles_summary(fit, lut) -> dict:
    """summary.json's ``material.engine_profiles``: the HDRP and Unreal profiles derived from the fitted
    medium (``fit``, mode global), beside Burley's d fitted to the LUT itself on spheres (lut.fits, what
    ``lut export --preset unity`` writes), and how far the two d lie apart per channel."""
    prof = medium_profile(fit)
    curve = fit_burley(lut)
    names = prof.channels
    d_lut = list(curve.d_mm[:len(names)])
    return {"medium": prof.to_summary(),
            "lut_fit": {"d_mm": dict(zip(names, map(float, d_lut))),
                        "rms_error": dict(zip(names, map(float, curve.rms_error[:len(names)]))),
                        "max_error": dict(zip(names, map(float, curve.max_error[:len(names)]))),
                        "kappa_top_per_mm": float(curve.kappa_top_per_mm), "hdrp": curve.hdrp(1000.0)},
            "d_relative_difference": dict(zip(names, relative_difference(prof.d_mm, d_lut)))}


def fit_material_products(rows: list[ProfileRow], view_falloff: dict | None, *, forward: str = "mc") -> Material:
    if forward == "mc":
        return Material(fit_rows_material(rows, view_falloff, forward="mc"))
    return Material(fit_rows_material(rows, view_falloff, forward="dipole"),
                    fit_rows_material(rows, view_falloff, mode="curvature", forward="dipole"))


def extend_products(built: BuiltLut, mat, rows: list[ProfileRow] | None = None) -> BuiltLut:
    """The LUT's rows above the most curved sphere from the fitted medium (lut.extend), when there are any.

    Forward "dipole": the top sphere's row plus the fitted dipole's change from it. Forward "mc": the fitted
    medium's own rows, blended from the top sphere's measured row over one sphere spacing in kappa (the two
    most curved spheres'), so the table is continuous there (calibrate.material.MaterialFit.extension)."""
    if getattr(mat, "forward", "dipole") != "mc":
        return extend_with_material(built, mat.delta_rows, description=f"the fitted material ({mat.model})")
    import numpy as np

    spheres = sorted((r for r in rows or () if r.kappa_per_mm > 0), key=lambda r: r.kappa_per_mm)
    if len(spheres) < 2:
        raise ValueError("rows: the material extension needs at least 2 spheres")
    top = spheres[-1]
    blend = top.kappa_per_mm - spheres[-2].kappa_per_mm
    values = np.asarray(top.values, dtype=np.float64)

    def model_delta(kappa, k_top, theta):
        tv = np.stack([np.interp(theta, top.theta_deg, np.where(np.isfinite(values[:, c]), values[:, c], 0.0))
                       for c in range(values.shape[1])], axis=1)
        return mat.extension(kappa, k_top, theta, tv, blend_dkappa_per_mm=blend)

    also = "".join(f" and g {e.g:g}, eta {e.eta:.3g}" for e in getattr(mat, "equivalent", ()))
    what = f"{mat.model}{also}: their mean, the rows do not tell them apart" if also else mat.model
    return extend_with_material(built, model_delta, description=f"the fitted material ({what})")


def build_products(result: CalibrationResult, *, width: int = 181, height: int = 64,
                   kappa_max_per_mm: float = 0.07, method: str = DEFAULT_METHOD, material: bool = False,
                   material_model: str = "mc") -> Products:
    """Rows, the LUT and, with ``material``, the fitted medium and the LUT above the spheres from it."""
    rows = profile_rows(result)
    vf = {k: v for k, v in result.falloff.params.items()}
    built = build_lut(rows, width=width, height=height, kappa_max_per_mm=kappa_max_per_mm, method=method,
                      gray=result.options.channels != "rgb", view_falloff=vf, anchor_eta=anchor_eta_from(vf),
                      source={"session": result.session.name, "material": result.session.material},
                      flat_shape=flat_shape_of(result))
    fs = getattr(result, "flat_shape", None)
    if fs and fs.get("note"):
        built.report["notes"].append(fs["note"])
    pole = getattr(result, "pole_fill", None)
    if pole and pole.get("note"):                 # how the lit pole one light did not see was filled
        built.report["notes"].append(pole["note"])
    if getattr(result, "tiles", None):
        built.report["notes"].append(f"kappa = 0: measured on tile {', '.join(t.id for t in result.tiles)} "
                                     "(the flat limit is not derived from the spheres)")
    mat = None
    if material:
        try:
            mat = fit_material_products(rows, vf, forward=material_model)
            built = extend_products(built, mat.extension_fit, rows)
        except ValueError as exc:
            hint = ("photograph at least 2 spheres of different radii, or calibrate without --material"
                    if "spheres" in str(exc) else "calibrate without --material, and report the message")
            raise UserError(str(result.session.path), f"--material: {exc}", hint=hint) from None
        built.report["notes"] += [f.describe() for f in mat.fits]
        try:
            mat = replace(mat, engine_profiles=engine_profiles_summary(mat.medium, built.lut))
        except ValueError as exc:         # a medium outside the albedo table (eta), or lengths that overflow:
            built.report["notes"].append(f"engine profiles not derived from the fitted material: {exc}")
        built.report["notes"].extend(str(w) for w in mat.warnings)
    return Products(built=built, rows=rows, material=mat)


def write_products(result: CalibrationResult, products: Products, out_dir: Path, *, half: bool = False) -> list[Path]:
    """Write summary.json, profiles.csv, lut.exr + lut.json, lut_sigma.exr, lut_mask.png into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    material = None if products.material is None else products.material.to_summary()
    files = write_summary(result, out_dir, lut_report=products.built.report, material=material)
    files += write_lut_files(products.built, out_dir, half=half)
    return files
