"""The PNG summary: a valid PNG (decoded here with zlib), the verdict's colour, the graph and the slice."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from gatekeeper.report.font import GLYPH_H, glyph, text_mask
from gatekeeper.report.png import HEIGHT, WIDTH, encode_png, render_png, write_png
from test_report_html import cloud_outcome, mesh_outcome, washer_mesh


def decode_png(data: bytes) -> np.ndarray:
    """8-bit RGB PNG -> (h, w, 3), checking the signature, every CRC and filter type 0 rows."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert zlib.crc32(kind + body) & 0xFFFFFFFF == crc, kind
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    assert kind == b"IEND"
    w, h, depth, colour, _, _, interlace = header
    assert (depth, colour, interlace) == (8, 2, 0)
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + 3 * w)
    assert (raw[:, 0] == 0).all()
    return raw[:, 1:].reshape(h, w, 3)


def count(img, rgb) -> int:
    return int(np.all(img == np.array(rgb, dtype=np.uint8), axis=-1).sum())


@pytest.fixture(scope="module")
def washer():
    return mesh_outcome(washer_mesh(), name="washer.stl")


def test_encode_round_trip():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (13, 29, 3), dtype=np.uint8)
    assert (decode_png(encode_png(img)) == img).all()


def test_summary_of_a_washer(washer, tmp_path):
    path = tmp_path / "washer.png"
    write_png(washer, path)
    img = decode_png(path.read_bytes())
    assert img.shape == (HEIGHT, WIDTH, 3)
    banner = (30, 132, 73) if washer.report.verdict.decision == "release" else (192, 57, 43)
    assert count(img[:44], banner) > 0.8 * 44 * WIDTH
    graph, slice_ = img[92:, :WIDTH // 2], img[92:, WIDTH // 2:]
    assert count(graph, (224, 32, 32)) > 0  # red hole dots: every washer layer has its bore
    assert count(slice_, (46, 111, 167)) > 500  # the ring, component 0's colour


def test_no_hole_no_red_dot():
    import trimesh

    outcome = mesh_outcome(trimesh.creation.box(extents=(10, 10, 4)))
    assert outcome.report.solid.holes == 0
    img = render_png(outcome)
    solid_holes = outcome.report.solid.holes
    red = count(img[92:, :WIDTH // 2], (224, 32, 32))
    assert (red > 0) == (solid_holes > 0)


def test_leaky_box_shows_leaks():
    from gatekeeper.samples import leaky_box

    outcome = mesh_outcome(leaky_box(), name="leaky.stl")
    assert outcome.report.empty.leaks and outcome.report.verdict.decision == "hold"
    img = render_png(outcome)
    assert count(img[:44], (192, 57, 43)) > 0.8 * 44 * WIDTH  # held: red banner
    right = img[92:, WIDTH // 2:]
    assert count(right, (255, 212, 0)) > 0  # a leak ring on the worst slice
    assert count(right, (255, 42, 42)) > 0  # and the leak cells themselves


def test_island_block_rings_the_island():
    from gatekeeper.samples import island_block

    outcome = mesh_outcome(island_block(), name="island.stl")
    assert outcome.report.solid.islands == 1
    img = render_png(outcome)
    assert count(img[92:, :WIDTH // 2], (243, 156, 18)) > 0  # the orange island ring in the graph
    assert count(img[92:, WIDTH // 2:], (243, 156, 18)) > 0  # and on the island's slice


def test_font_covers_the_caption_characters():
    assert text_mask("HOLD 12.5 mm", 2).shape == (2 * GLYPH_H, 2 * 6 * 12)
    for ch in "ABCXYZ0123456789.:-()/<>":
        assert glyph(ch).any(), ch
    assert (glyph("a") == glyph("A")).all()
    assert glyph("\u2603").any()  # unknown characters still draw (a box)


def test_discs_drawn_in_chunks_are_the_discs_drawn_at_once(monkeypatch):
    from gatekeeper.report import png

    rng = np.random.default_rng(7)
    n = 500  # overlapping discs and rings of a few radii, some off the image: later ones cover earlier
    cx, cy, r = rng.uniform(-5, 105, n), rng.uniform(-5, 85, n), rng.choice([1.5, 2.5, 4.0], n)
    colors = rng.integers(0, 255, (n, 3))
    drawn = {}
    for chunk in (n, 7):
        monkeypatch.setattr(png, "_DISC_CHUNK", chunk)
        img = np.zeros((80, 100, 3), dtype=np.uint8)
        png._discs(img, cx, cy, r, colors)
        png._discs(img, cx[::3], cy[::3], r[::3] + 1, (9, 9, 9), ring=1.0)
        drawn[chunk] = img
    assert drawn[7].any() and np.array_equal(drawn[7], drawn[n])


def test_graph_columns_read_from_the_tables_are_those_of_the_networkx_graphs():
    from gatekeeper.report.layout import graph_columns, table_columns
    from gatekeeper.samples import island_block, leaky_box

    # holes with their sizes (persistence), a leaky shell, islands of a point cloud
    for outcome in (mesh_outcome(washer_mesh(), persistence=True), mesh_outcome(leaky_box()),
                    cloud_outcome(island_block(), count=8000)):
        topology = outcome.topology
        span = topology.grid.nx * topology.grid.xy_mm
        for table, graph in ((topology.filled_table, topology.filled_graph), (topology.solid_table, topology.solid_graph)):
            assert len(table_columns(table, span_mm=span)["layer"]) == graph.number_of_nodes() > 0
            assert table_columns(table, span_mm=span) == graph_columns(graph, kind="filled", span_mm=span)
