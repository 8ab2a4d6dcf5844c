"""Per-vertex mean curvature of triangle meshes (core: arrays in, arrays out), and its file cache.

Conventions
-----------
- ``vertices`` is ``(V, 3)`` float, in mesh units (the LUT wants millimetres: scale first, or divide
  by ``scene_scale_mm_per_unit``); ``faces`` is ``(F, 3)`` integer indices into ``vertices``,
  counter-clockwise seen from outside, so the face normal ``(v1 - v0) x (v2 - v0)`` points out.
- Mean curvature ``H = (k1 + k2) / 2`` in 1/(mesh unit), positive where the surface bends away from
  its outward normal: a sphere of radius ``r`` gives ``+1/r``, a saddle ``0``, a dent ``< 0``.
- No function here returns NaN or Inf. Faces whose area is zero to rounding (``2A <= 1e-12 *
  longest_edge**2``, repeated indices included) are ignored; a vertex that no valid face uses
  (isolated) gets curvature 0 and area 0 (:func:`count_unused_vertices` tells how many).
- Duplicate vertices are not welded here: two copies of a point are two vertices, and a seam of
  them is a boundary (see :func:`vertex_mean_curvature`, Notes). :func:`lut.mesh.load_mesh`
  welds them.

The only file access is :func:`cached_vertex_curvature`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from core.fileio import atomic_path

class MeshArrays(Protocol):
    """What this module reads of a mesh (:class:`lut.mesh.Mesh` has it; lut.mesh stands on this module)."""
    vertices: np.ndarray
    faces: np.ndarray


METHODS = ("rusinkiewicz", "cotangent")
#: Bump when an estimator changes, so that cached curvature from older code is recomputed.
ALGORITHM_VERSION = "1"
#: A face is degenerate when ``2 * area <= DEGENERATE_SINE * longest_edge**2``.
DEGENERATE_SINE = 1e-12


# --------------------------------------------------------------------------------------------
# geometry helpers


def _as_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces: expected shape (F, 3), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces: expected integer indices, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    if not np.isfinite(v).all():
        raise ValueError(f"vertices: {int((~np.isfinite(v)).any(axis=1).sum())} rows hold NaN or Inf")
    return v, f


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot of component arrays shaped (3, ...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True)
class _FaceGeometry:
    """Per-face quantities of a block of faces, stored component-first for speed.

    Corner ``i`` of a face is vertex ``faces[:, i]``; edge ``i`` is opposite it,
    ``e_i = p[i+2] - p[i+1]`` (indices mod 3).
    """
    points: np.ndarray        # (3 corners, 3 xyz, F)
    edges: np.ndarray         # (3 edges, 3 xyz, F)
    len2: np.ndarray          # (3, F): squared edge lengths
    cross: np.ndarray         # (3 xyz, F): (p1 - p0) x (p2 - p0), length 2A; 0 on invalid faces
    double_area: np.ndarray   # (F,): 2A; 0 on invalid faces
    valid: np.ndarray         # (F,) bool: not degenerate
    cot: np.ndarray           # (3, F): cotangent of the angle at corner i (0 on invalid faces)
    corner_area: np.ndarray   # (3, F): mixed Voronoi area of corner i (Meyer et al. 2003, fig. 4)


def _face_geometry(vt: np.ndarray, f: np.ndarray) -> _FaceGeometry:
    """Geometry of faces ``f`` (F, 3) over vertices ``vt`` given component-first, (3, V)."""
    p = np.stack([vt[:, f[:, 0]], vt[:, f[:, 1]], vt[:, f[:, 2]]])   # (3 corners, 3 xyz, F)
    edges = np.stack([p[2] - p[1], p[0] - p[2], p[1] - p[0]])
    len2 = np.stack([_dot(edges[i], edges[i]) for i in range(3)])
    cross = _cross(edges[2], -edges[1])                        # (p1 - p0) x (p2 - p0)
    double_area = np.sqrt(_dot(cross, cross))
    valid = double_area > DEGENERATE_SINE * len2.max(axis=0)
    cross = np.where(valid, cross, 0.0)
    double_area = np.where(valid, double_area, 0.0)
    # At corner i the edges leaving it are p[i+1] - p[i] = e_{i+2} and p[i+2] - p[i] = -e_{i+1}.
    dots = np.stack([-_dot(edges[(i + 2) % 3], edges[(i + 1) % 3]) for i in range(3)])
    cot = dots * np.where(valid, 1.0 / np.where(valid, double_area, 1.0), 0.0)
    area = 0.5 * double_area
    # Meyer et al. 2003, section 3.3 / fig. 4: Voronoi area where the triangle is not obtuse,
    # else half the area for the obtuse corner and a quarter for the other two.
    voronoi = np.stack([len2[(i + 1) % 3] * cot[(i + 1) % 3] + len2[(i + 2) % 3] * cot[(i + 2) % 3]
                        for i in range(3)]) / 8.0
    obtuse_here = dots < 0.0
    corner_area = np.where(obtuse_here.any(axis=0), np.where(obtuse_here, area / 2.0, area / 4.0), voronoi)
    corner_area = np.where(valid, np.maximum(corner_area, 0.0), 0.0)
    return _FaceGeometry(p, edges, len2, cross, double_area, valid, cot, corner_area)


#: Faces per block: the per-face temporaries of a block stay in the CPU cache (2-3x faster on
#: a 2M-face mesh than whole-array numpy).
_BLOCK = 1 << 14


def _blocks(n: int):
    for start in range(0, n, _BLOCK):
        yield slice(start, min(start + _BLOCK, n))


def _corner_sum(f: np.ndarray, values: np.ndarray, n_vertices: int) -> np.ndarray:
    """Sum per-corner ``values`` shaped (3 corners, F) or (3 corners, k, F) onto vertices: (V,) or (V, k)."""
    idx = np.ascontiguousarray(f.T).ravel()
    if values.ndim == 2:
        return np.bincount(idx, weights=values.ravel(), minlength=n_vertices)
    return np.stack([np.bincount(idx, weights=np.ascontiguousarray(values[:, k]).ravel(),
                                 minlength=n_vertices) for k in range(values.shape[1])], axis=1)


def _normalize(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows of (N, 3); zero rows stay zero. Returns (unit, nonzero)."""
    length = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = length > 0.0
    return n * np.where(ok, 1.0 / np.where(ok, length, 1.0), 0.0)[:, None], ok


