"""True defects made in real slicer output: G-code edits that keep every other line as sliced.

Each edit works on the text of a PrusaSlicer or Cura job and knows its layers by their markers
(`;LAYER_CHANGE`, `;LAYER:n`), its features by `;TYPE:`, and keeps the extruder consistent:
a move whose extrusion is removed becomes a travel, and in absolute-E mode a `G92 E` restores
the E the slicer had reached, so the rest of the file extrudes as sliced.
"""

from __future__ import annotations

import re

_WORD = re.compile(r"([XYZEF])\s*(-?\d*\.?\d+)")
_PERIMETER = ("perimeter", "wall")  # PrusaSlicer's "External perimeter"/"Perimeter", Cura's WALL-OUTER/-INNER


class _Walker:
    """Reads G-code line by line: marker layer, feature, position, E mode and E."""

    def __init__(self):
        self.layer = -1
        self.feature = ""
        self.x = self.y = 0.0
        self.e = 0.0
        self.absolute_e = True

    def step(self, line: str) -> dict | None:
        """Advance over `line`; for a G0/G1 move, its start, end and E increment."""
        s = line.strip()
        if s.startswith(";LAYER_CHANGE") or s.startswith(";LAYER:"):
            self.layer += 1
        elif s.startswith(";TYPE:"):
            self.feature = s[6:].strip().lower()
        code = s.split(";", 1)[0].strip()
        head = code.split(" ", 1)[0].upper()
        if head == "M82":
            self.absolute_e = True
        elif head == "M83":
            self.absolute_e = False
        elif head == "G92":
            words = dict(_WORD.findall(code))
            if "E" in words:
                self.e = float(words["E"])
        if head not in ("G0", "G1"):
            return None
        words = dict(_WORD.findall(code))
        x0, y0 = self.x, self.y
        self.x, self.y = float(words.get("X", self.x)), float(words.get("Y", self.y))
        de = 0.0
        if "E" in words:
            e = float(words["E"])
            de = e - self.e if self.absolute_e else e
            self.e = e if self.absolute_e else self.e + e
        return {"start": (x0, y0), "end": (self.x, self.y), "de": de, "words": words}


def _move(x: float, y: float, e: float | None = None) -> str:
    return f"G1 X{x:.3f} Y{y:.3f}" + (f" E{e:.5f}" if e is not None else "")


def _clip(p0, p1, box) -> tuple[float, float] | None:
    """Parameters [t0, t1] of the part of segment p0-p1 inside box (xmin, ymin, xmax, ymax), or None."""
    t0, t1 = 0.0, 1.0
    for d, p, lo, hi in ((p1[0] - p0[0], p0[0], box[0], box[2]), (p1[1] - p0[1], p0[1], box[1], box[3])):
        if abs(d) < 1e-12:
            if not lo <= p <= hi:
                return None
            continue
        a, b = (lo - p) / d, (hi - p) / d
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return (t0, t1) if t1 - t0 > 1e-9 else None


def remove_walls(text: str, layers: range, box: tuple[float, float, float, float]) -> str:
    """Every perimeter (outer and inner) inside `box` on `layers` becomes a travel."""
    walker, out = _Walker(), []
    for line in text.splitlines():
        mv = walker.step(line)
        if not (mv and mv["de"] > 0 and walker.layer in layers and any(w in walker.feature for w in _PERIMETER)):
            out.append(line)
            continue
        cut = _clip(mv["start"], mv["end"], box)
        if cut is None:
            out.append(line)
            continue
        (x0, y0), (x1, y1), de = mv["start"], mv["end"], mv["de"]
        at = lambda t: (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t)  # noqa: E731
        e_start = walker.e - de if walker.absolute_e else 0.0
        t0, t1 = cut
        pieces = []
        if t0 > 0:
            pieces.append(_move(*at(t0), e_start + de * t0 if walker.absolute_e else de * t0))
        pieces.append(_move(*at(t1)) + " ; wall removed")
        if t1 < 1:
            if walker.absolute_e:
                pieces.append(f"G92 E{e_start + de * t1:.5f}")
            pieces.append(_move(x1, y1, walker.e if walker.absolute_e else de * (1 - t1)))
        elif walker.absolute_e:
            pieces.append(f"G92 E{walker.e:.5f}")
        out.extend(pieces)
    return "\n".join(out) + "\n"


