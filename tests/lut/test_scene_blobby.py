"""The built-in blobby mesh (scenes with thin parts): its curvature against the implicit surface's, its
normals, and the scene-aware export's warning for its ears, far past the measured range."""
from __future__ import annotations

import numpy as np
import pytest

from lut.curvature import vertex_areas, vertex_mean_curvature
from lut.mesh import _blobby_field, _field_gradient, blobby
from lut.scene import mesh_curvature, scene_kappa_range


def implicit_mean_curvature(p, e=1e-4):
    """H = (|g|^2 tr(Hess) - g^T Hess g) / (2 |g|^3) of the blobby field, by central differences."""
    f, eye = _blobby_field, np.eye(3) * e
    g = np.stack([(f(p + eye[a]) - f(p - eye[a])) / (2 * e) for a in range(3)], -1)
    hess = np.empty(p.shape[:1] + (3, 3))
    for a in range(3):
        for b in range(3):
            hess[:, a, b] = (f(p + eye[a] + eye[b]) - f(p + eye[a] - eye[b]) - f(p - eye[a] + eye[b])
                             + f(p - eye[a] - eye[b])) / (4 * e * e)
    gn = np.linalg.norm(g, axis=1)
    return (gn ** 2 * np.trace(hess, axis1=1, axis2=2) - np.einsum("ia,iab,ib->i", g, hess, g)) / (2 * gn ** 3)


@pytest.fixture(scope="module")
def mesh():
    return blobby(1.0, 64)


def test_vertices_lie_on_the_surface_and_normals_are_its_gradient(mesh):
    assert np.abs(_blobby_field(mesh.vertices)).max() < 1e-9
    g = _field_gradient(mesh.vertices)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", g, mesh.normals).min() > 1 - 1e-12


def test_curvature_follows_the_implicit_surface(mesh):
    h = vertex_mean_curvature(mesh.vertices, mesh.faces)
    truth = implicit_mean_curvature(mesh.vertices)
    area = vertex_areas(mesh.vertices, mesh.faces)
    moderate = np.abs(truth) < 3.0
    rel = (h - truth)[moderate] / np.maximum(np.abs(truth[moderate]), 1.0)
    rms = float(np.sqrt(np.average(rel ** 2, weights=area[moderate])))
    # measured: 7.4 % at resolution 64, 4.7 % at 96; the plain marching-cubes mesh before the fix: 20 % at 96
    assert rms < 0.1, rms
    sphere = (mesh.vertices[:, 2] < 0.2) & (mesh.vertices[:, 1] < 0.2)       # away from the ears and snout
    assert np.abs(h[sphere] - 1.0).max() < 1e-6


def test_the_ears_are_warned_about_in_a_scene(mesh):
    c = mesh_curvature(mesh.vertices * 30.0, mesh.faces, scale_mm_per_unit=1.0, name="blobby")
    r = scene_kappa_range([c], lut_kappa_min_per_mm=0.0, lut_kappa_max_per_mm=0.07, measured_max_per_mm=1 / 15)
    assert len(r.warnings) == 1 and r.warnings[0].startswith("blobby: ")
    frac = r.per_mesh[0]["beyond_measured"]
    assert 0.02 < frac < 0.4 and f"{frac:.1%} of its area" in r.warnings[0]
    assert r.kappa_max_per_mm == pytest.approx(0.07) and r.per_mesh[0]["kappa_max_per_mm"] > 0.3
