"""load_model: every format round-trips, the real corpus loads (or is refused) as its manifest says."""

from __future__ import annotations

import gzip
import io
import struct
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gatekeeper.errors import ModelError
from gatekeeper.models.load import load_model, weld_vertices

# A closed unit-ish tetrahedron-pair mesh with shared vertices, for round trips.
CUBE_V = np.array([[0, 0, 0], [10, 0, 0], [10, 20, 0], [0, 20, 0],
                   [0, 0, 30], [10, 0, 30], [10, 20, 30], [0, 20, 30]], dtype=np.float64)
CUBE_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
CUBE_F = np.array([[q[0], q[i], q[i + 1]] for q in CUBE_QUADS for i in (1, 2)], dtype=np.int64)


def _triangle_soup(vertices, faces):
    """The set of triangles as sorted coordinate tuples: equal whatever the vertex numbering."""
    tris = np.asarray(vertices)[np.asarray(faces)]  # (f, 3, 3)
    return sorted(tuple(map(tuple, np.round(t, 5))) for t in tris)


def _stl_binary(vertices, faces, header=b"binary"):
    out = io.BytesIO()
    out.write(header.ljust(80, b" ")[:80])
    out.write(struct.pack("<I", len(faces)))
    for f in faces:
        out.write(struct.pack("<3f", 0, 0, 0))
        for i in f:
            out.write(struct.pack("<3f", *vertices[i]))
        out.write(b"\0\0")
    return out.getvalue()


def _stl_ascii(vertices, faces, newline="\n", solids=1):
    parts = []
    chunks = np.array_split(np.arange(len(faces)), solids)
    for s, chunk in enumerate(chunks):
        parts.append(f"solid part{s}")
        for k in chunk:
            parts += ["  facet normal 0 0 0", "    outer loop"]
            parts += [f"      vertex {x:.6e} {y:.6e} {z:.6e}" for x, y, z in vertices[faces[k]]]
            parts += ["    endloop", "  endfacet"]
        parts.append(f"endsolid part{s}")
    return (newline.join(parts) + newline).encode()


def _ply(vertices, faces, fmt="ascii", polygons=None):
    polygons = [list(f) for f in faces] if polygons is None else polygons
    head = [f"ply", f"format {fmt} 1.0", "comment test", f"element vertex {len(vertices)}",
            "property float x", "property float y", "property float z", "property uchar red"]
    if polygons:
        head += [f"element face {len(polygons)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    out = ("\n".join(head) + "\n").encode()
    if fmt == "ascii":
        out += "".join(f"{x} {y} {z} 7\n" for x, y, z in vertices).encode()
        out += "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in polygons).encode()
        return out
    e = "<" if fmt == "binary_little_endian" else ">"
    out += b"".join(struct.pack(e + "3fB", *v, 7) for v in vertices)
    out += b"".join(struct.pack(e + "B", len(p)) + struct.pack(e + f"{len(p)}i", *p) for p in polygons)
    return out


def _3mf(objects, items, unit="millimeter", extra_members=(), extra_resources=""):
    res = []
    for oid, (v, f) in objects.items():
        verts = "".join(f'<vertex x="{x}" y="{y}" z="{z}"/>' for x, y, z in v)
        tris = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in f)
        res.append(f'<object id="{oid}" type="model"><mesh><vertices>{verts}</vertices>'
                   f'<triangles>{tris}</triangles></mesh></object>')
    build = "".join(f'<item objectid="{oid}"' + (f' transform="{t}"' if t else "") + "/>" for oid, t in items)
    model = (f'<?xml version="1.0" encoding="UTF-8"?><model unit="{unit}" '
             f'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
             f'<resources>{"".join(res)}{extra_resources}</resources><build>{build}</build></model>')
    rels = ('<?xml version="1.0" encoding="UTF-8"?><Relationships xmlns="http://schemas.openxmlformats.org/'
            'package/2006/relationships"><Relationship Target="/3D/3dmodel.model" Id="rel0" '
            'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/></Relationships>')
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("_rels/.rels", rels)
        z.writestr("3D/3dmodel.model", model)
        for name, data in extra_members:
            z.writestr(name, data)
    return out.getvalue()


