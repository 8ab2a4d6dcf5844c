"""The curvature a scene uses, to export only the part of the LUT it needs (core + one IO function).

A scene's meshes are in scene units; the LUT is in 1/mm. With ``S`` millimetres per scene unit,
a vertex of mean curvature ``H`` (1/unit) reads the LUT at ``kappa = |H| / S`` (1/mm), exactly as
the shader snippets do (``abs(kappa_per_unit) / CDRF_SCALE_MM_PER_UNIT``). Each vertex counts
with its mixed Voronoi area in mm^2, so large flat walls and small curved ears weigh what they
cover on screen, not how many vertices they have.

:func:`scene_kappa_range` picks the exported range: the area-weighted quantiles
``q_lo .. q_hi`` of |kappa| over all meshes, widened by a margin, clipped to the LUT; it reports
what it leaves out and, per mesh, the fraction of area beyond the measured range.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import UserError
from lut.curvature import vertex_areas, vertex_mean_curvature, weighted_quantiles
from lut.mesh import load_mesh

#: Area quantiles that bound the exported range (the rest reads the edge rows, clamped).
QUANTILES = (0.005, 0.995)
#: The range is widened by this fraction of its width on each side ...
MARGIN_FRACTION = 0.1
#: ... and by at least this fraction of its upper end (a sphere gets a range, not a point) ...
MIN_HALF_WIDTH_FRACTION = 0.02
#: ... and at least this much (1/mm).
MIN_HALF_WIDTH_PER_MM = 1e-4
#: A mesh is warned about when this fraction of its area or more lies above the measured range.
WARN_AREA_FRACTION = 1e-3


@dataclass(frozen=True)
class MeshCurvature:
    """One mesh's curvature in LUT units.

    Attributes
    ----------
    name : str
    kappa_per_mm : ndarray (V,)
        |mean curvature| / scale, 1/mm.
    area_mm2 : ndarray (V,)
        Mixed Voronoi vertex areas times scale^2.
    concave_fraction : float
        Fraction of the area where the signed curvature is negative (the shader uses |kappa|).
    warnings : tuple of str
        From loading and cleaning the mesh.
    """
    name: str
    kappa_per_mm: np.ndarray
    area_mm2: np.ndarray
    concave_fraction: float = 0.0
    warnings: tuple = ()

    @property
    def total_area_mm2(self) -> float:
        return float(self.area_mm2.sum())

    def area_fraction(self, mask: np.ndarray) -> float:
        total = self.total_area_mm2
        return float(self.area_mm2[mask].sum() / total) if total > 0 else 0.0


def mesh_curvature(vertices, faces, *, scale_mm_per_unit: float, name: str = "mesh",
                   method: str = "rusinkiewicz", smooth_iterations: int = 0, warnings=()) -> MeshCurvature:
    """Per-vertex |kappa| in 1/mm and vertex areas in mm^2 of a mesh in scene units.

    Examples
    --------
    >>> from lut.mesh import icosphere
    >>> m = icosphere(0.02, 3)                 # a 20 mm sphere modelled in metres
    >>> c = mesh_curvature(m.vertices, m.faces, scale_mm_per_unit=1000.0)
    >>> round(float(c.kappa_per_mm.mean()), 6)
    0.05
    """
    if not (np.isfinite(scale_mm_per_unit) and scale_mm_per_unit > 0):
        raise ValueError(f"scale_mm_per_unit: expected a finite number > 0, got {scale_mm_per_unit!r}")
    h = vertex_mean_curvature(vertices, faces, method=method, smooth_iterations=smooth_iterations)
    area = vertex_areas(vertices, faces) * scale_mm_per_unit ** 2
    total = float(area.sum())
    concave = float(area[h < 0].sum() / total) if total > 0 else 0.0
    return MeshCurvature(name=name, kappa_per_mm=np.abs(h) / scale_mm_per_unit, area_mm2=area,
                         concave_fraction=concave, warnings=tuple(warnings))


def load_scene_curvature(paths, *, scale_mm_per_unit: float, method: str = "rusinkiewicz") -> list[MeshCurvature]:
    """Load each mesh file (:func:`lut.mesh.load_mesh`: UserError for bad files) and measure its curvature."""
    out = []
    for p in paths:
        mesh = load_mesh(p)
        if len(mesh.faces) == 0:
            raise UserError(str(p), "no faces left after dropping degenerate ones, expected a triangle mesh")
        out.append(mesh_curvature(mesh.vertices, mesh.faces, scale_mm_per_unit=scale_mm_per_unit, name=str(p),
                                  method=method, warnings=mesh.warnings))
    return out


@dataclass(frozen=True)
class SceneRange:
    """What :func:`scene_kappa_range` chose and why.

    Attributes
    ----------
    kappa_min_per_mm, kappa_max_per_mm : float
        The range to export.
    quantile_per_mm : (float, float)
        The area quantiles of |kappa| before the margin.
    lut_range_per_mm : (float, float)
        The input LUT's range.
    measured_max_per_mm : float
        Above it the LUT is extrapolated (clamped to the most curved sphere).
    measured_min_per_mm : float
        Below it (the least curved sphere) the LUT is interpolated towards the flat limit, kappa = 0.
    above_measured_fraction, below_measured_fraction : float
        Fraction of the scene's area above ``measured_max_per_mm`` (held at the last measured row)
        and below ``measured_min_per_mm``.
    below_fraction, above_fraction : float
        Fraction of the scene's area below and above the exported range (reading the edge rows).
    per_mesh : list of dict
        name, area_mm2, kappa quantiles, fraction below / above the exported range, fraction above
        the measured range, its maximum kappa.
    warnings : list of str
    """
    kappa_min_per_mm: float
    kappa_max_per_mm: float
    quantile_per_mm: tuple
    lut_range_per_mm: tuple
    measured_max_per_mm: float
    below_fraction: float
    above_fraction: float
    per_mesh: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    measured_min_per_mm: float = 0.0
    above_measured_fraction: float = 0.0
    below_measured_fraction: float = 0.0

    def describe(self) -> list[str]:
        """Lines for a person: the range, what was left out, per mesh."""
        lo, hi = self.lut_range_per_mm
        a, b = self.kappa_min_per_mm, self.kappa_max_per_mm
        kept = (b - a) / (hi - lo)
        lines = [f"scene curvature (area quantiles {QUANTILES[0]:.1%}..{QUANTILES[1]:.1%}): "
                 f"{self.quantile_per_mm[0]:.4g}..{self.quantile_per_mm[1]:.4g} /mm; exporting kappa "
                 f"{a:.4g}..{b:.4g} /mm of the LUT's {lo:.4g}..{hi:.4g} /mm ({kept:.1%} of its range)"]
        left = []
        if a > lo:
            left.append(f"{lo:.4g}..{a:.4g} /mm")
        if b < hi:
            left.append(f"{b:.4g}..{hi:.4g} /mm")
        lines.append(f"left out: {'kappa ' + ' and '.join(left) if left else 'nothing of the LUT'}; "
                     f"{self.below_fraction:.2%} of the scene's area lies below and {self.above_fraction:.2%} above "
                     "the exported range (they read its edge rows)")
        lines.append(f"measured range {self.measured_min_per_mm:.4g}..{self.measured_max_per_mm:.4g} /mm (the spheres): "
                     f"{self.above_measured_fraction:.2%} of the scene's area lies above it (held at the last measured "
                     f"row), {self.below_measured_fraction:.2%} below it (between the flat limit and the least curved "
                     "sphere)")
        for m in self.per_mesh:
            lines.append(f"  {m['name']}: {m['area_mm2']:.4g} mm^2, kappa {m['kappa_q_per_mm'][0]:.4g}..{m['kappa_q_per_mm'][1]:.4g}"
                         f" /mm (median {m['kappa_median_per_mm']:.4g}), {m['below']:.2%} below / {m['above']:.2%} above "
                         f"the export; {m['beyond_measured']:.2%} above / {m['below_measured']:.2%} below the measured "
                         "range")
        return lines


def scene_kappa_range(meshes: list[MeshCurvature], *, lut_kappa_min_per_mm: float, lut_kappa_max_per_mm: float,
                      measured_max_per_mm: float | None = None, measured_min_per_mm: float | None = None,
                      quantiles=QUANTILES, margin_fraction: float = MARGIN_FRACTION) -> SceneRange:
    """The kappa range a scene needs, with what it leaves out and warnings past the measured range.

    Parameters
    ----------
    meshes : list of MeshCurvature
    lut_kappa_min_per_mm, lut_kappa_max_per_mm : float
        The input LUT's range; the result lies inside it.
    measured_max_per_mm : float, optional
        The most curved measured sphere (default ``lut_kappa_max_per_mm``).
    measured_min_per_mm : float, optional
        The least curved measured sphere (default ``lut_kappa_min_per_mm``).

    Examples
    --------
    >>> import numpy as np
    >>> m = MeshCurvature("sphere", np.full(10, 0.05), np.ones(10))
    >>> r = scene_kappa_range([m], lut_kappa_min_per_mm=0.0, lut_kappa_max_per_mm=0.07)
    >>> round(r.kappa_min_per_mm, 4), round(r.kappa_max_per_mm, 4)
    (0.049, 0.051)
    """
    if not meshes:
        raise ValueError("meshes: expected at least one mesh")
    if not lut_kappa_max_per_mm > lut_kappa_min_per_mm >= 0:
        raise ValueError("lut_kappa_min_per_mm, lut_kappa_max_per_mm: expected 0 <= min < max")
    top = lut_kappa_max_per_mm if measured_max_per_mm is None else float(measured_max_per_mm)
    bottom = lut_kappa_min_per_mm if measured_min_per_mm is None else float(measured_min_per_mm)
    k = np.concatenate([m.kappa_per_mm for m in meshes])
    w = np.concatenate([m.area_mm2 for m in meshes])
    if not w.sum() > 0:
        raise ValueError("meshes: zero total area")
    q_lo, q_hi = (float(v) for v in weighted_quantiles(k, w, quantiles))
    half = max(margin_fraction * (q_hi - q_lo), MIN_HALF_WIDTH_FRACTION * q_hi, MIN_HALF_WIDTH_PER_MM)
    a = max(q_lo - half, lut_kappa_min_per_mm)
    b = min(q_hi + half, lut_kappa_max_per_mm)
    if not b > a:                           # the whole scene lies beyond one end of the LUT
        span = max(2.0 * half, 1e-6)
        if q_lo >= lut_kappa_max_per_mm:
            b, a = lut_kappa_max_per_mm, max(lut_kappa_max_per_mm - span, lut_kappa_min_per_mm)
        else:
            a, b = lut_kappa_min_per_mm, min(lut_kappa_min_per_mm + span, lut_kappa_max_per_mm)
    per_mesh, warnings = [], []
    for m in meshes:
        q = weighted_quantiles(m.kappa_per_mm, m.area_mm2, [quantiles[0], 0.5, quantiles[1]])
        beyond = m.kappa_per_mm > top
        frac = m.area_fraction(beyond)
        per_mesh.append({"name": m.name, "area_mm2": m.total_area_mm2,
                         "kappa_q_per_mm": [float(q[0]), float(q[2])], "kappa_median_per_mm": float(q[1]),
                         "below": m.area_fraction(m.kappa_per_mm < a), "above": m.area_fraction(m.kappa_per_mm > b),
                         "beyond_measured": frac, "below_measured": m.area_fraction(m.kappa_per_mm < bottom),
                         "kappa_max_per_mm": float(m.kappa_per_mm[m.area_mm2 > 0].max()),
                         "concave": m.concave_fraction})
        if frac >= WARN_AREA_FRACTION:
            warnings.append(f"{m.name}: {frac:.1%} of its area has kappa above the measured range "
                            f"({top:.4g} /mm; up to {per_mesh[-1]['kappa_max_per_mm']:.4g} /mm): the LUT is "
                            "extrapolated there (the most curved sphere's row)")
    total = float(w.sum())
    return SceneRange(kappa_min_per_mm=float(a), kappa_max_per_mm=float(b), quantile_per_mm=(q_lo, q_hi),
                      lut_range_per_mm=(float(lut_kappa_min_per_mm), float(lut_kappa_max_per_mm)),
                      measured_max_per_mm=top, below_fraction=float(w[k < a].sum() / total),
                      above_fraction=float(w[k > b].sum() / total), per_mesh=per_mesh, warnings=warnings,
                      measured_min_per_mm=bottom, above_measured_fraction=float(w[k > top].sum() / total),
                      below_measured_fraction=float(w[k < bottom].sum() / total))
