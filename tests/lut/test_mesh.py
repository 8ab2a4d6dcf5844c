"""The Mesh record, the clean-up, the loader on real files written by trimesh, and the generators."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.errors import UserError, run_cli
from lut import mesh as mesh_module
from lut.curvature import edge_face_counts, vertex_mean_curvature, vertex_normals
from lut.mesh import Mesh, blobby, icosphere, load_mesh, mesh_from_arrays, torus, uv_ellipsoid


def closed_manifold(m: Mesh) -> bool:
    return bool(np.all(edge_face_counts(m.faces, len(m.vertices))[1] == 2))


def volume(m: Mesh) -> float:
    p = m.vertices[m.faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def trimesh_of(m: Mesh):
    import trimesh

    return trimesh.Trimesh(m.vertices, m.faces, process=False)


# ---------------------------------------------------------------------------------------------
# generators


@pytest.mark.parametrize("subdivisions", [0, 1, 3])
def test_icosphere(subdivisions):
    m = icosphere(2.5, subdivisions)
    assert m.vertices.shape == (10 * 4 ** subdivisions + 2, 3)
    assert m.faces.shape == (20 * 4 ** subdivisions, 3)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert np.allclose(np.linalg.norm(m.vertices, axis=1), 2.5, rtol=1e-14)
    assert np.allclose(m.normals, m.vertices / 2.5)
    assert closed_manifold(m) and volume(m) > 0
    assert m.warnings == ()
    assert np.array_equal(icosphere(2.5, subdivisions).vertices, m.vertices)


def test_uv_ellipsoid():
    m = uv_ellipsoid(3.0, 2.0, 1.0, 48, 24)
    assert m.vertices.shape == (48 * 23 + 2, 3)
    p = m.vertices
    assert np.allclose((p[:, 0] / 3) ** 2 + (p[:, 1] / 2) ** 2 + p[:, 2] ** 2, 1.0)
    assert closed_manifold(m)
    # inscribed polyhedron: a little under 4/3 pi abc (measured -0.9 %)
    assert volume(m) == pytest.approx(4 / 3 * math.pi * 6.0, rel=0.015)
    assert np.einsum("ij,ij->i", m.normals, vertex_normals(m.vertices, m.faces)).min() > 0.99
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)


def test_torus():
    m = torus(2.0, 0.5, 48, 24)
    assert m.vertices.shape == (48 * 24, 3) and m.faces.shape == (2 * 48 * 24, 3)
    assert closed_manifold(m)
    assert volume(m) == pytest.approx(2 * math.pi ** 2 * 2.0 * 0.25, rel=0.015)
    assert np.einsum("ij,ij->i", m.normals, vertex_normals(m.vertices, m.faces)).min() > 0.99


def test_blobby_is_closed_deterministic_and_thin_eared():
    m = blobby(1.0, 40)
    assert m.warnings == ()
    assert closed_manifold(m) and volume(m) > 4.0
    again = blobby(1.0, 40)
    assert np.array_equal(again.vertices, m.vertices) and np.array_equal(again.faces, m.faces)
    ears = m.vertices[m.vertices[:, 2] > 1.2]
    assert len(ears) > 20
    assert np.ptp(ears[:, 1]) < 0.35            # thin: the flaps are 0.3 thick
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    scaled = blobby(10.0, 40)
    assert np.allclose(scaled.vertices, 10.0 * m.vertices)


@pytest.mark.parametrize("call, name", [
    (lambda: icosphere(-1.0, 2), "radius"),
    (lambda: icosphere(1.0, 1.5), "subdivisions"),
    (lambda: uv_ellipsoid(1.0, float("nan"), 1.0), "b"),
    (lambda: uv_ellipsoid(1.0, 1.0, 1.0, 2, 8), "n_u"),
    (lambda: torus(1.0, 2.0), "minor_radius"),
    (lambda: torus(1.0, 0.5, 8, 2), "n_minor"),
    (lambda: blobby(1.0, 4), "resolution"),
])
def test_generator_arguments_are_checked(call, name):
    with pytest.raises(ValueError, match=f"^{name}: "):
        call()


# ---------------------------------------------------------------------------------------------
# Mesh and the clean-up


def test_mesh_is_immutable():
    m = icosphere(1.0, 1)
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.name = "other"
    with pytest.raises(ValueError, match="normals: expected shape"):
        Mesh(m.vertices, m.faces, m.normals[:3])


def test_clean_up_welds_and_drops_and_says_so():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [-0.0, 1, 0], [9, 9, 9], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4], [0, 1, 6], [2, 1, 0]])
    m = mesh_from_arrays(v, f, name="t")
    assert m.vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert m.faces.tolist() == [[0, 1, 2]]
    assert m.warnings == (
        "welded 2 duplicate vertices (exactly equal positions)",
        "dropped 1 degenerate face (zero area or a repeated vertex)",
        "dropped 2 repeated faces",
        "dropped 2 unused vertices (no face uses them)",
        "open surface: 3 boundary edges",
    )


def test_clean_up_averages_file_normals_of_welded_copies():
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]]
    n = [[0, 0, 1], [0, 0, 1], [0, 0, 1], [1, 0, 0]]
    m = mesh_from_arrays(v, [[0, 1, 2], [3, 1, 2]], normals=n)
    assert np.allclose(m.normals[0], np.array([1, 0, 1]) / math.sqrt(2))


def test_clean_up_flips_an_inside_out_closed_mesh():
    ball = icosphere(1.0, 2)
    m = mesh_from_arrays(ball.vertices, ball.faces[:, [0, 2, 1]])
    assert m.warnings == ("flipped the winding of all faces: the closed surface enclosed negative volume",)
    assert np.allclose(vertex_mean_curvature(m.vertices, m.faces), 1.0)


def test_clean_up_flips_an_open_mesh_against_its_file_normals():
    ball = icosphere(1.0, 2)
    f = ball.faces[ball.vertices[ball.faces][:, :, 2].min(axis=1) > -1e-9][:, [0, 2, 1]]
    m = mesh_from_arrays(ball.vertices, f, normals=ball.normals)
    assert "flipped the winding of all faces: the face winding disagreed with the file's normals" in m.warnings
    assert np.median(vertex_mean_curvature(m.vertices, m.faces)) == pytest.approx(1.0)


def test_clean_up_reports_non_manifold_and_inconsistent_winding():
    ball = icosphere(1.0, 2)
    a, b = ball.faces[0, :2]
    v = np.concatenate([ball.vertices, [[3.0, 3.0, 3.0]]])
    fin = mesh_from_arrays(v, np.concatenate([ball.faces, [[a, b, len(v) - 1]]]))
    assert "1 non-manifold edge (used by 3 or more faces)" in fin.warnings
    f = ball.faces.copy()
    f[0] = f[0, [0, 2, 1]]
    odd = mesh_from_arrays(ball.vertices, f)
    assert odd.warnings == ("inconsistent winding on 3 edges: curvature signs there are unreliable",)


def test_clean_up_refuses_nan_as_a_bug():
    with pytest.raises(ValueError, match="vertices: 1 rows hold NaN"):
        mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]], [[0, 1, 2]])


# ---------------------------------------------------------------------------------------------
# loading real files


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb", ".gltf"])
def test_load_round_trip(tmp_path, suffix):
    ball = icosphere(2.0, 3)
    path = tmp_path / f"ball{suffix}"
    exported = trimesh_of(ball).export(file_type=suffix[1:])
    if isinstance(exported, dict):           # glTF: the JSON and its buffers
        for name, data in exported.items():
            (tmp_path / ("ball.gltf" if name == "model.gltf" else name)).write_bytes(data)
    else:
        path.write_bytes(exported if isinstance(exported, bytes) else exported.encode())
    m = load_mesh(path)
    assert m.name == path.name
    assert len(m.vertices) == len(ball.vertices) and len(m.faces) == len(ball.faces)
    if suffix == ".stl":                     # STL stores three corners per face: welded here
        assert m.warnings == ("welded 3198 duplicate vertices (exactly equal positions)",)
    else:
        assert m.warnings == ()
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    # float32 files (STL, glTF) round positions to 1e-7: curvature stays within 1e-4 of 1/r
    assert np.abs(vertex_mean_curvature(m.vertices, m.faces) - 0.5).max() < 1e-4


def test_load_uses_normals_from_the_file(tmp_path):
    path = tmp_path / "tri.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0.6 0.8\nvn 0 0.6 0.8\nvn 0 0.6 0.8\n"
                    "f 1//1 2//2 3//3\n")
    m = load_mesh(path)
    assert np.allclose(m.normals, [[0, 0.6, 0.8]] * 3)
    no_normals = tmp_path / "bare.obj"
    no_normals.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert np.allclose(load_mesh(no_normals).normals, [[0, 0, 1]] * 3)


def test_load_scene_concatenates_with_transforms(tmp_path):
    import trimesh

    ball = icosphere(1.0, 2)
    scene = trimesh.Scene()
    scene.add_geometry(trimesh_of(ball), node_name="left")
    scene.add_geometry(trimesh_of(ball), node_name="right",
                       transform=trimesh.transformations.translation_matrix([3.0, 0.0, 0.0]))
    path = tmp_path / "two.glb"
    path.write_bytes(scene.export(file_type="glb"))
    m = load_mesh(path)
    assert len(m.vertices) == 2 * len(ball.vertices)
    assert m.vertices[:, 0].max() == pytest.approx(4.0)
    assert m.warnings == ("concatenated 2 meshes of the scene",)


def test_load_drops_degenerate_faces_and_says_so(tmp_path):
    path = tmp_path / "deg.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    m = load_mesh(path)
    assert len(m.faces) == 1 and len(m.vertices) == 3
    assert "dropped 1 degenerate face (zero area or a repeated vertex)" in m.warnings


def _user_error(path) -> UserError:
    with pytest.raises(UserError) as info:
        load_mesh(path)
    return info.value


@pytest.mark.parametrize("name, content, what", [
    ("empty.obj", b"", "empty file (0 bytes), expected a triangle mesh"),
    ("junk.ply", b"hello world\n", "not a readable PLY mesh (ValueError: Not a ply file!)"),
    ("junk.glb", b"glTF1234", "not a readable GLB mesh"),
    ("lines.obj", b"this is not\nan obj\n", "no triangle faces (found nothing), expected a triangle mesh"),
    ("points.obj", b"v 0 0 0\nv 1 0 0\n", "no triangle faces (found PointCloud)"),
    ("nan.obj", b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "1 of 3 vertices hold NaN or Inf"),
    ("inf.obj", b"v 0 0 0\nv 1 0 0\nv inf 1 0\nf 1 2 3\n", "1 of 3 vertices hold NaN or Inf"),
    ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "all 1 faces are degenerate (zero area)"),
    ("range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "not a readable OBJ mesh"),
    ("model.fbx", b"x", "unsupported mesh type '.fbx'"),
    ("noext", b"x", "unsupported mesh type '(no extension)'"),
])
def test_bad_files_raise_user_error(tmp_path, name, content, what):
    path = tmp_path / name
    path.write_bytes(content)
    err = _user_error(path)
    assert err.where == str(path)
    assert what in err.what
    assert err.message().startswith(f"{path}: ")


def test_point_cloud_ply_has_no_faces(tmp_path):
    import trimesh

    path = tmp_path / "cloud.ply"
    path.write_bytes(trimesh.PointCloud(icosphere(1.0, 1).vertices).export(file_type="ply"))
    assert _user_error(path).what.startswith("no triangle faces (found PointCloud)")


def test_missing_file_and_folder(tmp_path):
    err = _user_error(tmp_path / "nope.obj")
    assert err.what == "no such file" and "check the path" in err.hint
    assert _user_error(tmp_path).what == "is a folder, expected a mesh file"


def test_too_many_faces(tmp_path, monkeypatch):
    path = tmp_path / "ball.ply"
    path.write_bytes(trimesh_of(icosphere(1.0, 2)).export(file_type="ply"))
    monkeypatch.setattr(mesh_module, "MAX_FACES", 100)
    err = _user_error(path)
    assert err.what == "320 faces (limit 100)"
    assert "decimate" in err.hint
    assert mesh_module.MAX_FACES == 100 and 20_000_000 > 100  # the shipped limit is 20M


def test_user_error_prints_one_message_and_no_traceback(tmp_path, capsys):
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    assert run_cli(lambda: load_mesh(path) and 0) == 1
    err = capsys.readouterr().err
    assert err == f"{path}: empty file (0 bytes), expected a triangle mesh\n  hint: export the mesh again\n"
    assert "Traceback" not in err