@pytest.fixture
def write(tmp_path):
    def _write(name, data):
        path = tmp_path / name
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return path
    return _write


# ---------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("kind", ["stl-binary", "stl-solid-header", "stl-ascii", "stl-crlf", "stl-cr",
                                  "stl-two-solids", "ply-ascii", "ply-le", "ply-be", "ply-quads",
                                  "ply-quads-le", "obj-quads", "off", "3mf", "stl.gz"])
def test_every_format_round_trips_the_box(kind, write):
    name, data = {
        "stl-binary": ("a.stl", lambda: _stl_binary(CUBE_V, CUBE_F)),
        "stl-solid-header": ("a.stl", lambda: _stl_binary(CUBE_V, CUBE_F, header=b"solid exported by CAD")),
        "stl-ascii": ("a.stl", lambda: _stl_ascii(CUBE_V, CUBE_F)),
        "stl-crlf": ("a.stl", lambda: _stl_ascii(CUBE_V, CUBE_F, "\r\n")),
        "stl-cr": ("a.stl", lambda: _stl_ascii(CUBE_V, CUBE_F, "\r")),
        "stl-two-solids": ("a.stl", lambda: _stl_ascii(CUBE_V, CUBE_F, solids=2)),
        "ply-ascii": ("a.ply", lambda: _ply(CUBE_V, CUBE_F)),
        "ply-le": ("a.ply", lambda: _ply(CUBE_V, CUBE_F, "binary_little_endian")),
        "ply-be": ("a.ply", lambda: _ply(CUBE_V, CUBE_F, "binary_big_endian")),
        "ply-quads": ("a.ply", lambda: _ply(CUBE_V, None, polygons=CUBE_QUADS[:3] + [list(f) for f in CUBE_F[6:]])),
        "ply-quads-le": ("a.ply", lambda: _ply(CUBE_V, None, "binary_little_endian",
                                               polygons=CUBE_QUADS[:3] + [list(f) for f in CUBE_F[6:]])),
        "obj-quads": ("a.obj", lambda: "o box\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_V)
                      + "".join("f " + " ".join(f"{i + 1}/1/1" for i in q) + "\n" for q in CUBE_QUADS)),
        "off": ("a.off", lambda: "OFF\n# a comment\n8 6 0\n" + "".join(f"{x} {y} {z}\n" for x, y, z in CUBE_V)
                + "".join("4 " + " ".join(map(str, q)) + " 255 0 0\n" for q in CUBE_QUADS)),
        "3mf": ("a.3mf", lambda: _3mf({1: (CUBE_V, CUBE_F)}, [(1, None)])),
        "stl.gz": ("a.stl.gz", lambda: gzip.compress(_stl_binary(CUBE_V, CUBE_F))),
    }[kind]
    model = load_model(write(name, data()))
    assert model.is_mesh
    assert len(model.vertices) == 8, model.notes  # welded back to the 8 corners
    assert len(model.faces) == 12
    assert _triangle_soup(model.vertices, model.faces) == _triangle_soup(CUBE_V, CUBE_F)
    if kind.startswith("stl"):
        assert "welded 28 duplicate vertices" in model.notes
    if kind == "stl-two-solids":
        assert "2 solids merged into one mesh" in model.notes


def test_binary_stl_whose_header_says_solid_is_read_as_binary(write):
    model = load_model(write("s.stl", _stl_binary(CUBE_V, CUBE_F, header=b"solid facet endsolid")))
    assert model.format == "stl-binary"


def test_obj_negative_indices_and_line_continuations(write):
    text = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n"
            "v 0 0 1\nf 1 2 \\\n 4\n"  # continuation: one face 1 2 4
            "f -4 -1 -2\n")  # relative to the 4 vertices so far: 1 4 3
    model = load_model(write("n.obj", text))
    assert model.faces.tolist() == [[0, 1, 2], [0, 1, 3], [0, 3, 2]]


