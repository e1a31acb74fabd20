"""A PNG summary of one analysis (the filled Mapper graph and the worst slice), for notifications.

Rasterised with numpy and written with zlib: no imaging library. The picture has a banner in
the verdict's colour with the decision and the model name, the first reason, the filled-space
Mapper graph of the printed solid laid out by layer (z up; node size by cells, a red dot per
hole, islands ringed orange) and the slice that explains the verdict best (the first leak,
else the first island, else the layer with most holes), leaks circled.
"""

from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import numpy as np

from gatekeeper.report.font import GLYPH_H, text_mask
from gatekeeper.report.json import write_atomic
from gatekeeper.report.layout import filled_columns
from gatekeeper.report.slices import AIR_INTERIOR, AIR_LEAKING, AIR_VOID, HOLE_BIT, LEAK_BIT, cell_classes, \
    reduce_blocks, worst_layer

__all__ = ["write_png", "render_png", "encode_png", "WIDTH", "HEIGHT"]

WIDTH, HEIGHT = 960, 540

_HOLD, _RELEASE = (192, 57, 43), (30, 132, 73)
_PALETTE = np.array([(46, 111, 167), (39, 174, 96), (211, 84, 0), (142, 68, 173), (22, 160, 133), (192, 57, 43),
                     (127, 140, 141), (241, 196, 15), (44, 62, 80), (230, 126, 34)], dtype=np.uint8)
_AIR = {0: (255, 255, 255), AIR_INTERIOR: (232, 200, 114), AIR_VOID: (142, 68, 173), AIR_LEAKING: (255, 176, 176)}
_HOLE_RGB, _LEAK_RGB, _EDGE_RGB = (255, 205, 205), (255, 42, 42), (184, 194, 204)


