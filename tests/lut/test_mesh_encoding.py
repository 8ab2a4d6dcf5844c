"""Issue 14, part 7: a valid OBJ with one non-UTF-8 byte in a comment loads (it was refused: trimesh
wanted charset-normalizer to guess the encoding); one in a vertex line is still refused."""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import UserError
from lut.mesh import load_mesh

TETRA = (b"# tetrahedron, caf\xe9 (Latin-1)\n"
         b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
         b"o pi\xe8ce\n"
         b"f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")


def test_a_latin1_comment_and_name_load(tmp_path):
    p = tmp_path / "t.obj"
    p.write_bytes(TETRA)
    m = load_mesh(p)
    assert len(m.faces) == 4
    assert sorted(map(tuple, np.asarray(m.vertices).tolist())) == [(0, 0, 0), (0, 0, 1), (0, 1, 0), (1, 0, 0)]
    (note,) = [w for w in m.warnings if "not UTF-8" in w]
    assert "2 byte sequence(s)" in note and "first on line 1" in note


def test_the_same_mesh_in_utf8_loads_the_same_without_a_note(tmp_path):
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    a.write_bytes(TETRA)
    b.write_bytes(TETRA.decode("latin-1").encode("utf-8"))
    ma, mb = load_mesh(a), load_mesh(b)
    assert np.array_equal(ma.vertices, mb.vertices) and np.array_equal(ma.faces, mb.faces)
    assert not [w for w in mb.warnings if "UTF-8" in w]


def test_a_non_utf8_byte_in_a_vertex_line_is_refused(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_bytes(TETRA.replace(b"v 1 0 0", b"v 1 \xe90 0"))
    with pytest.raises(UserError) as info:
        load_mesh(p)
    assert info.value.message().startswith(f"{p}: not a readable OBJ mesh")