def test_obj_out_of_range_faces_are_dropped_with_a_note(write):
    model = load_model(write("o.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\nf 0 1 2\n"))
    assert model.faces.tolist() == [[0, 1, 2]]
    assert "dropped 2 triangles with vertex indices out of range" in model.notes


def test_ascii_ply_blank_lines_crlf_and_trailing_elements(write):
    text = _ply(CUBE_V, CUBE_F).decode()
    head, body = text.split("end_header\n")
    head = head.replace("property list uchar int vertex_indices\n",
                        "property list uchar int vertex_indices\nelement edge 2\nproperty int vertex1\nproperty int vertex2\n")
    rows = body.splitlines()
    rows.insert(3, "")  # a blank line among the vertices
    data = (head + "end_header\n" + "\n".join(rows) + "\n0 1\n1 2\n").replace("\n", "\r\n")
    model = load_model(write("e.ply", data))
    assert _triangle_soup(model.vertices, model.faces) == _triangle_soup(CUBE_V, CUBE_F)


def test_points_only_keeps_the_distinct_corners(write):
    model = load_model(write("box.stl", _stl_binary(CUBE_V, CUBE_F)), points_only=True)
    assert model.faces is None and sorted(map(tuple, model.vertices)) == sorted(map(tuple, CUBE_V))