def encode_png(rgb: np.ndarray) -> bytes:
    """An (h, w, 3) uint8 image as PNG bytes (8-bit RGB, no filter, zlib level 6). O(h * w)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w, _ = rgb.shape
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # each row: filter byte 0, then RGB
    raw[:, 1:] = rgb.reshape(h, 3 * w)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
            + chunk(b"IEND", b""))


# ------------------------------------------------------------------------------ drawing


def _text(img: np.ndarray, x: int, y: int, text: str, color, scale: int = 1, max_width: int | None = None) -> None:
    """Draw one line of text with its top-left corner at (x, y); clipped to max_width pixels."""
    if max_width is not None:
        fit = max(0, max_width // (6 * scale))
        if len(text) > fit:
            text = text[:max(0, fit - 1)] + "~"
    mask = text_mask(text, scale)
    h, w = mask.shape
    h, w = min(h, img.shape[0] - y), min(w, img.shape[1] - x)
    if h > 0 and w > 0:
        img[y:y + h, x:x + w][mask[:h, :w]] = color


_DISC_CHUNK = 16_384  # discs drawn per broadcast


def _discs(img: np.ndarray, cx, cy, r, colors, ring: float | None = None) -> None:
    """Fill discs (or rings of width `ring`) centred at (cx[k], cy[k]) pixels, all at once.

    Parameters
    ----------
    cx, cy, r : array_like, shape (n,)
        Centres and radii, pixels.
    colors : array_like, shape (n, 3) or (3,)
        uint8 colour of each disc (later discs cover earlier ones).

    Notes
    -----
    Discs are grouped by their integer bounding radius; each group is a broadcast over its
    (n_g, (2R + 2)^2) pixel offsets, _DISC_CHUNK discs at a time. O(sum of r^2), no Python loop
    per disc.
    """
    cx, cy, r = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (cx, cy, r))
    colors = np.broadcast_to(np.asarray(colors, dtype=np.uint8), (len(cx), 3))
    bound = np.ceil(r).astype(np.int64) + 1  # (n,)
    for R in np.unique(bound):
        group = np.flatnonzero(bound == R)
        oy, ox = np.mgrid[-R:R + 1, -R:R + 1]
        # A chunk of discs at a time, in order: 538,157 nodes (a resin point cloud) as one
        # broadcast were 1.5 GB of temporaries.
        for start in range(0, len(group), _DISC_CHUNK):
            _fill(img, group[start:start + _DISC_CHUNK], cx, cy, r, colors, ring, ox, oy)


def _fill(img: np.ndarray, members: np.ndarray, cx, cy, r, colors, ring, ox, oy) -> None:
    """The discs `members` (of one bounding radius, offsets ox, oy) drawn in one broadcast."""
    h, w = img.shape[:2]
    xx = np.floor(cx[members])[:, None].astype(np.int64) + ox.ravel()[None, :]  # (n_g, k)
    yy = np.floor(cy[members])[:, None].astype(np.int64) + oy.ravel()[None, :]
    d = np.hypot(xx + 0.5 - cx[members][:, None], yy + 0.5 - cy[members][:, None])
    rr = r[members][:, None]
    mask = d <= rr if ring is None else (d <= rr) & (d > rr - ring)
    mask &= (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
    which = np.broadcast_to(np.arange(len(members))[:, None], mask.shape)[mask]
    img[yy[mask], xx[mask]] = colors[members][which]


def _disc(img: np.ndarray, cx: float, cy: float, r: float, color, ring: float | None = None) -> None:
    """One disc (or ring); see `_discs`."""
    _discs(img, [cx], [cy], [r], color, ring=ring)


def _lines(img: np.ndarray, a: np.ndarray, b: np.ndarray, color) -> None:
    """Draw 1-px segments a[k] -> b[k] (arrays (m, 2) of x, y pixels), all at once. O(total length)."""
    if not len(a):
        return
    steps = np.ceil(np.abs(b - a).max(axis=1)).astype(np.int64) + 1  # (m,) samples per segment
    seg = np.repeat(np.arange(len(a)), steps)
    first = np.cumsum(steps) - steps
    t = (np.arange(steps.sum()) - first[seg]) / np.maximum(steps[seg] - 1, 1)  # 0..1 along each
    pts = a[seg] + (b[seg] - a[seg]) * t[:, None]
    x, y = np.rint(pts[:, 0]).astype(np.int64), np.rint(pts[:, 1]).astype(np.int64)
    ok = (x >= 0) & (x < img.shape[1]) & (y >= 0) & (y < img.shape[0])
    img[y[ok], x[ok]] = color


def _draw_graph(img: np.ndarray, box: tuple[int, int, int, int], columns: dict, grid) -> None:
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = (251, 252, 253)
    n = len(columns["layer"])
    n_layers = grid.n_layers
    if not n:
        return
    xs, layers = np.asarray(columns["x"], float), np.asarray(columns["layer"], float)
    cells = np.asarray(columns["cells"], float)
    # x in mm over the whole grid (a side view), widened only where spread nodes overflow it
    lo, hi = min(xs.min(), grid.x0), max(xs.max(), grid.x0 + grid.nx * grid.xy_mm)
    pad = 12
    rmax = max(3.0, min(12.0, (y1 - y0 - 2 * pad) / max(n_layers, 1) * 0.6))  # neighbours barely touch
    px = x0 + pad + rmax + (xs - lo) / (hi - lo) * (x1 - x0 - 2 * pad - 2 * rmax)
    py = y1 - pad - (layers + 0.5) / max(n_layers, 1) * (y1 - y0 - 2 * pad)
    radius = 1.5 + (rmax - 1.5) * np.sqrt(cells / max(cells.max(), 1))
    pos = np.column_stack((px, py))
    edges = np.asarray(columns["edges"], dtype=np.int64).reshape(-1, 2)
    _lines(img, pos[edges[:, 0]], pos[edges[:, 1]], _EDGE_RGB)
    index = np.asarray(columns["index"], dtype=np.int64)
    _discs(img, px, py, radius, _PALETTE[index % len(_PALETTE)])
    island = np.flatnonzero(np.asarray(columns["island"], dtype=bool))
    _discs(img, px[island], py[island], radius[island] + 2, (243, 156, 18), ring=2)
    # one red dot per hole (at most 12 drawn), on a ring around the node; a single hole in its centre
    dots = np.minimum(np.asarray(columns["holes"], dtype=np.int64), 12)  # (n,)
    owner = np.repeat(np.arange(n), dots)
    nth = np.arange(len(owner)) - np.repeat(np.cumsum(dots) - dots, dots)
    angle = -math.pi / 2 + 2 * math.pi * nth / np.maximum(dots[owner], 1)
    ring_r = np.where(dots[owner] == 1, 0.0, radius[owner])
    _discs(img, px[owner] + ring_r * np.cos(angle), py[owner] + ring_r * np.sin(angle),
           np.clip(radius[owner] * 0.5, 2.0, 3.5), (224, 32, 32))


def _slice_rgb(view, factor: int) -> np.ndarray:
    """(h, w, 3) colours of a layer view (printed-solid labels), y up (row 0 is the top).

    Labels and cell classes are block-reduced by their maximum before colouring, so a
    one-cell wall or a single leak cell stays visible in a picture smaller than the grid.
    """
    labels = reduce_blocks(np.asarray(view.solid_labels), factor)
    classes = reduce_blocks(cell_classes(view), factor)
    rgb = np.empty(labels.shape + (3,), dtype=np.uint8)
    for code, colour in _AIR.items():
        rgb[(classes & 3) == code] = colour
    rgb[(classes & HOLE_BIT) > 0] = _HOLE_RGB
    filled = labels > 0
    rgb[filled] = _PALETTE[(labels[filled] - 1) % len(_PALETTE)]
    rgb[(classes & LEAK_BIT) > 0] = _LEAK_RGB
    return rgb[::-1]


def _draw_slice(img: np.ndarray, box: tuple[int, int, int, int], view, report) -> None:
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = (251, 252, 253)
    ny, nx = np.asarray(view.solid_labels).shape
    factor = max(1, math.ceil(max(ny / (y1 - y0), nx / (x1 - x0))))
    rgb = _slice_rgb(view, factor)
    h, w, _ = rgb.shape
    scale = min((x1 - x0) / w, (y1 - y0) / h)
    out_w, out_h = max(1, int(w * scale)), max(1, int(h * scale))
    rows = np.minimum((np.arange(out_h) / scale).astype(np.int64), h - 1)
    cols = np.minimum((np.arange(out_w) / scale).astype(np.int64), w - 1)
    ox, oy = x0 + (x1 - x0 - out_w) // 2, y0 + (y1 - y0 - out_h) // 2
    img[oy:oy + out_h, ox:ox + out_w] = rgb[rows][:, cols]
    graph = report.solid or report.filled
    for island in graph.island_nodes:  # where a part starts in mid-air: an orange ring
        if island.layer == view.index:
            cell = view.xy_mm * factor
            cx = ox + (island.x_mm - view.x0) / cell * scale
            cy = oy + out_h - (island.y_mm - view.y0) / cell * scale
            _disc(img, cx, cy, 14, (29, 35, 42), ring=5)
            _disc(img, cx, cy, 13, (243, 156, 18), ring=3)
    for leak in report.empty.leaks:
        if leak.layer == view.index:
            cell = view.xy_mm * factor  # mm per reduced cell
            cx = ox + (leak.x_mm - view.x0) / cell * scale
            cy = oy + out_h - (leak.y_mm - view.y0) / cell * scale
            _disc(img, cx, cy, 10, (29, 35, 42), ring=4)  # dark ring, yellow inside: visible on red
            _disc(img, cx, cy, 9, (255, 212, 0), ring=2)


def render_png(outcome) -> np.ndarray:
    """The summary picture, shape (HEIGHT, WIDTH, 3) uint8."""
    report = outcome.report
    verdict = report.verdict
    img = np.full((HEIGHT, WIDTH, 3), 245, dtype=np.uint8)
    banner = _HOLD if verdict.decision == "hold" else _RELEASE
    img[:44] = banner
    decision = verdict.decision.upper() + (" (ADVISORY)" if verdict.would_hold else "")  # held in enforce mode
    _text(img, 12, 8, f"{decision}  {Path(report.model.path).name}", (255, 255, 255), scale=4,
          max_width=WIDTH - 24)
    reason = verdict.reasons[0] if verdict.reasons else (verdict.warnings[0] if verdict.warnings else
                                                         "every check passed")
    _text(img, 12, 52, reason, (29, 35, 42), scale=2, max_width=WIDTH - 24)
    topology = outcome.topology
    if topology is None:
        _text(img, 12, 90, "no layer topology: judged before any layer was made", (91, 101, 112), scale=2)
        return img
    grid = topology.grid
    top = 92
    half = WIDTH // 2
    _text(img, 12, top - 14, f"FILLED SPACE: {report.layers} layers, z up", (91, 101, 112), scale=1)
    columns = filled_columns(topology, "solid" if report.solid is not None else "filled", span_mm=grid.nx * grid.xy_mm)
    _draw_graph(img, (10, top, half - 10, HEIGHT - 10), columns, grid)
    layer = worst_layer(report, grid.n_layers)
    view = topology.layer_view(layer)
    _text(img, half + 10, top - 14, f"LAYER {layer}  z {view.z_mm:.2f} mm", (91, 101, 112), scale=1)
    _draw_slice(img, (half + 10, top, WIDTH - 10, HEIGHT - 10), view, report)
    img[top - 2:HEIGHT - 8, half - 1:half + 1] = (214, 219, 224)
    _text(img, 16, HEIGHT - 22, "RED DOT: HOLE   ORANGE RING: ISLAND", (91, 101, 112))
    _text(img, half + 16, HEIGHT - 22, "PINK: HOLE   RED + YELLOW RING: LEAK   ORANGE RING: ISLAND", (91, 101, 112))
    return img


def write_png(outcome, path) -> None:
    """Write the PNG summary of one analysis (atomically) to `path`."""
    write_atomic(path, encode_png(render_png(outcome)))
