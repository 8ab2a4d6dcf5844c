"""Triangle meshes for curvature: the ``Mesh`` record, a checked loader, and the shapes we ship.

Conventions: vertices ``(V, 3)`` float64 in mesh units (whatever the file uses; the LUT needs
millimetres, see ``Lut.scene_scale_mm_per_unit``); faces ``(F, 3)`` int64, counter-clockwise
seen from outside, so ``(v1 - v0) x (v2 - v0)`` points outward; normals ``(V, 3)`` unit.

:func:`mesh_from_arrays` is core (arrays in, ``ValueError`` for our bugs); :func:`load_mesh` is IO
(``UserError`` for files a person can fix). trimesh and scikit-image are imported where used.
"""
from __future__ import annotations

import math
import warnings as _warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import UserError
from lut.curvature import degenerate_face_mask, edge_face_counts, vertex_normals

#: Largest mesh :func:`load_mesh` accepts (faces): beyond it memory (about 1 kB per face while
#: estimating curvature) and the viewer's frame time are out of reach on a lab laptop.
MAX_FACES = 20_000_000
#: File types :func:`load_mesh` reads, by extension.
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".gltf", ".glb")


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh, welded and free of degenerate faces.

    Attributes
    ----------
    vertices : ndarray, shape (V, 3), float64
        Positions in mesh units; finite. Read-only.
    faces : ndarray, shape (F, 3), int64
        Counter-clockwise (outward) vertex indices; every vertex is used. Read-only.
    normals : ndarray, shape (V, 3), float64
        Unit vertex normals: the file's (averaged over welded copies), else area-weighted ones;
        the analytic ones for :func:`icosphere`, :func:`uv_ellipsoid`, :func:`torus`.
    name : str
        File name or generator call.
    warnings : tuple of str
        What the clean-up changed or found (welded vertices, dropped faces, open boundaries,
        non-manifold edges, flipped orientation), one sentence each; empty for a clean mesh.

    Notes
    -----
    Compared by identity (``eq=False``): numpy arrays have no single truth value.
    """
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    name: str = "mesh"
    warnings: tuple[str, ...] = field(default=())

    def __post_init__(self):
        v = np.array(self.vertices, dtype=np.float64)
        f = np.array(self.faces, dtype=np.int64)
        n = np.array(self.normals, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces: expected shape (F, 3), got {f.shape}")
        if n.shape != v.shape:
            raise ValueError(f"normals: expected shape {v.shape}, got {n.shape}")
        for name, arr in (("vertices", v), ("faces", f), ("normals", n)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "warnings", tuple(self.warnings))


# --------------------------------------------------------------------------------------------
# clean-up (core)


def _weld(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group exactly equal rows; group ids follow each group's first occurrence.

    Returns (first index of each group, group id of each row).
    """
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    sv = v[order]
    new = np.ones(len(v), dtype=bool)
    new[1:] = (sv[1:] != sv[:-1]).any(axis=1)
    starts = np.flatnonzero(new)
    first = np.minimum.reduceat(order, starts) if len(v) else np.zeros(0, np.int64)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    group = np.empty(len(v), dtype=np.int64)
    group[order] = rank[np.cumsum(new) - 1]
    return np.sort(first), group