def _unit_normals(vt: np.ndarray, f: np.ndarray, weighting: str) -> np.ndarray:
    """Unit vertex normals (V, 3) from faces ``f``; ``weighting`` "area" or "max"."""
    n_v = vt.shape[1]
    corner = np.empty((3, 3, len(f)))
    for sl in _blocks(len(f)):
        geo = _face_geometry(vt, f[sl])
        if weighting == "area":
            corner[:, :, sl] = geo.cross[None]
        else:
            # Max 1999, "Weights for computing vertex normals from facet normals":
            # cross / (|a|^2 |b|^2) over the two edges at the corner, exact on a sphere.
            denom = np.stack([geo.len2[(i + 1) % 3] * geo.len2[(i + 2) % 3] for i in range(3)])
            w = np.where(geo.valid, 1.0 / np.where(geo.valid, denom, 1.0), 0.0)
            corner[:, :, sl] = geo.cross[None] * w[:, None]
    n, ok = _normalize(_corner_sum(f, corner, n_v))
    if not ok.all():
        # Face normals that cancel (a non-manifold fold): take one adjacent face's normal.
        geo = _face_geometry(vt, f)
        fn, _ = _normalize(np.ascontiguousarray(geo.cross.T))
        idx = np.ascontiguousarray(f.T).ravel()
        corners = np.flatnonzero(np.tile(geo.valid, 3) & ~ok[idx])
        n[idx[corners]] = fn[corners % len(f)]
    return n