def test_points_only_inflates_a_gzipped_ascii_ply_to_its_vertex_rows_only(write):
    """The faces are not read in points-only mode: a .ply.gz cut inside its faces still gives
    every vertex (a blank line among them too), while the mesh load says the gzip is truncated."""
    rng = np.random.default_rng(2)
    pts = np.round(rng.uniform(-50, 50, (3000, 3)), 4)
    faces = rng.integers(0, len(pts), (30000, 3))
    text = _ply(pts, faces).decode()
    head, body = text.split("end_header\n")
    rows = body.splitlines()
    rows.insert(10, "")
    gz = gzip.compress((head + "end_header\n" + "\n".join(rows) + "\n").encode())
    path = write("cut.ply.gz", gz[:len(gz) // 2])  # the vertex rows are the first ~15 %
    with pytest.raises(ModelError, match="truncated gzip"):
        load_model(path)
    model = load_model(path, points_only=True)
    np.testing.assert_array_equal(model.vertices, pts.astype(np.float64))
    whole = load_model(write("whole.ply.gz", gz), points_only=True)
    np.testing.assert_array_equal(whole.vertices, model.vertices)


def test_ply_without_faces_is_a_point_cloud(write):
    pts = np.random.default_rng(1).uniform(0, 5, (50, 3))
    model = load_model(write("p.ply", _ply(pts, [], "binary_big_endian")))
    assert model.faces is None and not model.is_mesh
    np.testing.assert_allclose(model.vertices, pts.astype(np.float32), rtol=0, atol=0)


@pytest.mark.parametrize("name,text", [
    ("p.xyz", "0 0 0\n1 2 3\n4.5 5 6\n"),
    ("p.csv", "x,y,z,intensity\n0,0,0,9\n1,2,3,9\n4.5,5,6,9\n"),
    ("p.pts", "3\n0 0 0 10 1 2 3\n1 2 3 10 1 2 3\n4.5 5 6 10 1 2 3\n"),
    ("p.txt", "# scan\n0\t0\t0\n1\t2\t3 7 7\n4.5\t5\t6\n"),
])
def test_point_files(name, text, write):
    model = load_model(write(name, text))
    assert model.faces is None
    assert model.vertices.tolist() == [[0, 0, 0], [1, 2, 3], [4.5, 5, 6]]


def test_3mf_build_items_transforms_components_and_units(write):
    tri = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    data = _3mf({1: tri, 2: tri}, [(1, "1 0 0 0 1 0 0 0 1 10 0 0"), (2, "2 0 0 0 2 0 0 0 2 0 0 5")], unit="centimeter")
    model = load_model(write("t.3mf", data))
    assert model.units == "cm"
    expected = np.array([[10, 0, 0], [11, 0, 0], [10, 1, 0], [0, 0, 5], [2, 0, 5], [0, 2, 5]]) * 10.0
    assert _triangle_soup(model.vertices, model.faces) == _triangle_soup(expected, [[0, 1, 2], [3, 4, 5]])
    # components nest: object 3 places object 1 twice
    nested = ('<object id="3"><components><component objectid="1" transform="1 0 0 0 1 0 0 0 1 0 0 7"/>'
              '<component objectid="1"/></components></object>')
    comp_model = load_model(write("c.3mf", _3mf({1: tri}, [(3, None)], extra_resources=nested)))
    assert sorted(comp_model.vertices[:, 2].tolist()) == [0, 0, 0, 7, 7, 7]
    # a component naming a missing object is an error, not a silent gap
    broken = nested.replace('objectid="1"/>', 'objectid="4"/>')
    with pytest.raises(ModelError, match="object 4"):
        load_model(write("d.3mf", _3mf({1: tri}, [(3, None)], extra_resources=broken)))


def test_3mf_unusual_attribute_order_takes_the_streaming_path(write):
    """z y x order and single quotes: the regex fast path steps aside, the stream reads it."""
    model = ("<?xml version='1.0' encoding='UTF-8'?><model unit='inch' "
             "xmlns='http://schemas.microsoft.com/3dmanufacturing/core/2015/02'><resources>"
             "<object id='1'><mesh><vertices><vertex z='0' y='0' x='0'/><vertex z='0' y='0' x='3'/>"
             "<vertex z='4' y='0' x='0'/></vertices><triangles><triangle v3='2' v2='1' v1='0'/>"
             "</triangles></mesh></object></resources><build><item objectid='1'/></build></model>")
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("3D/3dmodel.model", model)
    loaded = load_model(write("odd.3mf", out.getvalue()))
    assert loaded.units == "inch"
    np.testing.assert_allclose(loaded.vertices / 25.4, [[0, 0, 0], [3, 0, 0], [0, 0, 4]])
    assert loaded.faces.tolist() == [[0, 1, 2]]


def test_units_up_and_scale(write):
    path = write("box.stl", _stl_binary(CUBE_V, CUBE_F))
    inch = load_model(path, units="inch")
    np.testing.assert_allclose(np.ptp(inch.vertices, axis=0), [254, 508, 762])
    y_up = load_model(path, up="y")  # the 20 mm y extent becomes the height
    np.testing.assert_allclose(np.ptp(y_up.vertices, axis=0), [10, 30, 20])
    x_up = load_model(path, up="x")
    np.testing.assert_allclose(np.ptp(x_up.vertices, axis=0), [30, 20, 10])
    scaled = load_model(path, up="y", scale_to_height_mm=100)
    np.testing.assert_allclose(np.ptp(scaled.vertices, axis=0), [50, 150, 100])
    # a proper rotation keeps the winding: the signed volume stays positive
    for m in (y_up, x_up):
        tri = m.vertices[m.faces]
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        assert volume == pytest.approx(6000)


def test_weld_matches_numpy_unique_and_keeps_geometry():
    rng = np.random.default_rng(7)
    vertices = rng.integers(0, 6, (3000, 3)).astype(np.float64)
    vertices[::7] *= -0.0 + 1  # exercise -0.0 / 0.0
    faces = rng.integers(0, 3000, (5000, 3))
    welded, new_faces, merged = weld_vertices(vertices, faces)
    assert len(welded) == len(np.unique(vertices, axis=0)) == 3000 - merged
    np.testing.assert_array_equal(welded[new_faces], vertices[faces])


# ---------------------------------------------------------------------------- bad files


def _assert_one_line(exc_info, path, *words):
    message = str(exc_info.value)
    assert message.startswith(str(path) + ": ") and "\n" not in message
    for word in words:
        assert word in message, message


@pytest.mark.parametrize("name,data,words", [
    ("empty.stl", b"", ["empty"]),
    ("short.stl", b"\x01\x02\x03", ["not an STL"]),
    ("trunc.stl", _stl_binary(CUBE_V, CUBE_F)[:-60], ["truncated", "12 facets"]),
    ("liar.stl", _stl_binary(CUBE_V, CUBE_F)[:80] + struct.pack("<I", 2) + _stl_binary(CUBE_V, CUBE_F)[84:], ["says 2 facets"]),
    ("nan.stl", _stl_ascii(CUBE_V, CUBE_F).replace(b"1.000000e+01", b"nan", 1), ["NaN"]),
    ("inf.ply", _ply(CUBE_V, CUBE_F).replace(b"10.0 0.0 0.0", b"inf 0.0 0.0", 1), ["NaN or infinite"]),
    ("half.stl", _stl_ascii(CUBE_V, CUBE_F)[:-200], ["truncated"]),
    ("trunc.ply", _ply(CUBE_V, CUBE_F, "binary_little_endian")[:-20], ["truncated"]),
    ("few.ply", _ply(CUBE_V, CUBE_F).replace(b"element face 12", b"element face 40"), ["truncated", "40 face"]),
    ("many.ply", _ply(CUBE_V, CUBE_F).replace(b"element face 12", b"element face 5"), ["fewer rows"]),
    ("liar-v.ply", _ply(CUBE_V, CUBE_F).replace(b"element vertex 8", b"element vertex 6"), ["PLY"]),
    ("huge.ply", _ply(CUBE_V, CUBE_F, "binary_little_endian").replace(b"vertex 8", b"vertex 900000000"), ["truncated"]),
    ("noend.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n", ["end_header"]),
    ("noise.ply", b"ply\n" + bytes(range(256)) * 8, ["PLY"]),
    ("noise.obj", bytes(np.random.default_rng(3).integers(0, 256, 4000, dtype=np.uint8)), ["binary"]),
    ("noise.stl", bytes(np.random.default_rng(4).integers(0, 256, 4000, dtype=np.uint8)), ["STL"]),
    ("verts.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", ["no faces"]),
    ("zero.stl", b"\0" * 80 + struct.pack("<I", 0), ["0 facets"]),
    ("nofacet.stl", b"solid x\nendsolid x\n", ["without a single facet"]),
    ("zero.off", b"OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", ["no faces"]),
    ("short.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n", ["truncated"]),
    ("bad.obj", b"v 0 0 zero\nf 1 1 1\n", ["not a number"]),
    ("notzip.3mf", b"<?xml version='1.0'?><model/>", ["not a zip"]),
    ("brokenzip.3mf", b"PK\x03\x04" + b"\0" * 100, ["zip"]),
    ("nobuild.3mf", _3mf({1: (CUBE_V, CUBE_F)}, []), ["no build items"]),
    ("ghost.3mf", _3mf({1: (CUBE_V, CUBE_F)}, [(9, None)]), ["object 9"]),
    ("notgz.stl.gz", _stl_binary(CUBE_V, CUBE_F), ["gzip"]),
    ("cut.stl.gz", gzip.compress(_stl_binary(CUBE_V, CUBE_F))[:-30], ["gzip"]),
    ("what.xyz", b"1 2\n3 4\n", ["no line holds three numbers"]),
    ("gap.xyz", b"1 2 3\n3 4\n5 6 7\n", ["fewer than 3"]),
    ("blank-then-gap.xyz", b"1 2 3\n\n3 4\n5 6 7\n", ["point line 3 has fewer than 3"]),  # its line in the file
    ("short.obj", b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", ["OBJ vertex line 2 has fewer than 3"]),
    ("blankv.obj", b"v 0 0 0\nv \nv 0 1 0\nf 1 2 3\n", ["OBJ vertex line 2 has fewer than 3"]),  # not skipped
    ("shortrow.off", b"OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", ["OFF vertex row 2 has fewer than 3"]),
    ("model.step", b"ISO-10303-21;", ["unknown model format"]),
    ("noise.bin", bytes(np.random.default_rng(5).integers(0, 256, 999, dtype=np.uint8)), ["unknown model format"]),
])
def test_bad_files_raise_one_line_model_errors(name, data, words, write):
    path = write(name, data)
    with pytest.raises(ModelError) as exc_info:
        load_model(path)
    _assert_one_line(exc_info, path, *words)


def test_missing_file(tmp_path):
    with pytest.raises(ModelError) as exc_info:
        load_model(tmp_path / "nope.stl")
    _assert_one_line(exc_info, tmp_path / "nope.stl", "no such file")


def test_memory_limit_applies_to_the_file_and_to_what_it_inflates_to(write):
    big = _stl_binary(CUBE_V, CUBE_F) + b""
    path = write("big.stl", big)
    with pytest.raises(ModelError, match="over the 0 MiB model size limit"):
        load_model(path, max_bytes=200)
    bomb = write("bomb.ply.gz", gzip.compress(b"ply\nformat ascii 1.0\n" + b" " * 30_000_000))
    with pytest.raises(ModelError, match="decompresses to more than"):
        load_model(bomb, max_bytes=5_000_000)


def test_3mf_zip_bomb_is_refused_before_inflating(write):
    bomb = _3mf({1: (CUBE_V, CUBE_F)}, [(1, None)], extra_members=[("3D/padding.bin", b"\0" * 40_000_000)])
    assert len(bomb) < 200_000  # 40 MB of zeros packs ~1000x
    path = write("bomb.3mf", bomb)
    with pytest.raises(ModelError, match="zip bomb"):
        load_model(path)
    with pytest.raises(ModelError, match="over the 10 MiB model size limit"):
        load_model(path, max_bytes=10 * 2**20)


def test_3mf_with_a_dtd_is_refused(write):
    data = _3mf({1: (CUBE_V, CUBE_F)}, [(1, None)])
    src = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("_rels/.rels", src.read("_rels/.rels"))
        z.writestr("3D/3dmodel.model", src.read("3D/3dmodel.model").replace(
            b"?>", b'?><!DOCTYPE m [<!ENTITY a "aaaa">]>', 1))
    with pytest.raises(ModelError, match="DTD"):
        load_model(write("dtd.3mf", out.getvalue()))


# ---------------------------------------------------------------------------- the real corpus


@pytest.mark.corpus
def test_corpus_rejects_raise_and_everything_else_loads_with_manifest_counts(corpus_dir, corpus_manifest):
    checked = 0
    for row in corpus_manifest:
        path = corpus_dir / row["file"]
        if row["suggested_verdict"] == "reject" and row["category"] != "point-cloud":
            with pytest.raises(ModelError) as exc_info:
                load_model(path)
            _assert_one_line(exc_info, path)
            checked += 1
            continue
        model = load_model(path)
        checked += 1
        kind = row["format"].split("!")[0]  # "stl-binary!header-starts-with-solid" -> "stl-binary"
        if kind.startswith(("stl-", "ply-")):
            assert model.format == kind.replace("ply-binary_little_endian", "ply-binary"), row["file"]
        if row["category"] == "point-cloud":
            # Deliberate: the manifest judges meshes ("no triangles"); a PLY of vertices only
            # is a point cloud, which the analysis reads as the paper read the raw dragon.
            assert model.faces is None and len(model.vertices) == int(row["n_vertices"])
            continue
        expected_vertices = int(row["n_vertices_merged"] or row["n_vertices"])
        assert len(model.vertices) == expected_vertices, (row["file"], model.notes)
        if row["file"] == "assimp-invalid__malformed.obj":
            # Deliberate: 3 of its 12 fan triangles index vertex 0 or 12 of 8; they are dropped,
            # not wrapped round to some other vertex.
            assert len(model.faces) == 9 and any("out of range" in n for n in model.notes)
        else:
            assert len(model.faces) == int(row["n_faces"]), row["file"]
    assert checked == len(corpus_manifest) == 49


@pytest.mark.corpus
def test_corpus_3mf_units_and_multi_item_placement(corpus_dir):
    gears = load_model(corpus_dir / "3mfc__cube_gears.3mf")
    assert "17 build items in one mesh" in gears.notes
    cube = load_model(corpus_dir / "trimesh__P_XPM_0331_01.3mf")
    assert cube.units == "mm"
    # the single build item is translated by (33.8, 30.25, 50.1)
    assert cube.vertices.min(axis=0)[0] > 0


@pytest.mark.dragon
def test_dragon_fast_path(dragon_path):
    model = load_model(dragon_path, up="y", scale_to_height_mm=100)
    assert model.format == "ply-ascii"
    assert model.faces.shape == (871414, 3)
    assert len(model.vertices) == 437645 - 2100 and "welded 2100 duplicate vertices" in model.notes
    assert np.ptp(model.vertices[:, 2]) == pytest.approx(100)
    raw = load_model(dragon_path, points_only=True)
    assert raw.faces is None and len(raw.vertices) == 437645
    # the first vertex rows of the file, parsed by hand
    with gzip.open(dragon_path, "rt") as fh:
        lines = [next(fh) for _ in range(13)]
    assert lines[9].strip() == "end_header"
    np.testing.assert_allclose(raw.vertices[:3], [[float(t) for t in line.split()] for line in lines[10:13]])
    # y up: the file's y becomes z
    y_up = load_model(dragon_path, up="y", points_only=True)
    np.testing.assert_allclose(y_up.vertices[:, 2], raw.vertices[:, 1])


# ---------------------------------------------------------------------------- property: random polygon meshes

@st.composite
def _polygon_meshes(draw):
    n_vertices = draw(st.integers(3, 40))
    coords = draw(st.lists(st.integers(-1000, 1000), min_size=3 * n_vertices, max_size=3 * n_vertices))
    vertices = np.array(coords, dtype=np.float64).reshape(-1, 3) / 8  # exact in float32 and in text
    polygons = draw(st.lists(st.lists(st.integers(0, n_vertices - 1), min_size=3, max_size=6), min_size=1, max_size=30))
    return vertices, polygons


def _reference_triangles(vertices, polygons):
    """Fan triangles written out by hand (v0, vk, vk+1), in coordinates."""
    tris = [[vertices[p[0]], vertices[p[k]], vertices[p[k + 1]]] for p in polygons for k in range(1, len(p) - 1)]
    return sorted(tuple(map(tuple, np.round(t, 5))) for t in np.array(tris))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mesh=_polygon_meshes(), kind=st.sampled_from(["ply-ascii", "ply-le", "ply-be", "obj", "off"]))
def test_random_polygon_meshes_round_trip(tmp_path, mesh, kind):
    vertices, polygons = mesh
    if kind.startswith("ply"):
        fmt = {"ply-ascii": "ascii", "ply-le": "binary_little_endian", "ply-be": "binary_big_endian"}[kind]
        data, name = _ply(vertices, None, fmt, polygons=polygons), "m.ply"
    elif kind == "obj":
        data = ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
                + "".join("f " + " ".join(str(i + 1) for i in p) + "\n" for p in polygons)).encode()
        name = "m.obj"
    else:
        data = (f"OFF\n{len(vertices)} {len(polygons)} 0\n" + "".join(f"{x} {y} {z}\n" for x, y, z in vertices)
                + "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in polygons)).encode()
        name = "m.off"
    path = tmp_path / name
    path.write_bytes(data)
    model = load_model(path)
    assert _triangle_soup(model.vertices, model.faces) == _reference_triangles(vertices, polygons)
    # welded: no two vertices share a position, and every vertex is used
    assert len(np.unique(model.vertices, axis=0)) == len(model.vertices)
    assert set(np.unique(model.faces)) == set(range(len(model.vertices)))
