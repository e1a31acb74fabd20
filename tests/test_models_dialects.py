"""The dialects other tools read: each one written in code, loaded, compared triangle by triangle.

STL keywords in any case, the header word against the content, bytes after endsolid; OBJ's
relative indices, texture/normal forms and groups; PLY's list count types and property order;
3MF components inside build items. The corpus check (counts after the weld against the
manifest, per file) is in test_models_load.py.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from gatekeeper.errors import ModelError
from gatekeeper.models.load import load_model
from test_models_load import CUBE_F, CUBE_V, _3mf, _stl_ascii, _stl_binary, _triangle_soup

TET_V = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], dtype=np.float64)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
CUBE = _triangle_soup(CUBE_V, CUBE_F)
TET = _triangle_soup(TET_V, TET_F)


@pytest.fixture
def load(tmp_path):
    def _load(name, data):
        path = tmp_path / name
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return load_model(path)
    return _load


# ---------------------------------------------------------------------------- STL


@pytest.mark.parametrize("case", ["upper", "mixed"])
def test_ascii_stl_keywords_in_any_case(load, case):
    text = _stl_ascii(CUBE_V, CUBE_F).decode()
    text = text.upper() if case == "upper" else text.replace("facet normal", "Facet Normal").replace("vertex", "VERTEX")
    assert "SOLID" in text or case == "mixed"
    model = load("upper.stl", text)
    assert model.format == "stl-ascii" and _triangle_soup(model.vertices, model.faces) == CUBE


def test_binary_stl_whose_header_reads_like_a_whole_ascii_file_is_binary(load):
    """The header is text with every keyword; the 12 records after it are what counts."""
    model = load("b.stl", _stl_binary(CUBE_V, CUBE_F, header=b"solid x facet normal 0 0 0 vertex 1 2 3 endsolid x"))
    assert model.format == "stl-binary" and _triangle_soup(model.vertices, model.faces) == CUBE


def test_ascii_stl_is_read_as_text_whatever_its_first_word(load):
    """An ASCII file without its "solid" line (facets only) is text, not a bad binary STL."""
    text = _stl_ascii(CUBE_V, CUBE_F).decode()
    body = text[text.index("\n") + 1:text.rindex("endsolid")]
    model = load("facets.stl", body)
    assert model.format == "stl-ascii" and _triangle_soup(model.vertices, model.faces) == CUBE


@pytest.mark.parametrize("garbage", [b"\x00\x01\x02 exporter padding \xff\n", b"trailing words\n" * 3])
def test_bytes_after_endsolid_are_ignored_with_a_warning(load, garbage):
    model = load("g.stl", _stl_ascii(CUBE_V, CUBE_F) + garbage)
    assert _triangle_soup(model.vertices, model.faces) == CUBE
    assert f"warning: ignored {len(garbage.strip())} bytes of trailing data after the last endsolid" in model.notes


def test_an_ascii_stl_cut_short_is_still_refused(tmp_path):
    data = _stl_ascii(CUBE_V, CUBE_F).upper()
    path = tmp_path / "cut.stl"
    path.write_bytes(data[:data.rindex(b"ENDLOOP")])  # cut after the last facet's vertices
    with pytest.raises(ModelError, match="truncated ASCII STL"):
        load_model(path)
    path.write_bytes(data[:-120])  # cut inside a vertex row
    with pytest.raises(ModelError, match="cut.stl: ASCII STL vertex rows"):
        load_model(path)


# ---------------------------------------------------------------------------- OBJ

OBJ = """# a tetrahedron in two groups, every face form
mtllib parts.mtl
o tet
g bottom
v 0 0 0
v 10 0 0
v 0 10 0
vt 0 0
vt 1 0
vt 0 1
vn 0 0 -1
usemtl red
s off
f -3/-3/-1 -1/-1/-1 -2/-2/-1
g sides
v 0 0 10
vn 1 1 1
f 1/1/2 2/2/2 4/3/2
f 1//2 4//2 3//2
f 2/1 3/2 4/3
"""


def test_obj_relative_indices_texture_and_normal_forms_and_groups(load):
    model = load("t.obj", OBJ)
    assert model.format == "obj" and _triangle_soup(model.vertices, model.faces) == TET
    assert not any("out of range" in n for n in model.notes)


def test_obj_relative_index_counts_back_from_the_face_line_not_the_file_end(load):
    """-1 on the first face is vertex 3 (the last one so far), although a fourth follows."""
    model = load("r.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nf 1 2 -1\n")
    got = _triangle_soup(model.vertices, model.faces)
    assert got == _triangle_soup([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2], [0, 1, 3]])


# ---------------------------------------------------------------------------- PLY


def _ply_ascii(count_type: str) -> str:
    head = ["ply", "format ascii 1.0", "element vertex 4", "property float z", "property uchar red",
            "property float x", "property double y", "element face 4",
            f"property list {count_type} int vertex_indices", "property uchar flags", "end_header"]
    rows = [f"{z} 200 {x} {y}" for x, y, z in TET_V] + [f"3 {a} {b} {c} 1" for a, b, c in TET_F]
    return "\n".join(head + rows) + "\n"


@pytest.mark.parametrize("count_type", ["uchar", "uint8", "int", "int32", "ushort", "uint"])
def test_ascii_ply_list_count_types_and_property_order(load, count_type):
    model = load("p.ply", _ply_ascii(count_type))
    assert _triangle_soup(model.vertices, model.faces) == TET


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("count_type,code", [("uchar", "B"), ("int", "i"), ("ushort", "H"), ("uint32", "I")])
def test_binary_ply_list_count_types_and_property_order(load, order, count_type, code):
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 4\nproperty uchar flags\nproperty float y\n"
            f"property double z\nproperty float x\nelement face 4\n"
            f"property uchar red\nproperty list {count_type} int vertex_indices\nend_header\n").encode()
    body = b"".join(struct.pack(order + "Bfdf", 1, y, z, x) for x, y, z in TET_V)
    body += b"".join(struct.pack(order + "B" + code + "3i", 9, 3, *f) for f in TET_F)
    model = load("p.ply", head + body)
    assert model.format == "ply-binary" and _triangle_soup(model.vertices, model.faces) == TET


# ---------------------------------------------------------------------------- 3MF


def test_3mf_component_transform_inside_a_rotated_build_item(load):
    """v' = (v . component) . item, row vectors: scale 2 + shift z 5, then a quarter turn about z + shift x 100."""
    tri = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    assembly = ('<object id="7" type="model"><components>'
                '<component objectid="1" transform="2 0 0 0 2 0 0 0 2 0 0 5"/>'
                '<component objectid="1"/></components></object>')
    quarter = "0 1 0 -1 0 0 0 0 1 100 0 0"  # x -> y, y -> -x
    model = load("a.3mf", _3mf({1: tri}, [(7, quarter)], extra_resources=assembly))
    expected = [[100, 0, 5], [100, 2, 5], [98, 0, 5], [100, 0, 0], [100, 1, 0], [99, 0, 0]]
    assert _triangle_soup(model.vertices, model.faces) == _triangle_soup(np.array(expected, float),
                                                                          [[0, 1, 2], [3, 4, 5]])