def _repeated_faces(f: np.ndarray) -> np.ndarray:
    """True for every face whose vertex set an earlier face already has, either winding (F,)."""
    s = np.sort(f, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]
    new = np.ones(len(f), dtype=bool)
    new[1:] = (ss[1:] != ss[:-1]).any(axis=1)
    repeat = np.zeros(len(f), dtype=bool)
    if not new.all():
        repeat[:] = True
        repeat[np.minimum.reduceat(order, np.flatnonzero(new))] = False   # keep the earliest
    return repeat


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Volume enclosed by a closed, outward-wound mesh (negative when wound inwards)."""
    vt = np.ascontiguousarray(v.T)
    total = 0.0
    for start in range(0, len(f), 1 << 16):
        fb = f[start:start + (1 << 16)]
        a, b, c = vt[:, fb[:, 0]], vt[:, fb[:, 1]], vt[:, fb[:, 2]]
        total += float((a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
                        + a[2] * (b[0] * c[1] - b[1] * c[0])).sum())
    return total / 6.0


def _plural(n: int, word: str, words: str | None = None) -> str:
    return f"{n} {word if n == 1 else (words or word + 's')}"


def mesh_from_arrays(vertices, faces, *, name: str = "mesh", normals=None) -> Mesh:
    """Build a clean :class:`Mesh` from raw arrays, saying in ``Mesh.warnings`` what changed.

    Steps, in order: exactly equal vertex positions are welded into one vertex (``-0.0`` equals
    ``0.0``; given normals are averaged); faces with a repeated vertex or zero area
    (``2A <= 1e-12 * longest_edge**2``) are dropped, then exact repeats of a face; vertices no face
    uses are dropped; the winding is flipped when the mesh is closed and encloses negative
    volume, or, for an open mesh with given normals, when the faces mostly disagree with them;
    open boundaries, non-manifold edges and inconsistent winding are counted.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
        Finite positions.
    faces : array_like, shape (F, 3)
        Integer indices into ``vertices``.
    name : str
    normals : array_like, shape (V, 3), optional
        Vertex normals from a file; rows that are not finite or have zero length are recomputed.

    Returns
    -------
    Mesh
        May have no faces when all were degenerate (the caller decides whether that is an error).

    Examples
    --------
    >>> m = mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], [[0, 1, 2], [0, 3, 2]])
    >>> m.vertices.shape, m.warnings
    ((3, 3), ('welded 1 duplicate vertex (exactly equal positions)', 'dropped 1 repeated face', \
'open surface: 3 boundary edges'))
    """
    v = np.array(vertices, dtype=np.float64).reshape(-1, 3) + 0.0   # + 0.0 turns -0.0 into 0.0
    f = np.asarray(faces)
    f = (f.reshape(-1, 3) if f.size else np.zeros((0, 3))).astype(np.int64)
    if not np.isfinite(v).all():
        raise ValueError(f"vertices: {int((~np.isfinite(v)).any(axis=1).sum())} rows hold NaN or Inf")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    n_in = None if normals is None else np.array(normals, dtype=np.float64).reshape(-1, 3)
    if n_in is not None and n_in.shape != v.shape:
        raise ValueError(f"normals: expected shape {v.shape}, got {n_in.shape}")
    notes: list[str] = []

    first, group = _weld(v)
    if len(first) < len(v):
        notes.append(f"welded {_plural(len(v) - len(first), 'duplicate vertex', 'duplicate vertices')} "
                     "(exactly equal positions)")
    if n_in is not None:
        n_in = np.where(np.isfinite(n_in).all(axis=1, keepdims=True), n_in, 0.0)
        if len(first) < len(v):
            n_in = np.stack([np.bincount(group, weights=n_in[:, k], minlength=len(first))
                             for k in range(3)], axis=1)
    if len(first) < len(v):
        v = v[first]
        f = group[f]

    if len(f):
        degenerate = degenerate_face_mask(v, f)
        if degenerate.any():
            notes.append(f"dropped {_plural(int(degenerate.sum()), 'degenerate face')} "
                         "(zero area or a repeated vertex)")
            f = f[~degenerate]
        repeat = _repeated_faces(f)
        if repeat.any():
            notes.append(f"dropped {_plural(int(repeat.sum()), 'repeated face')}")
            f = f[~repeat]

    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    if not used.all():
        notes.append(f"dropped {_plural(int((~used).sum()), 'unused vertex', 'unused vertices')} "
                     "(no face uses them)")
        remap = np.cumsum(used) - 1
        v, f = v[used], remap[f]
        n_in = None if n_in is None else n_in[used]

    if len(f):
        edges, counts = edge_face_counts(f, len(v))
        n_boundary = int((counts == 1).sum())
        n_nonmanifold = int((counts > 2).sum())
        # a manifold edge used twice in the same direction: neighbouring faces wound oppositely
        directed = f.ravel() * np.int64(len(v)) + f[:, [1, 2, 0]].ravel()
        _, dcounts = np.unique(directed, return_counts=True)
        n_inconsistent = int((dcounts > 1).sum())
        flip = False
        if n_boundary == 0 and n_nonmanifold == 0 and n_inconsistent == 0:
            flip = _signed_volume(v, f) < 0
            reason = "the closed surface enclosed negative volume"
        elif n_in is not None:
            computed = vertex_normals(v, f)
            flip = float(np.einsum("ij,ij->", computed, n_in)) < 0
            reason = "the face winding disagreed with the file's normals"
        if flip:
            f = f[:, [0, 2, 1]]
            notes.append(f"flipped the winding of all faces: {reason}")
        if n_boundary:
            notes.append(f"open surface: {_plural(n_boundary, 'boundary edge')}")
        if n_nonmanifold:
            notes.append(f"{_plural(n_nonmanifold, 'non-manifold edge')} (used by 3 or more faces)")
        if n_inconsistent:
            notes.append(f"inconsistent winding on {_plural(n_inconsistent, 'edge')}: "
                         "curvature signs there are unreliable")

    n = vertex_normals(v, f) if len(f) else np.zeros_like(v)
    if n_in is not None:
        length = np.sqrt(np.einsum("ij,ij->i", n_in, n_in))
        ok = length > 0
        n = np.where(ok[:, None], n_in / np.where(ok, length, 1.0)[:, None], n)
    return Mesh(vertices=v, faces=f, normals=n, name=name, warnings=tuple(notes))


# --------------------------------------------------------------------------------------------
# loading (IO)


def _geometry_normals(geom) -> np.ndarray | None:
    """The vertex normals the file gave, or None (trimesh keeps them in its cache)."""
    cache = getattr(geom, "_cache", None)
    try:
        if cache is not None and "vertex_normals" in cache:
            n = np.asarray(geom.vertex_normals, dtype=np.float64)
            if n.shape == np.asarray(geom.vertices).shape:
                return n
    except Exception:  # noqa: BLE001 - normals are optional; compute them instead
        return None
    return None


def _scene_instances(scene) -> list:
    """(geometry, 4x4 transform or None) for every placed instance of a trimesh Scene.

    ``Scene.dump()`` would do the same but copies each geometry, and the copy forgets the
    normals the file gave (trimesh keeps them in a cache).
    """
    out = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry.get(name)
        if geom is None:
            continue
        t = np.asarray(transform, dtype=np.float64)
        out.append((geom, None if np.array_equal(t, np.eye(4)) else t))
    return out


def _text_source(p: Path, suffix: str):
    """(a UTF-8 file object, a note) for an OBJ that is not valid UTF-8, else (None, None).

    OBJ is text whose numbers are ASCII; bytes of another encoding turn up in comments and names
    (``# café`` in Latin-1). trimesh would guess the encoding with charset-normalizer, a guess and
    another dependency; here such bytes are replaced by U+FFFD and the mesh says so. A replaced byte
    inside a vertex or face line makes that line unreadable, and the file is refused as before.
    """
    if suffix != ".obj":
        return None, None
    import io
    data = p.read_bytes()
    try:
        data.decode("utf-8")
        return None, None
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        text = data.decode("utf-8", errors="replace")
        bad = text.count("\ufffd") - data.decode("utf-8", errors="ignore").count("\ufffd")
        note = (f"{p}: {bad} byte sequence(s) that are not UTF-8 (first on line {line}) read as U+FFFD; "
                "they can only be in comments or names: the geometry is ASCII")
        return io.BytesIO(text.encode("utf-8")), note


def load_mesh(path) -> Mesh:
    """Read a triangle mesh (OBJ, PLY, STL, glTF, GLB) through trimesh and clean it.

    A scene with several meshes is flattened (node transforms applied) and concatenated; points,
    lines and other non-triangle geometry are ignored. The clean-up is :func:`mesh_from_arrays`;
    what it changed, and any warning trimesh raised, is in ``Mesh.warnings``.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Mesh
        Named after the file.

    Raises
    ------
    UserError
        Missing or empty file, a folder, an unknown extension, a file trimesh cannot read, no
        triangles, NaN/Inf vertices, face indices out of range, more than :data:`MAX_FACES`
        faces, or nothing left after dropping degenerate faces.
    """
    p = Path(path)
    where = str(p)
    if not p.exists():
        raise UserError(where, "no such file", "check the path (meshes are .obj, .ply, .stl, .gltf, .glb)")
    if p.is_dir():
        raise UserError(where, "is a folder, expected a mesh file")
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise UserError(where, f"unsupported mesh type {p.suffix or '(no extension)'!r}",
                        f"expected one of {', '.join(MESH_SUFFIXES)}")
    if p.stat().st_size == 0:
        raise UserError(where, "empty file (0 bytes), expected a triangle mesh",
                        "export the mesh again")
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        import trimesh

        source, decoded_note = _text_source(p, suffix)
        try:
            if source is None:
                scene = trimesh.load_scene(str(p), file_type=suffix[1:], process=False)
            else:
                scene = trimesh.load_scene(source, file_type=suffix[1:], process=False,
                                           resolver=trimesh.resolvers.FilePathResolver(str(p)))
            instances = _scene_instances(scene)
        except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files
            detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            raise UserError(where, f"not a readable {suffix[1:].upper()} mesh ({detail})",
                            "open it in a mesh editor and export it again") from exc
    notes = [f"trimesh: {w.message}" for w in caught] + ([decoded_note] if decoded_note else [])
    meshes = [(g, t) for g, t in instances if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        kinds = sorted({type(g).__name__ for g, _ in instances}) or ["nothing"]
        raise UserError(where, f"no triangle faces (found {', '.join(kinds)}), expected a triangle mesh",
                        "export surfaces as triangles, not points or lines")
    n_faces = sum(len(g.faces) for g, _ in meshes)
    if n_faces > MAX_FACES:
        raise UserError(where, f"{n_faces:,} faces (limit {MAX_FACES:,})",
                        "decimate the mesh first (for example with Blender's Decimate modifier)")
    parts_v, parts_f, parts_n = [], [], []
    offset = 0
    for g, transform in meshes:
        gv = np.asarray(g.vertices, dtype=np.float64)
        gf = np.asarray(g.faces, dtype=np.int64)
        if gf.size and (gf.min() < 0 or gf.max() >= len(gv)):
            raise UserError(where, f"face indices out of range (vertex {int(gf.max())} of {len(gv)})",
                            "the file is damaged: export it again")
        gn = _geometry_normals(g)
        if transform is not None:
            linear = transform[:3, :3]
            gv = gv @ linear.T + transform[:3, 3]
            if gn is not None:
                det = np.linalg.det(linear)
                gn = gn @ np.linalg.inv(linear) if abs(det) > 0 and np.isfinite(det) else None
            if np.linalg.det(linear) < 0:          # a mirroring node reverses the winding
                gf = gf[:, [0, 2, 1]]
        parts_v.append(gv)
        parts_f.append(gf + offset)
        parts_n.append(gn)
        offset += len(gv)
    v = np.concatenate(parts_v)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise UserError(where, f"{int(bad.sum())} of {len(v)} vertices hold NaN or Inf",
                        "the file is damaged or was exported from a broken scene")
    normals = None
    if all(n is not None for n in parts_n):
        normals = np.concatenate(parts_n)
    if len(meshes) > 1:
        notes.append(f"concatenated {len(meshes)} meshes of the scene")
    mesh = mesh_from_arrays(v, np.concatenate(parts_f), name=p.name, normals=normals)
    if len(mesh.faces) == 0:
        raise UserError(where, f"all {n_faces} faces are degenerate (zero area)",
                        "the mesh has no surface; export it again")
    return Mesh(mesh.vertices, mesh.faces, mesh.normals, mesh.name, tuple(notes) + mesh.warnings)


# --------------------------------------------------------------------------------------------
# shapes we ship (deterministic)


def _check_positive(**kwargs) -> None:
    for key, value in kwargs.items():
        if not (isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value)
                and value > 0):
            raise ValueError(f"{key}: expected a finite number > 0, got {value!r}")


def _check_count(minimum: int, **kwargs) -> None:
    for key, value in kwargs.items():
        if int(value) != value or value < minimum:
            raise ValueError(f"{key}: expected an integer >= {minimum}, got {value!r}")


def icosphere(radius: float = 1.0, subdivisions: int = 3) -> Mesh:
    """Sphere from a subdivided icosahedron, every vertex on the sphere.

    Parameters
    ----------
    radius : float
        In mesh units (mean curvature ``1 / radius``).
    subdivisions : int
        Each splits every triangle in four: ``10 * 4**s + 2`` vertices, ``20 * 4**s`` faces.

    Examples
    --------
    >>> m = icosphere(1.0, 2)
    >>> m.vertices.shape, m.faces.shape
    ((162, 3), (320, 3))
    """
    _check_positive(radius=radius)
    _check_count(0, subdivisions=subdivisions)
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(int(subdivisions)):
        a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
        key = np.minimum(a, b) * len(v) + np.maximum(a, b)
        uniq, inv = np.unique(key, return_inverse=True)
        lo, hi = uniq // len(v), uniq % len(v)
        mid = v[lo] + v[hi]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = (inv + len(v)).reshape(-1, 3)                      # midpoints of edges 01, 12, 20
        v = np.concatenate([v, mid])
        f = np.concatenate([np.stack([f[:, 0], m[:, 0], m[:, 2]], 1), np.stack([f[:, 1], m[:, 1], m[:, 0]], 1),
                            np.stack([f[:, 2], m[:, 2], m[:, 1]], 1), m])
    v = v * float(radius)
    return Mesh(v, f, v / float(radius), name=f"icosphere(radius={radius}, subdivisions={subdivisions})")


def _grid_faces(rows: int, cols: int, *, wrap_cols: bool, wrap_rows: bool) -> np.ndarray:
    """Two triangles per cell of a ``rows x cols`` vertex grid, index ``r * cols + c``."""
    r_max = rows if wrap_rows else rows - 1
    c_max = cols if wrap_cols else cols - 1
    r, c = np.meshgrid(np.arange(r_max), np.arange(c_max), indexing="ij")
    r, c = r.ravel(), c.ravel()
    r1, c1 = (r + 1) % rows, (c + 1) % cols
    i00, i01, i10, i11 = r * cols + c, r * cols + c1, r1 * cols + c, r1 * cols + c1
    return np.concatenate([np.stack([i00, i10, i11], 1), np.stack([i00, i11, i01], 1)]).astype(np.int64)


def uv_ellipsoid(a: float = 1.0, b: float = 1.0, c: float = 1.0, n_u: int = 64, n_v: int = 32) -> Mesh:
    """Ellipsoid ``x^2/a^2 + y^2/b^2 + z^2/c^2 = 1`` on a longitude x latitude grid with two poles.

    Vertex ``(u, v)``: ``(a sin v cos u, b sin v sin u, c cos v)``, ``u = 2 pi i / n_u``,
    ``v = pi j / n_v`` for ``j = 1 .. n_v - 1``; poles at ``(0, 0, +-c)`` have valence ``n_u``.

    Parameters
    ----------
    a, b, c : float
        Semi-axes along x, y, z in mesh units.
    n_u : int
        Vertices around each latitude ring (>= 3).
    n_v : int
        Latitude bands from pole to pole (>= 2): ``n_u * (n_v - 1) + 2`` vertices.

    Examples
    --------
    >>> uv_ellipsoid(2.0, 1.0, 1.0, 8, 4).vertices.shape
    (26, 3)
    """
    _check_positive(a=a, b=b, c=c)
    _check_count(3, n_u=n_u)
    _check_count(2, n_v=n_v)
    n_u, n_v = int(n_u), int(n_v)
    u = 2.0 * np.pi * np.arange(n_u) / n_u
    v = np.pi * np.arange(1, n_v) / n_v
    vv, uu = np.meshgrid(v, u, indexing="ij")
    ring = np.stack([a * np.sin(vv) * np.cos(uu), b * np.sin(vv) * np.sin(uu), c * np.cos(vv)], -1).reshape(-1, 3)
    north, south = len(ring), len(ring) + 1
    verts = np.concatenate([ring, [[0.0, 0.0, c], [0.0, 0.0, -c]]])
    # v grows from the north pole southwards and u anticlockwise about +z: (dv, du) is outward
    body = _grid_faces(n_v - 1, n_u, wrap_cols=True, wrap_rows=False)
    i = np.arange(n_u)
    cap_n = np.stack([np.full(n_u, north), i, (i + 1) % n_u], 1)
    last = (n_v - 2) * n_u
    cap_s = np.stack([np.full(n_u, south), last + (i + 1) % n_u, last + i], 1)
    faces = np.concatenate([cap_n, body, cap_s]).astype(np.int64)
    normals = verts / np.array([a * a, b * b, c * c])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return Mesh(verts, faces, normals, name=f"uv_ellipsoid(a={a}, b={b}, c={c}, n_u={n_u}, n_v={n_v})")


def torus(major_radius: float = 1.0, minor_radius: float = 0.25, n_major: int = 64, n_minor: int = 32) -> Mesh:
    """Torus about the z axis: ``((R + r cos v) cos u, (R + r cos v) sin u, r sin v)``.

    Mean curvature (outward normals) ``H = (R + 2 r cos v) / (2 r (R + r cos v))``.

    Parameters
    ----------
    major_radius, minor_radius : float
        ``R > r > 0`` in mesh units.
    n_major, n_minor : int
        Vertices around the z axis and around the tube (>= 3 each).

    Examples
    --------
    >>> torus(2.0, 0.5, 16, 8).faces.shape
    (256, 3)
    """
    _check_positive(major_radius=major_radius, minor_radius=minor_radius)
    if not minor_radius < major_radius:
        raise ValueError(f"minor_radius: expected < major_radius {major_radius}, got {minor_radius}")
    _check_count(3, n_major=n_major, n_minor=n_minor)
    n_major, n_minor = int(n_major), int(n_minor)
    u = 2.0 * np.pi * np.arange(n_major) / n_major
    v = 2.0 * np.pi * np.arange(n_minor) / n_minor
    uu, vv = np.meshgrid(u, v, indexing="ij")
    R, r = float(major_radius), float(minor_radius)
    verts = np.stack([(R + r * np.cos(vv)) * np.cos(uu), (R + r * np.cos(vv)) * np.sin(uu),
                      r * np.sin(vv)], -1).reshape(-1, 3)
    normals = np.stack([np.cos(vv) * np.cos(uu), np.cos(vv) * np.sin(uu), np.sin(vv)], -1).reshape(-1, 3)
    # rows follow u, columns v; (du, dv) is outward
    faces = _grid_faces(n_major, n_minor, wrap_cols=True, wrap_rows=True)
    return Mesh(verts, faces, normals,
                name=f"torus(major_radius={R}, minor_radius={r}, n_major={n_major}, n_minor={n_minor})")


def _ellipsoid_sdf(p: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Approximate signed distance to an axis-aligned ellipsoid (Quilez's bound), (..., 3) -> (...)."""
    k0 = np.linalg.norm(p / radii, axis=-1)
    k1 = np.linalg.norm(p / (radii * radii), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _smooth_min_c2(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Cubic polynomial smooth minimum (Quilez): min(a, b) - k h^3 / 6, h = max(k - |a - b|, 0) / k.

    C2, so the surface's curvature is continuous across the blend (the quadratic smooth minimum
    is only C1: curvature steps where the blend starts, visible in curvature-driven shading).
    """
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * h * k / 6.0


def _blobby_field(p: np.ndarray) -> np.ndarray:
    """The blobby shape's implicit function at points (..., 3) of the unit-radius frame (< 0 inside).

    A smooth union (:func:`_smooth_min_c2`) of the unit sphere's signed distance, two flattened
    ellipsoids leaning outwards on top (the ears) and one towards +y (the snout).
    """
    d = np.linalg.norm(p, axis=-1) - 1.0
    for side in (-1.0, 1.0):
        ang = side * 0.35                                      # ears lean outwards
        c, s = np.cos(ang), np.sin(ang)
        q = p - np.array([side * 0.45, 0.0, 0.95])
        qx = c * q[..., 0] - s * q[..., 2]
        qz = s * q[..., 0] + c * q[..., 2]
        local = np.stack([qx, q[..., 1], qz], -1)
        d = _smooth_min_c2(d, _ellipsoid_sdf(local, np.array([0.36, 0.15, 0.5])), 0.16)
    snout = _ellipsoid_sdf(p - np.array([0.0, 0.95, -0.1]), np.array([0.25, 0.5, 0.25]))
    return _smooth_min_c2(d, snout, 0.3)


def _field_gradient(p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference gradient of :func:`_blobby_field` at points (N, 3)."""
    g = np.empty_like(p)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[:, k] = (_blobby_field(p + e) - _blobby_field(p - e)) / (2.0 * h)
    return g


def _project_to_surface(p: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Newton steps along the gradient onto the zero level: p - f grad f / |grad f|^2."""
    for _ in range(iterations):
        g = _field_gradient(p)
        p = p - (_blobby_field(p) / np.maximum(np.einsum("ij,ij->i", g, g), 1e-30))[:, None] * g
    return p


def _relax_on_surface(v: np.ndarray, f: np.ndarray, iterations: int, *, step: float = 0.5) -> np.ndarray:
    """Tangential Laplacian relaxation: move each vertex towards its neighbours' mean within the
    tangent plane, then back onto the surface. Evens out marching-cubes slivers; the shape stays."""
    n_v = len(v)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    key = np.unique(i * n_v + j)                               # each directed edge once
    i, j = key // n_v, key % n_v
    count = np.bincount(i, minlength=n_v).astype(np.float64)
    for _ in range(iterations):
        mean = np.stack([np.bincount(i, weights=v[j, k], minlength=n_v) for k in range(3)], 1) / count[:, None]
        n = _field_gradient(v)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d = mean - v
        d -= np.einsum("ij,ij->i", d, n)[:, None] * n
        v = _project_to_surface(v + step * d, iterations=2)
    return v


def blobby(radius: float = 1.0, resolution: int = 64, *, relax_iterations: int = 4) -> Mesh:
    """A head-like closed shape with thin parts: a sphere with two thin ear flaps and a snout.

    Built as the zero level of a smooth union of signed distances (sphere of ``radius``, two
    flattened ellipsoids (semi-axes 0.36, 0.15, 0.5 radius along x, y, z) leaning outwards on top, one
    snout (0.25, 0.5, 0.25 radius) towards +y, joined by a C2 smooth minimum so that curvature is
    continuous across the joins; :func:`_blobby_field`) with scikit-image's marching cubes. The
    marching-cubes vertices are then moved onto the exact zero level (Newton steps along the
    field's gradient) and evened out along the surface (``relax_iterations`` passes of tangential
    relaxation, each followed by projection); the normals are the field's gradient there.
    Degenerate triangles are removed. The ear tips reach a mean curvature of about ``13 / radius``:
    use it for tiny features and irregular triangulations. No closed-form curvature, but the
    implicit surface's is computable (``div(grad f / |grad f|) / 2``).

    Measured at resolution 96 against that implicit curvature (vertices with |H| < 3 / radius), with
    the Rusinkiewicz estimator: relative RMS 4.7 % (99th percentile 22 %); on the sphere part
    exact. The plain marching-cubes mesh this replaces (C1 blend, grid-interpolated vertices,
    face-averaged normals) had 11 % scatter on the sphere part (99th percentile 34 %), normals up
    to 18 deg off the surface's, and stepped shading.

    Parameters
    ----------
    radius : float
        Radius of the main sphere in mesh units.
    resolution : int
        Grid cells along the longest side of the bounding box (>= 16).
    relax_iterations : int
        Passes of tangential relaxation (0: the marching-cubes triangulation, projected).

    Examples
    --------
    >>> m = blobby(1.0, 24)
    >>> bool(len(m.faces) > 1000), m.warnings
    (True, ())
    """
    _check_positive(radius=radius)
    _check_count(16, resolution=resolution)
    _check_count(0, relax_iterations=relax_iterations)
    from skimage.measure import marching_cubes

    lo = np.array([-1.3, -1.3, -1.3])
    hi = np.array([1.3, 1.65, 1.8])
    step = float((hi - lo).max()) / int(resolution)
    axes = [lo[i] + step * np.arange(int(np.ceil((hi[i] - lo[i]) / step)) + 1) for i in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    d = np.pad(_blobby_field(p), 1, constant_values=1.0)      # closed: outside on every side
    lo = lo - step
    verts, faces, _, _ = marching_cubes(d, level=0.0, spacing=(step, step, step), allow_degenerate=False)
    faces = faces.astype(np.int64)
    verts = _project_to_surface(verts + lo)
    if relax_iterations:
        verts = _relax_on_surface(verts, faces, int(relax_iterations))
    normals = _field_gradient(verts)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    name = f"blobby(radius={radius}, resolution={resolution})"
    return mesh_from_arrays(verts * float(radius), faces, name=name, normals=normals)


__all__ = ["MAX_FACES", "MESH_SUFFIXES", "Mesh", "blobby", "icosphere", "load_mesh", "mesh_from_arrays",
           "torus", "uv_ellipsoid"]