def drop_layers(text: str, layers: range) -> str:
    """Every extruding move of `layers` becomes a travel (the layers above start in mid-air)."""
    walker, out = _Walker(), []
    for line in text.splitlines():
        mv = walker.step(line)
        if mv and mv["de"] > 0 and walker.layer in layers:
            out.append(_move(*mv["end"]) + " ; extrusion removed")
            if walker.absolute_e:
                out.append(f"G92 E{walker.e:.5f}")
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def shift_layer(text: str, layer: int, dx: float) -> str:
    """Every move of one layer moved by dx in x (the layer lands beside the part); travels to
    and from it, so that no extruding move spans the jump."""
    walker, out = _Walker(), []
    for line in text.splitlines():
        before = walker.layer
        mv = walker.step(line)
        if walker.layer != before and layer in (before, walker.layer):
            out.append(line)  # the marker, then a travel onto (or back off) the moved layer
            out.append(f"G0 X{walker.x + (dx if walker.layer == layer else 0.0):.3f} Y{walker.y:.3f}")
            continue
        if mv and walker.layer == layer and "X" in mv["words"]:
            code, _, comment = line.partition(";")
            code = re.sub(r"X\s*(-?\d*\.?\d+)", lambda m: f"X{float(m.group(1)) + dx:.3f}", code)
            line = code + (";" + comment if comment else "")
        out.append(line)
    return "\n".join(out) + "\n"


def part_extent(text: str) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the outer perimeters' extruding moves, mm."""
    walker = _Walker()
    xs, ys = [], []
    for line in text.splitlines():
        mv = walker.step(line)
        if mv and mv["de"] > 0 and walker.feature in ("external perimeter", "wall-outer"):
            xs.append(mv["end"][0])
            ys.append(mv["end"][1])
    return min(xs), min(ys), max(xs), max(ys)


def layer_top_z(text: str, n: int) -> float:
    """The z of marker layer n (0 = the first `;LAYER_CHANGE` / `;LAYER:`): where its first
    extruding move is (Cura moves to a layer's z before its marker), mm."""
    walker, z = _Walker(), None
    for line in text.splitlines():
        mv = walker.step(line)
        if mv and "Z" in mv["words"]:
            z = float(mv["words"]["Z"])
        if mv and mv["de"] > 0 and walker.layer == n:
            return z
    raise ValueError(f"no extrusion in layer {n}")


def box_with_a_hole(size: float = 20.0, wall: float = 1.6, hole: float = 2.0):
    """A closed hollow box (walls `wall` mm) with a `hole` mm square opening through its +x wall at
    mid-height whose tunnel faces are missing: a mesh with a hole in its wall (trimesh.Trimesh,
    mm, standing on z 0; open, not watertight). A wall thinner than the hole is wide: the slicer
    joins each side's cut ends across the wall rather than to each other, so it keeps the hole."""
    import manifold3d
    import numpy as np
    import trimesh

    cube = manifold3d.Manifold.cube
    tunnel = cube([wall + 2, hole, hole], True).translate([size / 2 - wall / 2, 0, 0])
    mesh = (cube([size] * 3, True) - cube([size - 2 * wall] * 3, True) - tunnel).translate([0, 0, size / 2]).to_mesh()
    t = trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))
    c = t.triangles_center
    inner, outer = size / 2 - wall, size / 2
    t.update_faces(~((c[:, 0] > inner + 1e-6) & (c[:, 0] < outer - 1e-6)))  # the tunnel's sides
    t.remove_unreferenced_vertices()
    return t
