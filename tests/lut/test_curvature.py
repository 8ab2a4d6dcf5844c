"""Mean curvature against analytic truth, the stiff cases, invariances, statistics and the cache.

Error figures quoted in comments were measured on 2026-12-13 with numpy 2.4 (they are
deterministic: fixed meshes and seeded noise); each bound leaves about 1.5x headroom.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lut.curvature import (
    METHODS,
    boundary_vertex_mask,
    cached_vertex_curvature,
    count_unused_vertices,
    curvature_cache_path,
    curvature_stats,
    degenerate_face_mask,
    edge_face_counts,
    vertex_areas,
    vertex_mean_curvature,
    vertex_normals,
    weighted_quantiles,
)
from lut.mesh import _grid_faces, icosphere, mesh_from_arrays, torus, uv_ellipsoid


# ---------------------------------------------------------------------------------------------
# analytic truth


def ellipsoid_mean_curvature(p: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    """H of x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 at points p (N, 3), outward normal positive.

    From the implicit form F: 2H = div(grad F / |grad F|) = (|g|^2 tr(Hess) - g^T Hess g) / |g|^3.
    """
    d = np.array([a * a, b * b, c * c])
    g = 2.0 * p / d
    hess = 2.0 / d
    g2 = (g * g).sum(axis=1)
    return (g2 * hess.sum() - (g * g * hess).sum(axis=1)) / (2.0 * g2 ** 1.5)


def torus_mean_curvature(p: np.ndarray, major: float, minor: float) -> np.ndarray:
    """H = (R + 2 r cos v) / (2 r (R + r cos v)), cos v from the distance to the z axis."""
    cos_v = (np.hypot(p[:, 0], p[:, 1]) - major) / minor
    return (major + 2.0 * minor * cos_v) / (2.0 * minor * (major + minor * cos_v))


def rel_rms(h: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean((h - truth) ** 2)) / np.sqrt(np.mean(truth ** 2)))


def oriented_hull(points: np.ndarray) -> np.ndarray:
    """Faces of the convex hull of points around the origin, wound outwards."""
    from scipy.spatial import ConvexHull

    f = ConvexHull(points).simplices.astype(np.int64)
    p = points[f]
    inward = (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) * p.mean(axis=1)).sum(axis=1) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return f


def saddle_patch(n: int, half_width: float = 0.5):
    """z = (x^2 - y^2) / 2 on an n x n grid, normals +z; analytic H with our sign convention.

    For a graph with upward normal, H = -((1 + fy^2) fxx - 2 fx fy fxy + (1 + fx^2) fyy) /
    (2 (1 + fx^2 + fy^2)^1.5) (a cap z = -(x^2 + y^2)/2 is convex: +1 at its top), so here
    H = (x^2 - y^2) / (2 (1 + x^2 + y^2)^1.5), 0 at the origin.
    """
    x = np.linspace(-half_width, half_width, n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    v = np.stack([gx, gy, (gx ** 2 - gy ** 2) / 2.0], -1).reshape(-1, 3)
    f = _grid_faces(n, n, wrap_cols=False, wrap_rows=False)
    if np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2].mean() < 0:
        f = f[:, [0, 2, 1]]
    truth = (v[:, 0] ** 2 - v[:, 1] ** 2) / (2.0 * (1.0 + v[:, 0] ** 2 + v[:, 1] ** 2) ** 1.5)
    return v, f, truth


def mean_edge(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean())


# ---------------------------------------------------------------------------------------------
# accuracy


@pytest.mark.parametrize("subdivisions, cot_bound", [(2, 1.5e-4), (3, 3e-5), (4, 6e-6)])
def test_icosphere_is_one_over_r(subdivisions, cot_bound):
    # Measured relative RMS (r = 2): rusinkiewicz 4e-16 / 9e-16 / 4e-15 (exact: Max 1999 normals
    # are exact on a sphere, so is the tensor fit); cotangent 7.1e-5 / 1.5e-5 / 2.9e-6.
    m = icosphere(2.0, subdivisions)
    h_rus = vertex_mean_curvature(m.vertices, m.faces, method="rusinkiewicz")
    h_cot = vertex_mean_curvature(m.vertices, m.faces, method="cotangent")
    assert np.abs(h_rus - 0.5).max() < 1e-12
    assert rel_rms(h_cot, np.full(len(h_cot), 0.5)) < cot_bound


@pytest.mark.parametrize("n, rus_bound, cot_bound", [(16, 0.14, 0.045), (32, 0.04, 0.012), (64, 0.011, 0.004)])
def test_ellipsoid_matches_implicit_form(n, rus_bound, cot_bound):
    # Semi-axes 3, 2, 1 on a 2n x n longitude-latitude grid (poles of valence 2n).
    # Measured relative RMS: rusinkiewicz 9.4e-2 / 2.8e-2 / 7.2e-3; cotangent 2.9e-2 / 8.1e-3 / 2.5e-3.
    # Both converge as h^2; on this regular grid the cotangent one is ~3x closer.
    m = uv_ellipsoid(3.0, 2.0, 1.0, 2 * n, n)
    truth = ellipsoid_mean_curvature(m.vertices, 3.0, 2.0, 1.0)
    assert rel_rms(vertex_mean_curvature(m.vertices, m.faces), truth) < rus_bound
    assert rel_rms(vertex_mean_curvature(m.vertices, m.faces, method="cotangent"), truth) < cot_bound


@pytest.mark.parametrize("major, minor, n, rus_bound, cot_bound", [
    (2.0, 0.5, 16, 7.5e-3, 6.6e-3), (2.0, 0.5, 32, 1.9e-3, 1.6e-3), (2.0, 0.5, 64, 4.6e-4, 4e-4),
    (1.0, 0.6, 16, 0.043, 0.036), (1.0, 0.6, 64, 2.7e-3, 2.3e-3),
])
def test_torus_matches_analytic(major, minor, n, rus_bound, cot_bound):
    # Measured relative RMS, R = 2, r = 0.5 (H > 0 everywhere): rusinkiewicz 5.1e-3 / 1.2e-3 /
    # 3.1e-4, cotangent 4.4e-3 / 1.1e-3 / 2.7e-4. R = 1, r = 0.6 (inner equator concave, H = -0.417
    # there): rusinkiewicz 2.9e-2 / 1.8e-3, cotangent 2.4e-2 / 1.5e-3.
    m = torus(major, minor, 2 * n, n)
    truth = torus_mean_curvature(m.vertices, major, minor)
    for method, bound in (("rusinkiewicz", rus_bound), ("cotangent", cot_bound)):
        h = vertex_mean_curvature(m.vertices, m.faces, method=method)
        assert rel_rms(h, truth) < bound, method
        assert np.array_equal(np.sign(h[np.abs(truth) > 0.05]), np.sign(truth[np.abs(truth) > 0.05]))


@pytest.mark.parametrize("n, rus_inner, cot_inner", [(21, 0.014, 3e-4), (41, 0.007, 8e-5)])
def test_saddle_has_zero_mean_curvature_at_origin(n, rus_inner, cot_inner):
    # Patch |x|, |y| <= 0.5 of z = (x^2 - y^2)/2 (H spans -0.09 .. 0.09). Measured max abs error
    # off the rim, n = 21 / 41: rusinkiewicz 9.2e-3 / 4.5e-3 (first ring inside the rim, O(h));
    # cotangent 1.8e-4 / 5.0e-5. On the rim: rusinkiewicz 2.7e-2 / 1.4e-2 (filled from
    # neighbours), cotangent 2.0e-2 / 1.0e-2. At the origin both give |H| < 1e-15.
    v, f, truth = saddle_patch(n)
    rim = boundary_vertex_mask(f, len(v))
    origin = int(np.argmin(np.abs(v).sum(axis=1)))
    for method, inner_bound in (("rusinkiewicz", rus_inner), ("cotangent", cot_inner)):
        h = vertex_mean_curvature(v, f, method=method)
        assert abs(h[origin]) < 1e-12, method
        assert np.abs(h - truth)[~rim].max() < inner_bound, method
        assert np.abs(h - truth)[rim].max() < 0.04, method


def test_rusinkiewicz_holds_up_under_vertex_noise():
    # icosphere r = 1, 2562 vertices, isotropic Gaussian vertex noise sigma = 5 % of the mean
    # edge (0.075). Measured relative RMS against 1/r: rusinkiewicz 0.287, cotangent 1.45 (5x
    # worse: both see noise as sigma / h^2, but the vertex normals the tensor fit uses already
    # average a ring); after smooth_iterations=3: 0.067 and 0.0996.
    m = icosphere(1.0, 4)
    rng = np.random.default_rng(1)
    v = m.vertices + rng.normal(0.0, 0.05 * mean_edge(m.vertices, m.faces), m.vertices.shape)
    one = np.ones(len(v))
    rus = rel_rms(vertex_mean_curvature(v, m.faces), one)
    cot = rel_rms(vertex_mean_curvature(v, m.faces, method="cotangent"), one)
    assert rus < 0.4
    assert cot > 1.0
    assert cot > 3.0 * rus
    assert rel_rms(vertex_mean_curvature(v, m.faces, smooth_iterations=3), one) < 0.1


def test_rusinkiewicz_holds_up_on_irregular_valence():
    # Convex hull of 3000 random points on the 3:2:1 ellipsoid: valence 3 to 11, slivers.
    # Measured relative RMS: rusinkiewicz 0.093, cotangent 0.365 (3.9x worse: the cotangent
    # weights of obtuse slivers go wild; both are far from their regular-grid figures).
    rng = np.random.default_rng(7)
    x = rng.normal(size=(3000, 3))
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * [3.0, 2.0, 1.0]
    m = mesh_from_arrays(x, oriented_hull(x))
    assert m.warnings == ()
    truth = ellipsoid_mean_curvature(m.vertices, 3.0, 2.0, 1.0)
    rus = rel_rms(vertex_mean_curvature(m.vertices, m.faces), truth)
    cot = rel_rms(vertex_mean_curvature(m.vertices, m.faces, method="cotangent"), truth)
    assert rus < 0.14
    assert cot > 3.0 * rus


# ---------------------------------------------------------------------------------------------
# stiff cases: finite output, and the right value where one is known


def test_degenerate_faces_are_ignored():
    m = icosphere(1.0, 2)
    v = np.concatenate([m.vertices, [[2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]]])
    extra = np.array([[0, 0, 1], [2, 2, 2], [162, 163, 164], [5, 6, 5]])   # repeated, collinear
    f = np.concatenate([m.faces, extra])
    assert degenerate_face_mask(v, f).sum() == 4
    for method in METHODS:
        h = vertex_mean_curvature(v, f, method=method)
        assert np.isfinite(h).all()
        assert np.allclose(h[:162], vertex_mean_curvature(m.vertices, m.faces, method=method), atol=1e-12)
        assert np.all(h[162:] == 0.0)


def test_nearly_degenerate_sliver_stays_finite():
    # a sliver 1e-9 high on a sphere, and one of exactly zero area (collinear)
    m = icosphere(1.0, 3)
    a, b = m.vertices[m.faces[0, 0]], m.vertices[m.faces[0, 1]]
    mid = (a + b) / 2 + 1e-9 * m.normals[m.faces[0, 0]]
    v = np.concatenate([m.vertices, [mid, (a + b) / 2]])
    f = np.concatenate([m.faces, [[m.faces[0, 0], m.faces[0, 1], len(v) - 2],
                                  [m.faces[0, 0], m.faces[0, 1], len(v) - 1]]])
    for method in METHODS:
        h = vertex_mean_curvature(v, f, method=method)
        assert np.isfinite(h).all()
        assert np.median(h) == pytest.approx(1.0, rel=1e-3)


def test_duplicate_vertices_separate_until_welded():
    # every triangle with its own three vertices (an STL as read without welding): each is a
    # flat piece of its own, H = 0 (and finite); welded, H = 1/r again.
    m = icosphere(1.0, 3)
    soup_v = m.vertices[m.faces].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    for method in METHODS:
        h = vertex_mean_curvature(soup_v, soup_f, method=method)
        assert np.isfinite(h).all() and np.abs(h).max() < 1e-12
    welded = mesh_from_arrays(soup_v, soup_f)
    assert len(welded.vertices) == len(m.vertices)
    assert np.abs(vertex_mean_curvature(welded.vertices, welded.faces) - 1.0).max() < 1e-12


def test_unwelded_seam_is_finite_and_welding_fixes_it():
    # uv ellipsoid 3:2:1 whose u = 0 / 2 pi column is two bit-equal copies (as exporters write a
    # UV seam): to the estimators the seam is an open boundary, and it runs over the sharpest
    # point (x = 3, H = 1.70 there). Seam vertices take the mean of their neighbours, which
    # flattens that peak. Measured max abs error on the seam: rusinkiewicz 0.249, cotangent 0.215
    # (15 % low at the peak); welded (load_mesh does it): 0.116 and 0.031 over the whole mesh.
    n_u, n_v = 64, 32
    u = 2 * np.pi * np.arange(n_u + 1) / n_u
    lat = np.pi * np.arange(1, n_v) / n_v
    gv, gu = np.meshgrid(lat, u, indexing="ij")
    ring = np.stack([3 * np.sin(gv) * np.cos(gu), 2 * np.sin(gv) * np.sin(gu), np.cos(gv)], -1)
    ring[:, -1] = ring[:, 0]
    ring = ring.reshape(-1, 3)
    body = _grid_faces(n_v - 1, n_u + 1, wrap_cols=False, wrap_rows=False)
    i = np.arange(n_u)
    n_ring, last = len(ring), (n_v - 2) * (n_u + 1)
    faces = np.concatenate([np.stack([np.full(n_u, n_ring), i, i + 1], 1), body,
                            np.stack([np.full(n_u, n_ring + 1), last + i + 1, last + i], 1)])
    verts = np.concatenate([ring, [[0, 0, 1.0], [0, 0, -1.0]]])
    truth = ellipsoid_mean_curvature(verts, 3.0, 2.0, 1.0)
    welded = mesh_from_arrays(verts, faces)
    assert len(welded.vertices) == len(verts) - (n_v - 1)
    assert welded.warnings == ("welded 31 duplicate vertices (exactly equal positions)",)
    welded_truth = ellipsoid_mean_curvature(welded.vertices, 3.0, 2.0, 1.0)
    for method, seam_bound, welded_bound in (("rusinkiewicz", 0.35, 0.16), ("cotangent", 0.3, 0.045)):
        h = vertex_mean_curvature(verts, faces, method=method)
        assert np.isfinite(h).all()
        assert np.abs(h - truth).max() < seam_bound, method
        h_welded = vertex_mean_curvature(welded.vertices, welded.faces, method=method)
        assert np.abs(h_welded - welded_truth).max() < welded_bound, method


def test_isolated_vertices_get_zero():
    m = icosphere(1.0, 2)
    v = np.concatenate([m.vertices, [[5.0, 5.0, 5.0], [0.0, 0.0, 0.0]]])
    assert count_unused_vertices(v, m.faces) == 2
    for method in METHODS:
        h = vertex_mean_curvature(v, m.faces, method=method)
        assert np.all(h[-2:] == 0.0)
        assert np.abs(h[:-2] - 1.0).max() < 2e-4
    assert np.all(vertex_areas(v, m.faces)[-2:] == 0.0)
    assert np.all(vertex_normals(v, m.faces)[-2:] == 0.0)


def test_open_hemisphere_boundary():
    # Upper half of an icosphere (r = 1): on a sphere both estimators stay within 1e-5 of 1/r at
    # the rim too (measured: rusinkiewicz 1e-14, cotangent 7e-6 via its neighbour fill).
    m = icosphere(1.0, 4)
    f = m.faces[m.vertices[m.faces][:, :, 2].min(axis=1) > -1e-9]
    rim = boundary_vertex_mask(f, len(m.vertices))
    assert rim.sum() > 0
    used = np.zeros(len(m.vertices), dtype=bool)
    used[f.ravel()] = True
    for method in METHODS:
        h = vertex_mean_curvature(m.vertices, f, method=method)
        assert np.isfinite(h).all()
        assert np.abs(h[used] - 1.0).max() < 1e-5, method
        assert np.all(h[~used] == 0.0)


def test_non_manifold_fin_stays_finite_and_local():
    # A fin: one extra triangle on an existing edge (3 faces share it), and a dangling flap.
    m = icosphere(1.0, 3)
    a, b = m.faces[0, 0], m.faces[0, 1]
    tip = 1.5 * m.vertices[a]
    v = np.concatenate([m.vertices, [tip]])
    f = np.concatenate([m.faces, [[a, b, len(v) - 1]]])
    counts = edge_face_counts(f, len(v))[1]
    assert (counts > 2).sum() == 1
    far = np.linalg.norm(m.vertices - m.vertices[a], axis=1) > 0.5
    for method in METHODS:
        h = vertex_mean_curvature(v, f, method=method)
        assert np.isfinite(h).all()
        assert np.abs(h[:len(m.vertices)][far] - 1.0).max() < 1e-4, method


def test_opposite_faces_that_cancel_stay_finite():
    # Two copies of a triangle wound oppositely: the vertex normals cancel exactly.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 1]])
    for method in METHODS:
        assert np.all(np.isfinite(vertex_mean_curvature(v, f, method=method)))
    n = vertex_normals(v, f)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


@pytest.mark.parametrize("method", METHODS)
def test_flat_and_nearly_flat(method):
    # A flat grid gives exactly 0; a gentle bump z = 1e-4 cos(x) cos(y) on [-1, 1]^2, h = 0.05,
    # gives H ~ 1e-4 cos x cos y. Measured max abs error for |x|, |y| < 0.9: rusinkiewicz 1.5e-7,
    # cotangent 2.1e-8; within a ring of the rim: 2.4e-6 / 2.1e-8, on it 7.0e-6 / 4.6e-6.
    n = 41
    x = np.linspace(-1.0, 1.0, n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    f = _grid_faces(n, n, wrap_cols=False, wrap_rows=False)
    flat = np.stack([gx, gy, np.zeros_like(gx)], -1).reshape(-1, 3)
    assert np.all(vertex_mean_curvature(flat, f, method=method) == 0.0)
    eps = 1e-4
    bump = flat.copy()
    bump[:, 2] = eps * np.cos(flat[:, 0]) * np.cos(flat[:, 1])
    # z = eps cos x cos y: upward normal, H ~ -(fxx + fyy) / 2 = eps cos x cos y (convex on top)
    truth = eps * np.cos(flat[:, 0]) * np.cos(flat[:, 1])
    h = vertex_mean_curvature(bump, f, method=method)
    deep = np.abs(flat[:, :2]).max(axis=1) < 0.9
    assert np.abs(h - truth)[deep].max() < 3e-7
    assert np.abs(h - truth).max() < 1.2e-5


@pytest.mark.parametrize("radius", [1e-3, 0.5, 1e6])
def test_tiny_and_huge_spheres(radius):
    # kappa = 1000 /unit (tiny feature, far above the LUT's 0.07 /mm), 2 and 1e-6: relative
    # error of the default method stays at rounding (measured < 2e-15).
    m = icosphere(radius, 3)
    h = vertex_mean_curvature(m.vertices, m.faces)
    assert np.abs(h * radius - 1.0).max() < 1e-12
    h_cot = vertex_mean_curvature(m.vertices, m.faces, method="cotangent")
    assert np.abs(h_cot * radius - 1.0).max() < 1e-4


def test_thin_features_of_blobby_are_finite_and_sharp():
    from lut.mesh import blobby

    m = blobby(1.0, 40)
    for method in METHODS:
        h = vertex_mean_curvature(m.vertices, m.faces, method=method)
        assert np.isfinite(h).all()
        ear_tips = m.vertices[:, 2] > 1.3
        assert h[ear_tips].max() > 8.0          # ear tips: about 13 /unit analytically
        body = np.linalg.norm(m.vertices, axis=1) < 1.02
        assert np.median(h[body]) == pytest.approx(1.0, abs=0.05)


def test_trivial_inputs():
    assert vertex_mean_curvature(np.zeros((0, 3)), np.zeros((0, 3), int)).shape == (0,)
    assert np.all(vertex_mean_curvature(np.eye(3), np.zeros((0, 3), int)) == 0.0)
    one = vertex_mean_curvature([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    assert np.all(one == 0.0)


def test_bad_arguments_raise_value_error_naming_them():
    m = icosphere(1.0, 1)
    with pytest.raises(ValueError, match="method: unknown 'meyer'; choose one of 'rusinkiewicz', 'cotangent'"):
        vertex_mean_curvature(m.vertices, m.faces, method="meyer")
    bad = m.vertices.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="vertices: 1 rows hold NaN or Inf"):
        vertex_mean_curvature(bad, m.faces)
    with pytest.raises(ValueError, match="faces: indices must lie in"):
        vertex_mean_curvature(m.vertices, m.faces + 100)
    with pytest.raises(ValueError, match="vertices: expected shape"):
        vertex_mean_curvature(m.vertices[:, :2], m.faces)
    with pytest.raises(ValueError, match="faces: expected integer"):
        vertex_mean_curvature(m.vertices, m.faces.astype(float))
    with pytest.raises(ValueError, match="smooth_iterations"):
        vertex_mean_curvature(m.vertices, m.faces, smooth_iterations=-1)


def test_signed_false_is_absolute_value():
    m = torus(1.0, 0.6, 32, 16)
    h = vertex_mean_curvature(m.vertices, m.faces)
    assert (h < 0).any()
    assert np.array_equal(vertex_mean_curvature(m.vertices, m.faces, signed=False), np.abs(h))


def test_smoothing_keeps_a_constant_field():
    m = icosphere(3.0, 3)
    h = vertex_mean_curvature(m.vertices, m.faces, smooth_iterations=5)
    assert np.abs(h - 1 / 3).max() < 1e-12


def test_inward_winding_flips_the_sign():
    m = icosphere(1.0, 2)
    h = vertex_mean_curvature(m.vertices, m.faces[:, [0, 2, 1]])
    assert np.abs(h + 1.0).max() < 1e-12


# ---------------------------------------------------------------------------------------------
# properties


_BASE = torus(1.0, 0.35, 20, 10)
_NOISY = _BASE.vertices + np.random.default_rng(3).normal(0.0, 0.01, _BASE.vertices.shape)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(1e-3, 1e3), method=st.sampled_from(METHODS))
def test_scaling_divides_curvature(scale, method):
    h = vertex_mean_curvature(_NOISY, _BASE.faces, method=method)
    hs = vertex_mean_curvature(_NOISY * scale, _BASE.faces, method=method)
    assert np.allclose(hs * scale, h, rtol=1e-9, atol=1e-9 * np.abs(h).max())


@settings(max_examples=25, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
       shift=st.lists(st.floats(-10, 10), min_size=3, max_size=3), method=st.sampled_from(METHODS))
def test_rigid_motion_leaves_curvature_unchanged(q, shift, method):
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    h = vertex_mean_curvature(_NOISY, _BASE.faces, method=method)
    moved = _NOISY @ rot.T + np.asarray(shift)
    assert np.allclose(vertex_mean_curvature(moved, _BASE.faces, method=method), h,
                       rtol=1e-7, atol=1e-7 * np.abs(h).max())


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), method=st.sampled_from(METHODS))
def test_relabelling_leaves_curvature_unchanged(seed, method):
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(_NOISY))
    inverse = np.argsort(perm)
    faces = inverse[_BASE.faces]
    faces = np.roll(faces, rng.integers(3), axis=1)[rng.permutation(len(faces))]
    h = vertex_mean_curvature(_NOISY, _BASE.faces, method=method)
    h2 = vertex_mean_curvature(_NOISY[perm], faces, method=method)
    assert np.allclose(h2, h[perm], rtol=1e-10, atol=1e-10 * np.abs(h).max())


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=9, max_size=9))
def test_vertex_areas_tile_the_triangle(coords):
    v = np.asarray(coords).reshape(3, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[1] - v[0], v[2] - v[0]))
    a = vertex_areas(v, [[0, 1, 2]])
    assert np.all(a >= 0)
    if degenerate_face_mask(v, [[0, 1, 2]])[0]:
        assert np.all(a == 0)
    else:
        assert a.sum() == pytest.approx(area, rel=1e-9, abs=1e-12)


def test_vertex_areas_sum_to_surface_area():
    m = torus(2.0, 0.5, 128, 64)
    # area of the torus 4 pi^2 R r; the mesh is inscribed (measured -0.07 %)
    assert vertex_areas(m.vertices, m.faces).sum() == pytest.approx(4 * np.pi ** 2 * 2.0 * 0.5, rel=2e-3)


# ---------------------------------------------------------------------------------------------
# statistics


def test_weighted_quantiles_midpoint_rule():
    assert weighted_quantiles([3.0, 1.0, 2.0], [1, 1, 1], [0.0, 0.5, 1.0]).tolist() == [1.0, 2.0, 3.0]
    # weight 0 counts for nothing
    assert weighted_quantiles([1.0, 100.0], [1.0, 0.0], [1.0]).tolist() == [1.0]
    with pytest.raises(ValueError, match="weights: all zero"):
        weighted_quantiles([1.0], [0.0], [0.5])
    with pytest.raises(ValueError, match="quantiles"):
        weighted_quantiles([1.0], [1.0], [1.5])


def test_curvature_stats_on_a_torus():
    # Area-weighted mean of H over a torus is 1/(2r) exactly (integral of H dA = 2 pi^2 R); the
    # concave share of the area for R = 1, r = 0.6 is where cos v < -5/6: measured on the mesh
    # within 0.01 of the analytic 0.0767.
    major, minor = 1.0, 0.6
    m = torus(major, minor, 256, 128)
    h = vertex_mean_curvature(m.vertices, m.faces)
    s = curvature_stats(h, vertex_areas(m.vertices, m.faces))
    assert s.mean == pytest.approx(1 / (2 * minor), rel=1e-3)
    v = np.linspace(0, 2 * np.pi, 200001)
    dens = major + minor * np.cos(v)
    frac = dens[np.cos(v) < -major / (2 * minor)].sum() / dens.sum()
    assert s.negative_area_fraction == pytest.approx(frac, abs=0.01)
    assert s.minimum < 0 < s.maximum
    assert s.values == tuple(sorted(s.values))
    assert s.quantile(0.5) == s.values[s.quantiles.index(0.5)]
    with pytest.raises(ValueError, match="was not computed"):
        s.quantile(0.3)


# ---------------------------------------------------------------------------------------------
# cache


def _mesh_file(tmp_path):
    m = icosphere(2.0, 2)
    path = tmp_path / "ball.obj"
    path.write_text("stand-in: the cache only names the file\n")
    return path, m


def test_cache_is_written_then_read(tmp_path):
    path, m = _mesh_file(tmp_path)
    h = cached_vertex_curvature(path, m, method="rusinkiewicz")
    cache = curvature_cache_path(path)
    assert cache.name == "ball.obj.curvature.npz" and cache.exists()
    assert np.allclose(h, 0.5)
    # plant a different answer under the same key: a second call must return it (read, not recomputed)
    with np.load(cache) as data:
        key = str(data["key"])
    np.savez(cache, key=np.array(key), method=np.array("rusinkiewicz"), kappa=np.full(len(h), 7.0))
    assert np.all(cached_vertex_curvature(path, m, method="rusinkiewicz") == 7.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ball.obj", "ball.obj.curvature.npz"]


def test_cache_stale_key_or_method_is_recomputed(tmp_path):
    path, m = _mesh_file(tmp_path)
    cached_vertex_curvature(path, m, method="rusinkiewicz")
    other = icosphere(4.0, 2)
    assert np.allclose(cached_vertex_curvature(path, other, method="rusinkiewicz"), 0.25)
    assert np.allclose(cached_vertex_curvature(path, other, method="cotangent"), 0.25, rtol=1e-3)
    with np.load(curvature_cache_path(path)) as data:
        assert str(data["method"]) == "cotangent"


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated zip", b"not a zip at all" * 10])
def test_cache_corrupt_is_recomputed_and_replaced(tmp_path, content):
    path, m = _mesh_file(tmp_path)
    curvature_cache_path(path).write_bytes(content)
    assert np.allclose(cached_vertex_curvature(path, m), 0.5)
    with np.load(curvature_cache_path(path)) as data:
        assert np.allclose(data["kappa"], 0.5)


def test_cache_wrong_arrays_are_recomputed(tmp_path):
    path, m = _mesh_file(tmp_path)
    h = cached_vertex_curvature(path, m)
    with np.load(curvature_cache_path(path)) as data:
        key = str(data["key"])
    np.savez(curvature_cache_path(path), key=np.array(key), kappa=np.full(3, np.nan))
    assert np.array_equal(cached_vertex_curvature(path, m), h)


def test_cache_unwritable_location_is_skipped(tmp_path):
    # a folder where the cache file would go: cannot be replaced by a file (root cannot either)
    path, m = _mesh_file(tmp_path)
    curvature_cache_path(path).mkdir()
    assert np.allclose(cached_vertex_curvature(path, m), 0.5)
    assert curvature_cache_path(path).is_dir()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_cache_folder_missing_is_skipped(tmp_path):
    m = icosphere(1.0, 1)
    # the parent exists as a file, so the folder can neither be made nor written
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    assert np.allclose(cached_vertex_curvature(blocker / "m.obj", m), 1.0)


# ---------------------------------------------------------------------------------------------
# speed


def test_one_million_vertices_under_five_seconds():
    # The brief: < 5 s for 1M vertices (2M faces) on the 2-core lab machine, default method.
    # Measured 1.2-1.6 s when the machine is idle (up to 4 s while other jobs share its two
    # cores); the best of two runs is compared.
    m = uv_ellipsoid(1.0, 0.8, 0.5, 1414, 708)
    assert len(m.vertices) > 999_000
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        h = vertex_mean_curvature(m.vertices, m.faces)
        best = min(best, time.perf_counter() - t0)
        if best < 2.5:
            break
    assert np.isfinite(h).all()
    assert best < 5.0, f"{best:.2f} s on {os.cpu_count()} cores"


def test_docstring_examples():
    import doctest

    import lut.curvature
    import lut.mesh

    for module in (lut.curvature, lut.mesh):
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, module.__name__