def _component_first(v: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(v.T)


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Positions, any length unit.
    faces : array_like, shape (F, 3)
        Counter-clockwise vertex indices (outward normals).

    Returns
    -------
    ndarray, shape (V, 3), float64
        Unit normals: the sum of the adjacent faces' ``(v1 - v0) x (v2 - v0)``, normalised. Where
        these cancel, one adjacent face's normal; ``(0, 0, 0)`` for a vertex no valid face uses.

    Examples
    --------
    >>> vertex_normals([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])[0]
    array([0., 0., 1.])
    """
    v, f = _as_arrays(vertices, faces)
    return _unit_normals(_component_first(v), f, "area")


def vertex_areas(vertices, faces) -> np.ndarray:
    """Mixed Voronoi area of each vertex (Meyer, Desbrun, Schroeder, Barr 2003, section 3.3, fig. 4).

    The areas tile the surface: their sum is the total area of the valid faces.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3)

    Returns
    -------
    ndarray, shape (V,), float64
        Area in (mesh unit)^2; 0 for a vertex no valid face uses.

    Examples
    --------
    >>> vertex_areas([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]]).round(3)
    array([1. , 0.5, 0.5])
    """
    v, f = _as_arrays(vertices, faces)
    return _vertex_areas(_component_first(v), f)


def _vertex_areas(vt: np.ndarray, f: np.ndarray) -> np.ndarray:
    area = np.empty((3, len(f)))
    for sl in _blocks(len(f)):
        area[:, sl] = _face_geometry(vt, f[sl]).corner_area
    return _corner_sum(f, area, vt.shape[1])


def _valid_faces(vt: np.ndarray, f: np.ndarray) -> np.ndarray:
    valid = np.empty(len(f), dtype=bool)
    for sl in _blocks(len(f)):
        valid[sl] = _face_geometry(vt, f[sl]).valid
    return valid


def degenerate_face_mask(vertices, faces) -> np.ndarray:
    """True for faces whose area is zero to rounding: ``2A <= 1e-12 * longest_edge**2`` (F,).

    A face with a repeated vertex index is one of them.

    Examples
    --------
    >>> degenerate_face_mask([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 1, 3]])
    array([ True, False])
    """
    v, f = _as_arrays(vertices, faces)
    return ~_valid_faces(_component_first(v), f)


def count_unused_vertices(vertices, faces) -> int:
    """Number of vertices that no valid (non-degenerate) face uses: their curvature is reported as 0.

    Examples
    --------
    >>> count_unused_vertices([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], [[0, 1, 2]])
    1
    """
    v, f = _as_arrays(vertices, faces)
    used = np.zeros(len(v), dtype=bool)
    used[f[_valid_faces(_component_first(v), f)].ravel()] = True
    return int((~used).sum())


def edge_face_counts(faces, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The undirected edges of a mesh and how many faces use each.

    Parameters
    ----------
    faces : array_like, shape (F, 3)
    n_vertices : int

    Returns
    -------
    edges : ndarray, shape (E, 2), int64
        ``edges[:, 0] < edges[:, 1]``.
    counts : ndarray, shape (E,), int64
        1: boundary edge, 2: manifold interior edge, more: non-manifold edge.

    Examples
    --------
    >>> edge_face_counts([[0, 1, 2], [0, 2, 3]], 4)[1]
    array([1, 2, 1, 1, 1])
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keys, counts = np.unique(lo * np.int64(n_vertices) + hi, return_counts=True)
    return np.stack([keys // n_vertices, keys % n_vertices], axis=1), counts


def boundary_vertex_mask(faces, n_vertices: int) -> np.ndarray:
    """True for vertices on a boundary edge (an edge only one face uses), shape (V,).

    Examples
    --------
    >>> boundary_vertex_mask([[0, 1, 2]], 4)
    array([ True,  True,  True, False])
    """
    edges, counts = edge_face_counts(faces, n_vertices)
    mask = np.zeros(n_vertices, dtype=bool)
    mask[edges[counts == 1].ravel()] = True
    return mask


# --------------------------------------------------------------------------------------------
# estimators


def _mean_curvature_rusinkiewicz(vt: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rusinkiewicz 2004, "Estimating curvatures and their derivatives on triangle meshes", sec. 3.

    Per face, the second fundamental form II (2x2, symmetric, in a frame (u, w) of the face
    plane) is the least-squares solution of ``II @ [e_i.u, e_i.w] = [dn_i.u, dn_i.w]`` over the
    three edges ``e_i`` and the differences ``dn_i`` of the vertex normals along them (eq. 4-5).
    The paper then rotates each face's tensor into every corner's tangent frame and averages with
    the corner's Voronoi area. Rotating the frame into another plane and changing the in-plane
    basis leave the trace unchanged, so for H = trace / 2 alone the frames are not needed: H at a
    vertex is the Voronoi-weighted mean of the adjacent faces' trace / 2, as in the full method.

    Boundaries: the normal of a boundary vertex is one-sided, tilted by about half an edge's
    turn, and that error over one edge length is an O(1) error in II for every face that touches
    it (measured: 100 % at the rim of a saddle patch, not shrinking with resolution). So faces
    with a boundary vertex are left out; vertices left without a face take the mean of their
    neighbours (up to 8 rings out), and only where that finds nothing the one-sided estimate.

    Returns (H per vertex, mixed area per vertex).
    """
    n_v = vt.shape[1]
    nt = _component_first(_unit_normals(vt, f, "max"))         # (3, V)
    weight = np.empty((3, len(f)))
    weighted_h = np.empty((3, len(f)))
    area = np.empty((3, len(f)))
    valid = np.empty(len(f), dtype=bool)
    for sl in _blocks(len(f)):
        fb = f[sl]
        geo = _face_geometry(vt, fb)
        valid[sl] = geo.valid
        e = geo.edges                                          # (3 edges, 3 xyz, nb)
        nf = geo.cross * np.where(geo.valid, 1.0 / np.where(geo.valid, geo.double_area, 1.0), 0.0)
        e0_len = np.sqrt(geo.len2[0])
        u = e[0] * np.where(geo.valid, 1.0 / np.where(geo.valid, e0_len, 1.0), 0.0)
        w = _cross(nf, u)
        pn = [nt[:, fb[:, i]] for i in range(3)]               # vertex normals at the corners
        saa = sbb = sab = r0 = r1 = r2 = 0.0
        for i in range(3):
            dn = pn[(i + 2) % 3] - pn[(i + 1) % 3]             # dn_i = n[i+2] - n[i+1]
            a, b = _dot(e[i], u), _dot(e[i], w)
            c, d = _dot(dn, u), _dot(dn, w)
            saa = saa + a * a
            sbb = sbb + b * b
            sab = sab + a * b
            r0 = r0 + a * c
            r1 = r1 + b * c + a * d
            r2 = r2 + b * d
        # Normal equations of the 6x3 system for (e, f, g), II = [[e, f], [f, g]]:
        # [[Saa, Sab, 0], [Sab, Saa+Sbb, Sab], [0, Sab, Sbb]] x = [Sac, Sbc+Sad, Sbd]; Cramer for e, g.
        m11 = saa + sbb
        sab2 = sab * sab
        det = (saa * sbb - sab2) * m11
        det_e = r0 * (m11 * sbb - sab2) - sab * (r1 * sbb - sab * r2)
        det_g = saa * (m11 * r2 - sab * r1) - sab2 * r2 + r0 * sab2
        ok = geo.valid & (det > DEGENERATE_SINE * m11 ** 3)
        half_trace = np.where(ok, 0.5 * (det_e + det_g) / np.where(ok, det, 1.0), 0.0)
        weight[:, sl] = np.where(ok, geo.corner_area, 0.0)
        weighted_h[:, sl] = weight[:, sl] * half_trace
        area[:, sl] = geo.corner_area
    num = _corner_sum(f, weighted_h, n_v)
    den = _corner_sum(f, weight, n_v)
    h = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    boundary = _open_fan_vertices(f[valid], n_v)
    if boundary.any():
        inner = ~boundary[f].any(axis=1)                           # faces clear of the boundary
        num_in = _corner_sum(f, weighted_h * inner, n_v)
        den_in = _corner_sum(f, weight * inner, n_v)
        known = den_in > 0
        h_in = np.where(known, num_in / np.where(known, den_in, 1.0), 0.0)
        h_in, known = _fill_from_neighbours(h_in, known, f[valid], n_v)
        h = np.where(known, h_in, h)
    return h, _corner_sum(f, area, n_v)


def _mean_curvature_cotangent(vt: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Meyer, Desbrun, Schroeder, Barr 2003, "Discrete differential-geometry operators for
    triangulated 2-manifolds", eq. 8: ``K(x_i) = 1/(2 A_mixed) sum_j (cot a_ij + cot b_ij)(x_i - x_j)``
    and ``K = 2 H n``; here ``H = K . n / 2`` with the area-weighted vertex normal ``n``.

    Boundary vertices (whose faces do not close into a fan, :func:`_open_fan_vertices`) have no
    closed one-ring and the formula does not hold there: they take the mean of their interior
    neighbours (repeated outwards up to 8 rings), else 0.

    Returns (H per vertex, mixed area per vertex).
    """
    n_v = vt.shape[1]
    contrib = np.empty((3, 3, len(f)))     # corner i: cot_i (x_j - x_k), j = i+1, k = i+2
    area = np.empty((3, len(f)))
    valid = np.empty(len(f), dtype=bool)
    for sl in _blocks(len(f)):
        geo = _face_geometry(vt, f[sl])
        for i in range(3):
            contrib[i, :, sl] = geo.cot[i] * (geo.points[(i + 1) % 3] - geo.points[(i + 2) % 3])
        area[:, sl] = geo.corner_area
        valid[sl] = geo.valid
    j = np.ascontiguousarray(f[:, [1, 2, 0]].T).ravel()
    k = np.ascontiguousarray(f[:, [2, 0, 1]].T).ravel()
    lap = np.stack([np.bincount(j, weights=contrib[:, x].ravel(), minlength=n_v)
                    - np.bincount(k, weights=contrib[:, x].ravel(), minlength=n_v) for x in range(3)], axis=1)
    vertex_area = _corner_sum(f, area, n_v)
    n = _unit_normals(vt, f, "area")
    has_area = vertex_area > 0
    h = np.where(has_area, np.einsum("ij,ij->i", lap, n) / (4.0 * np.where(has_area, vertex_area, 1.0)), 0.0)
    boundary = _open_fan_vertices(f[valid], n_v) & has_area
    if boundary.any():
        h, known = _fill_from_neighbours(h, ~boundary & has_area, f[valid], n_v)
        h = np.where(known, h, 0.0)
    return h, vertex_area


def _ring_sum(f: np.ndarray, x: np.ndarray, n_v: int) -> np.ndarray:
    """For each vertex, the sum of ``x`` over the corners of its faces (itself once per face,
    a neighbour once per shared face), (V,)."""
    per_face = x[f].sum(axis=1)
    return np.bincount(np.ascontiguousarray(f.T).ravel(), weights=np.tile(per_face, 3), minlength=n_v)


def _open_fan_vertices(f: np.ndarray, n_v: int) -> np.ndarray:
    """True where a vertex's faces do not close into a consistently wound fan (V,).

    In a closed fan around v every neighbour is once the end of an outgoing half-edge v -> x and
    once the start of an incoming one x -> v, so the index sums of both sets are equal; an open fan
    (boundary, a seam of duplicated vertices) differs by ``first - last != 0``. Inconsistent
    winding is caught too; a vertex joining several fans may be missed (exact integer sums).
    """
    if len(f) == 0:
        return np.zeros(n_v, dtype=bool)
    src = np.ascontiguousarray(f.T).ravel()
    dst = np.ascontiguousarray(f[:, [1, 2, 0]].T).ravel()
    # sums of indices < 2**31 over a fan of fewer than 2**21 faces are exact in float64
    out_sum = np.bincount(src, weights=dst.astype(np.float64), minlength=n_v)
    in_sum = np.bincount(dst, weights=src.astype(np.float64), minlength=n_v)
    return out_sum != in_sum


def _fill_from_neighbours(h: np.ndarray, known: np.ndarray, f: np.ndarray, n_v: int,
                          rings: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Give unknown vertices the mean of their known neighbours, ring by ring inwards.

    Returns (h, known): vertices more than ``rings`` edges from any known one stay unknown.
    """
    h = np.where(known, h, 0.0)
    known = known.copy()
    for _ in range(rings):
        todo = ~known
        if not todo.any():
            break
        s = _ring_sum(f, np.where(known, h, 0.0), n_v)
        c = _ring_sum(f, known.astype(np.float64), n_v)
        fill = todo & (c > 0)
        if not fill.any():
            break
        h = np.where(fill, s / np.where(c > 0, c, 1.0), h)
        known = known | fill
    return h, known


def _smooth(h: np.ndarray, f: np.ndarray, area: np.ndarray, iterations: int) -> np.ndarray:
    """Area-weighted mean over the corners of each vertex's faces, ``iterations`` times."""
    den = _ring_sum(f, area, len(h))
    ok = den > 0
    for _ in range(iterations):
        h = np.where(ok, _ring_sum(f, area * h, len(h)) / np.where(ok, den, 1.0), h)
    return h


_ESTIMATORS = {"rusinkiewicz": _mean_curvature_rusinkiewicz, "cotangent": _mean_curvature_cotangent}


def vertex_mean_curvature(vertices, faces, *, method: str = "rusinkiewicz", signed: bool = True,
                          smooth_iterations: int = 0) -> np.ndarray:
    """Mean curvature ``H = (k1 + k2) / 2`` at each vertex of a triangle mesh.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Positions in mesh units; finite.
    faces : array_like, shape (F, 3)
        Vertex indices, counter-clockwise seen from outside (outward normals).
    method : {"rusinkiewicz", "cotangent"}
        ``"rusinkiewicz"`` (default): per-face curvature tensor fitted to the change of the vertex
        normals (Max 1999 weights) along the edges, averaged at vertices with mixed Voronoi areas
        (Rusinkiewicz 2004, section 3). Holds up under vertex noise, irregular valence and open
        boundaries; exact on any triangulation of a sphere.
        ``"cotangent"``: cotangent Laplace-Beltrami with mixed Voronoi areas (Meyer et al. 2003,
        eq. 8). Accurate on clean regular meshes, noisier under vertex noise and irregular
        triangles; boundary vertices take the mean of their interior neighbours.
    signed : bool
        False returns ``|H|``.
    smooth_iterations : int
        Passes of smoothing of the result (0: none): each vertex takes the mixed-area-weighted
        mean over the corners of its faces (itself and its one ring).

    Returns
    -------
    ndarray, shape (V,), float64
        H in 1/(mesh unit): ``+1/r`` on a sphere of radius ``r`` with outward normals. Always
        finite. 0 for vertices that no valid face uses (isolated, or only on degenerate faces;
        :func:`count_unused_vertices` counts them).

    Notes
    -----
    Boundaries (open edges, and seams of unwelded duplicate vertices: a vertex whose faces do
    not close into one consistently wound fan): the normal there is one-sided and the estimators
    do not hold. ``"rusinkiewicz"`` leaves out the faces that touch such a vertex, and the
    boundary vertices take the mean of their neighbours' values; ``"cotangent"`` does the same
    for the boundary vertices. Accuracy drops to O(h) within a ring of the rim and a curvature
    peak on an unwelded seam is flattened (tests: 15 % on a 3:2:1 ellipsoid), so weld first
    (:func:`lut.mesh.load_mesh` does). Non-manifold edges are accepted: the result is finite,
    meaningful away from them. Faces wound against their neighbours flip the sign locally.

    Raises
    ------
    ValueError
        Unknown ``method`` (the message lists the choices), bad shapes, indices out of range,
        NaN or Inf in ``vertices``, negative ``smooth_iterations``.

    Examples
    --------
    >>> v = 2.0 * np.vstack([np.eye(3), -np.eye(3)])     # an octahedron inscribed in a sphere of radius 2
    >>> f = np.array([(0, 1, 2), (1, 3, 2), (3, 4, 2), (4, 0, 2), (1, 0, 5), (3, 1, 5), (4, 3, 5), (0, 4, 5)])
    >>> h = vertex_mean_curvature(v, f)
    >>> bool(abs(h - 0.5).max() < 1e-9)
    True
    """
    if method not in _ESTIMATORS:
        raise ValueError(f"method: unknown {method!r}; choose one of {', '.join(map(repr, METHODS))}")
    if int(smooth_iterations) != smooth_iterations or smooth_iterations < 0:
        raise ValueError(f"smooth_iterations: expected an integer >= 0, got {smooth_iterations!r}")
    v, f = _as_arrays(vertices, faces)
    if len(f) == 0:
        return np.zeros(len(v))
    vt = _component_first(v)
    h, area = _ESTIMATORS[method](vt, f)
    if smooth_iterations:
        h = _smooth(h, f[_valid_faces(vt, f)], area, int(smooth_iterations))
    h = np.nan_to_num(h, nan=0.0, posinf=0.0, neginf=0.0)  # belt and braces: never NaN/Inf out
    return np.abs(h) if not signed else h


# --------------------------------------------------------------------------------------------
# statistics


@dataclass(frozen=True)
class CurvatureStats:
    """Area-weighted summary of a curvature field.

    Attributes
    ----------
    quantiles : tuple of float
        The probabilities asked for, in [0, 1].
    values : tuple of float
        The area-weighted quantiles of kappa at those probabilities, in kappa's unit.
    mean : float
        Area-weighted mean of kappa.
    minimum, maximum : float
        Over vertices with area > 0.
    total_area : float
        Sum of the vertex areas, (mesh unit)^2.
    negative_area_fraction : float
        Fraction of the area where kappa < 0 (concave: below a LUT that starts at kappa = 0).
    """
    quantiles: tuple[float, ...]
    values: tuple[float, ...]
    mean: float
    minimum: float
    maximum: float
    total_area: float
    negative_area_fraction: float

    def quantile(self, q: float) -> float:
        """The stored quantile at probability ``q`` (one of :attr:`quantiles`)."""
        for qq, val in zip(self.quantiles, self.values):
            if qq == q:
                return val
        raise ValueError(f"q: {q} was not computed; have {self.quantiles}")


def weighted_quantiles(values, weights, quantiles) -> np.ndarray:
    """Quantiles of ``values`` where each counts with its ``weight`` (midpoint rule).

    The sorted values sit at cumulative weight positions ``(cumsum(w) - w / 2) / sum(w)``, linear
    in between, clamped at the ends.

    Examples
    --------
    >>> weighted_quantiles([1.0, 2.0, 3.0], [1.0, 1.0, 2.0], [0.5]).round(4)
    array([2.3333])
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    q = np.asarray(quantiles, dtype=np.float64).ravel()
    if x.shape != w.shape:
        raise ValueError(f"weights: expected shape {x.shape} like values, got {w.shape}")
    if not (np.isfinite(x).all() and np.isfinite(w).all()) or (w < 0).any():
        raise ValueError("values, weights: expected finite values and finite weights >= 0")
    if ((q < 0) | (q > 1)).any():
        raise ValueError(f"quantiles: expected probabilities in [0, 1], got {q.tolist()}")
    keep = w > 0
    x, w = x[keep], w[keep]
    if len(x) == 0:
        raise ValueError("weights: all zero, no quantile is defined")
    order = np.argsort(x, kind="stable")
    x, w = x[order], w[order]
    pos = (np.cumsum(w) - 0.5 * w) / w.sum()
    return np.interp(q, pos, x)


def curvature_stats(kappa, vertex_areas, *, quantiles=(0.0, 0.01, 0.05, 0.5, 0.95, 0.99, 1.0)
                    ) -> CurvatureStats:
    """Area-weighted quantiles and moments of per-vertex curvature, to choose a LUT's kappa range.

    Parameters
    ----------
    kappa : array_like, shape (V,)
        Curvature (e.g. from :func:`vertex_mean_curvature`), any unit.
    vertex_areas : array_like, shape (V,)
        Weights, e.g. :func:`vertex_areas`; vertices with area 0 do not count.
    quantiles : sequence of float
        Probabilities in [0, 1].

    Returns
    -------
    CurvatureStats

    Raises
    ------
    ValueError
        Shapes differ, NaN/Inf or negative areas, all areas 0.

    Examples
    --------
    >>> s = curvature_stats([0.01, 0.02, 0.05, -0.01], [1.0, 1.0, 1.0, 1.0], quantiles=(0.5,))
    >>> round(s.values[0], 3), s.negative_area_fraction
    (0.015, 0.25)
    """
    k = np.asarray(kappa, dtype=np.float64).ravel()
    a = np.asarray(vertex_areas, dtype=np.float64).ravel()
    q = tuple(float(x) for x in quantiles)
    values = weighted_quantiles(k, a, q)
    keep = a > 0
    total = float(a.sum())
    return CurvatureStats(
        quantiles=q,
        values=tuple(float(x) for x in values),
        mean=float((k * a).sum() / total),
        minimum=float(k[keep].min()),
        maximum=float(k[keep].max()),
        total_area=total,
        negative_area_fraction=float(a[k < 0].sum() / total),
    )


# --------------------------------------------------------------------------------------------
# cache (IO)


def curvature_cache_path(mesh_path) -> Path:
    """``<mesh file>.curvature.npz`` beside the mesh (``bunny.obj`` -> ``bunny.obj.curvature.npz``)."""
    p = Path(mesh_path)
    return p.with_name(p.name + ".curvature.npz")


def _cache_key(vertices: np.ndarray, faces: np.ndarray, method: str) -> str:
    h = hashlib.blake2b(digest_size=20)
    h.update(f"cdrf-curvature/{ALGORITHM_VERSION}/{method}/".encode())
    for arr, dtype in ((vertices, "<f8"), (faces, "<i8")):
        a = np.ascontiguousarray(arr, dtype=dtype)
        h.update(f"{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def _read_cache(path: Path, key: str, n_vertices: int) -> np.ndarray | None:
    try:
        # open the file here: np.load leaks its own handle when the zip is truncated
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            kappa = np.array(data["kappa"], dtype=np.float64)
    except FileNotFoundError:
        return None
    except Exception:  # noqa: BLE001 - any unreadable cache (truncated zip, wrong arrays) is recomputed
        return None
    if kappa.shape != (n_vertices,) or not np.isfinite(kappa).all():
        return None
    return kappa


def cached_vertex_curvature(mesh_path, mesh: MeshArrays, *, method: str = "rusinkiewicz") -> np.ndarray:
    """Signed mean curvature of ``mesh``, cached in ``<mesh file>.curvature.npz`` beside the file.

    The cache is keyed by a hash of ``mesh.vertices``, ``mesh.faces``, ``method`` and
    :data:`ALGORITHM_VERSION`; a stale, corrupt or unreadable cache is recomputed and replaced
    (written whole or not at all). Where the folder cannot be written, nothing is cached.

    Parameters
    ----------
    mesh_path : str or os.PathLike
        The file ``mesh`` was loaded from.
    mesh : MeshArrays
        A :class:`lut.mesh.Mesh`, or anything with ``vertices`` (V, 3) and ``faces`` (F, 3).
    method : {"rusinkiewicz", "cotangent"}

    Returns
    -------
    ndarray, shape (V,), float64
        As :func:`vertex_mean_curvature` with ``signed=True``, ``smooth_iterations=0``.
    """
    if method not in _ESTIMATORS:
        raise ValueError(f"method: unknown {method!r}; choose one of {', '.join(map(repr, METHODS))}")
    path = curvature_cache_path(mesh_path)
    key = _cache_key(mesh.vertices, mesh.faces, method)
    kappa = _read_cache(path, key, len(mesh.vertices))
    if kappa is not None:
        return kappa
    kappa = vertex_mean_curvature(mesh.vertices, mesh.faces, method=method)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(key), method=np.array(method), kappa=kappa)
    except OSError:
        pass  # read-only folder, disk full, a directory in the way: run without the cache
    return kappa


__all__ = [
    "METHODS", "ALGORITHM_VERSION", "CurvatureStats", "MeshArrays", "boundary_vertex_mask", "cached_vertex_curvature",
    "count_unused_vertices", "curvature_cache_path", "degenerate_face_mask", "curvature_stats", "edge_face_counts",
    "vertex_areas", "vertex_mean_curvature", "vertex_normals", "weighted_quantiles",
]
