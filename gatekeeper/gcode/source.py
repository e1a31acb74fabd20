"""Toolpaths as a PointSource: what the printer will lay down, layer by layer.

One streaming pass over the G-code keeps only the extruding segments (x0, y0, x1, y1, z,
width, printed layer as float32, spooled to a temporary file) and the outer perimeters'
nozzle paths; travel moves are not material. Each `points_in` samples the segments of the
layers it is asked for, so memory stays at one layer's points.

Where the points go in z: the analysis layers are the levels of the printed layers
(gatekeeper.gcode.layers): level k is the z interval between two consecutive layer
boundaries, and each printed layer's material is in every level its (base, top] spans. The
pipeline's grid is laid on the levels as equal steps of `layer_height_mm` from the bed
(level k is grid layer k; `level_bottom_mm` gives its real z), and a level's material sits at
the middle of its grid layer, outside every overlap band, so a layer's image is exactly what
that layer extrudes. Layers touch where they really touch: for every xy cell extruded in both
level k and k + 1, one contact point sits on their boundary, inside the overlap band, which
joins the two in the Mapper graph. A z range that no printed layer fills is an empty level.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from gatekeeper.errors import GcodeError
from gatekeeper.gcode import layers as printed
from gatekeeper.gcode.layers import LAYER_MEET_TOL_MM, PrintedLayers
from gatekeeper.gcode.beads import BeadWidths
from gatekeeper.gcode.parse import EXTRUDE_EPS, GcodeParser, MoveBlock, feature_class, perimeter_class, read_settings

__all__ = ["ToolpathSource", "ToolpathStats", "even_odd_mask", "boundary_loops", "supercover_cells"]

_PART, _SUPPORT, _AUX = 0, 1, 2
_CACHE_LAYERS = 4  # layer cell sets kept for contact points (the pipeline walks layers in order)
# Sample lanes stop this many cells inside a bead's edges. 0: a cell the bead touches at all is
# filled, so the slivers of air between beads that touch in print (0.1-0.3 mm, where infill
# meets a perimeter at an angle) do not open a phantom path to the outside (docs/gcode.md)
BEAD_INSET_CELLS = 0.0


@dataclass
class ToolpathStats:
    """Counts for the report (what the toolpaths hold besides the part)."""

    part_segments: int = 0
    support_segments: int = 0
    aux_segments: int = 0  # skirt, brim, wipe tower, purge lines of the start G-code
    travel_moves: int = 0
    outer_loops: int = 0
    open_outer_loops: int = 0  # outer perimeter paths that never came back to their start
    features: dict[str, int] = field(default_factory=dict)  # extruding moves per ;TYPE:
    z_first_mm: float = 0.0
    z_top_mm: float = 0.0
    print_layers: int = 0  # distinct extrusion z of the part (variable layer heights show here)
    min_layer_step_mm: float | None = None
    max_layer_step_mm: float | None = None
    bead_notes: list[str] = field(default_factory=list)  # how bead widths were found (volumetric E, filament)
    loops_from_runs: bool = False  # no feature markers: the loops are the closed runs of extrusion


class _Spool:
    """Append-only float32 rows in a temporary file; `array()` maps them back (read-only)."""

    def __init__(self, width: int):
        self.width = width
        self.rows = 0
        self._fh = tempfile.TemporaryFile(prefix="gatekeeper-toolpath-")

    def append(self, rows: np.ndarray) -> None:
        if len(rows):
            np.ascontiguousarray(rows, dtype=np.float32).tofile(self._fh)
            self.rows += len(rows)

    def array(self) -> np.ndarray:
        self._fh.flush()
        if self.rows == 0:
            return np.zeros((0, self.width), np.float32)
        return np.memmap(self._fh, dtype=np.float32, mode="r", shape=(self.rows, self.width))


class ToolpathSource:
    """The part's extruded toolpaths of a G-code file, as a PointSource.

    Build it with `ToolpathSource.from_gcode(path, xy_mm=..., layer_height_mm=...)`.

    Attributes
    ----------
    bounds_mm : ndarray, shape (2, 3)
        x/y: the extent of the part's extrusion (the G-code's own placement on the bed); z:
        [z0, top of the last layer's material points], so that LayerGrid.covering(bounds)
        lands its layers on the print's layers.
    z0_mm, layer_height_mm, xy_mm : float
        The grid this source was laid out for (use `grid(overlap_mm)`).
    n_layers : int
    stats : ToolpathStats
    outer_loops : dict of int -> list of (p, 2) float arrays
        Closed outer-perimeter nozzle paths per grid layer k (the basis of `inside_mask`);
        a layer with overhang perimeters only has its loops under key -1 - k.
    """

    def __init__(self, part: tuple[np.ndarray, np.ndarray], support: tuple[np.ndarray, np.ndarray],
                 loops: dict[int, list[np.ndarray]], *, seams: dict[int, list[np.ndarray]],
                 layers: PrintedLayers, xy_mm: float,
                 layer_height_mm: float, sample_step_mm: float, stats: ToolpathStats, path: str = ""):
        self.path = path
        self.xy_mm = float(xy_mm)
        self.layer_height_mm = float(layer_height_mm)
        self.sample_step_mm = float(sample_step_mm)
        self.z0_mm = 0.0  # the bed: a part whose first layer does not meet it starts in mid-air
        self.stats = stats
        self.layers = layers
        self._part_rows, self._part_offsets = part
        self._support_rows, self._support_offsets = support
        self.outer_loops = loops
        self._seam_chords = seams
        self.n_layers = len(self._part_offsets) - 1
        if len(self._part_rows):
            seg = self._part_rows
            lo = np.minimum(seg[:, 0:2], seg[:, 2:4]).min(axis=0).astype(np.float64)
            hi = np.maximum(seg[:, 0:2], seg[:, 2:4]).max(axis=0).astype(np.float64)
            pad = float(self._half(np.array([seg[:, 5].max()]))[0])  # outer lanes of the widest bead
            lo, hi = lo - pad, hi + pad
        else:
            lo = hi = np.zeros(2)
        top = self.z0_mm + (self.n_layers - 0.5) * self.layer_height_mm
        self.bounds_mm = np.array([[lo[0], lo[1], self.z0_mm], [hi[0], hi[1], max(top, self.z0_mm)]])
        self._cells_cache: dict[int, np.ndarray] = {}
        self.points_yielded = 0
        self.total_points = self._count_points(self._part_rows)
        self.support_points = self._count_points(self._support_rows)

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def from_gcode(cls, path: str | os.PathLike, *, xy_mm: float, layer_height_mm: float,
                   extrusion_width_mm: float | None = None, settings: dict | None = None,
                   on_block: Callable[[GcodeParser, MoveBlock], None] | None = None,
                   parser: GcodeParser | None = None, filament: tuple[float, str] | None = None) -> "ToolpathSource":
        """One streaming pass over `path` -> ToolpathSource.

        Parameters
        ----------
        xy_mm : float
            Cell size of the analysis, mm.
        layer_height_mm : float
            dz of the analysis grid, mm (the G-code's layer height).
        extrusion_width_mm : float or None
            r: points are sampled along segments at most min(r, xy) / 2 apart.
        on_block : callable(parser, block) or None
            Also called with every MoveBlock (the safety checks ride on the same pass).
        filament : (mm, origin) or None
            The resolved filament diameter (Resolution.filament_diameter_mm and its source).

        Raises
        ------
        GcodeError
            Unreadable file, or no extrusion at all.

        Notes
        -----
        O(file) time; memory O(one chunk) plus 20 bytes per extruding segment on disk.
        """
        path = Path(path)
        parser = parser or GcodeParser(path)
        settings = settings if settings is not None else read_settings(path)
        part, support = _Spool(8), _Spool(8)
        before_layers: list[np.ndarray] = []  # part-typed extrusion before the first layer marker
        default_width = extrusion_width_mm if extrusion_width_mm and extrusion_width_mm > 0 else xy_mm
        stats = ToolpathStats()
        outer_moves: list[np.ndarray] = []  # (k, 7): x0 y0 x1 y1 z extruding outer-typed
        class_of: list[int] = []
        outer_of: list[int] = []  # 0 no, 1 outer, 2 other perimeter (overhang etc.)
        iron_of: list[bool] = []  # ironing: a pass over a finished top, its path height is not the layer's
        heights = _PathHeights()
        filler = np.zeros(0, np.int64)  # per marker layer + 1: part moves that are not outer perimeter
        feature_counts = np.zeros(0, np.int64)
        for block in parser.blocks():
            if on_block is not None:
                on_block(parser, block)
            while len(class_of) < len(parser.features):
                name = parser.features[len(class_of)]
                class_of.append({"part": _PART, "support": _SUPPORT, "aux": _AUX}[feature_class(name)])
                pc = perimeter_class(name)
                # inner perimeters are not followed: only an outer loop (and an overhang piece of
                # one, or a layer of overhangs only) bounds the part
                outer_of.append(1 if pc == "outer" else (2 if pc == "overhang" else 0))
                iron_of.append("ironing" in name.lower())
            cls_arr = np.asarray(class_of, np.int8)[block.feature]
            d = block.end[:, :2] - block.start[:, :2]
            moved = (np.abs(d) > 1e-9).any(axis=1)
            ext = (block.extruded_mm > EXTRUDE_EPS) & moved
            stats.travel_moves += int((moved & ~ext).sum())
            bw = block.width_mm if block.width_mm is not None else np.full(len(block), np.nan, np.float32)
            bw = np.where(np.isfinite(bw) & (bw > 0), bw, np.nan)  # no ;WIDTH:: from the volume, below
            e_per_mm = block.extruded_mm / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
            rows = np.concatenate([block.start[:, :2], block.end[:, :2], block.end[:, 2:3], bw[:, None],
                                   block.layer[:, None], e_per_mm[:, None]], axis=1)
            is_part = ext & (cls_arr == _PART)
            early = is_part & (block.layer < 0)
            if early.any():
                # start G-code (a purge line) comes before the slicer's first layer marker; whether
                # it is start code is known once the file is read: markers or not
                before_layers.append(rows[early])
                is_part &= ~early
            part.append(rows[is_part])
            support.append(rows[ext & (cls_arr == _SUPPORT)])
            if block.height_mm is not None:
                heights.feed(block.layer, block.height_mm, is_part & ~np.asarray(iron_of, bool)[block.feature],
                             ext & (cls_arr == _SUPPORT))
            stats.aux_segments += int((ext & (cls_arr == _AUX)).sum())
            if len(feature_counts) < len(parser.features):
                feature_counts = np.concatenate([feature_counts, np.zeros(len(parser.features) - len(feature_counts), np.int64)])
            feature_counts += np.bincount(block.feature[ext], minlength=len(feature_counts))[: len(feature_counts)]
            oc = np.asarray(outer_of, np.int8)[block.feature]
            if len(block):
                counts = np.bincount(block.layer[is_part & (oc == 0)] + 1, minlength=int(block.layer[-1]) + 2)
                filler = np.concatenate([filler, np.zeros(max(0, len(counts) - len(filler)), np.int64)])
                filler[: len(counts)] += counts
            sel = (oc > 0) & moved
            if sel.any():
                # column 5: 1 extruding, 0 travel, -1 retracting (a wipe back over the wall just laid)
                how = np.where(ext, 1.0, np.where(block.extruded_mm < -EXTRUDE_EPS, -1.0, 0.0))
                outer_moves.append(np.concatenate([rows[sel, :5], how[sel, None], (oc[sel] == 1)[:, None],
                                                   rows[sel, 6:7]], axis=1))
        stats.features = {name: int(c) for name, c in zip(parser.features, feature_counts) if c}
        part_rows, support_rows = part.array(), support.array()
        if before_layers:
            early_rows = np.concatenate(before_layers).astype(np.float32)
            if parser.summary.layer_markers:
                stats.aux_segments += len(early_rows)  # start G-code: a purge or intro line
            else:  # no layer markers at all: everything is the part
                part_rows = np.concatenate([early_rows, np.asarray(part_rows)])
        stats.part_segments, stats.support_segments = len(part_rows), len(support_rows)
        if parser.summary.bytes == 0:
            raise GcodeError("the file is empty", path)
        if parser.summary.moves == 0 and not parser.commands:
            raise GcodeError("no G-code commands in the file (is it G-code?)", path)
        if stats.part_segments == 0:
            raise GcodeError("no extrusion of the part: the G-code lays no material (only travel, or only skirt/support)", path)
        markerless = not parser.summary.layer_markers and len(parser.features) == 1
        if markerless:
            # no markers of any kind: skirt and purge lines are found by their shape (imported
            # here: its labeller is not needed by files with markers)
            from gatekeeper.gcode.markerless import apart_on_the_bed

            ids, pre = printed.from_moves(np.asarray(part_rows[:, 4], np.float64))
            apart = apart_on_the_bed(part_rows, ids, pre.top_mm, xy_mm)
            if apart.any():
                stats.aux_segments += int(apart.sum())
                part_rows = np.asarray(part_rows)[~apart]
                stats.part_segments = len(part_rows)
        layers, part_layer, support_layer, outer_layer = _printed_layers(
            parser, heights, part_rows, support_rows, np.concatenate(outer_moves) if outer_moves else np.zeros((0, 8)),
            settings.get("layer_height_mm"))
        if (support_layer < 0).any():  # support before the first layer marker: start G-code, not the part's
            stats.aux_segments += int((support_layer < 0).sum())
            support_rows, support_layer = np.asarray(support_rows)[support_layer >= 0], support_layer[support_layer >= 0]
            stats.support_segments = len(support_rows)
        _layer_stats(stats, layers, part_layer)
        n = int(layers.end_level[np.unique(np.concatenate([part_layer, support_layer]))].max())
        width = default_width
        step = min(width, xy_mm) / math.sqrt(2)  # a lattice this fine hits every cell a bead covers whole
        # a loop is closed when the nozzle is back within a quarter line width of its start
        # (PrusaSlicer stops 15 % of the nozzle short: the seam gap)
        outer = np.concatenate(outer_moves) if outer_moves else np.zeros((0, 8))
        keep = outer_layer >= 0
        seams: dict[int, list[np.ndarray]] = {}
        stats.loops_from_runs = markerless
        if markerless:
            from gatekeeper.gcode.markerless import perimeter_moves
        traced = (perimeter_moves(part_rows, part_layer) if markerless  # closed runs of extrusion
                  else np.column_stack([outer[keep, :4], outer_layer[keep], outer[keep, 5:7]]))
        loops, n_open = _outer_loops([traced], tol_mm=0.25 * max(width, xy_mm), seams=seams)
        loops = _closed_loops(loops, max(width, xy_mm))
        stats.outer_loops = sum(len(v) for v in loops.values())
        stats.open_outer_loops = n_open
        if parser.summary.layer_markers:
            _walls_only(loops, layers, filler[1:])
        beads = BeadWidths.of(parser, settings, xy_mm, filament)
        stats.bead_notes = beads.notes
        part_rows = beads.resolve(part_rows, part_layer, layers)
        support_rows = beads.resolve(support_rows, support_layer, layers)
        seams = {k: [c for c in v if np.hypot(c[2] - c[0], c[3] - c[1]) <= max(width, xy_mm)] for k, v in seams.items()}
        return cls(_by_level(part_rows, part_layer, layers, n), _by_level(support_rows, support_layer, layers, n),
                   _loops_by_level(loops, layers), seams=_loops_by_level(seams, layers), layers=layers, xy_mm=xy_mm, layer_height_mm=layer_height_mm,
                   sample_step_mm=step, stats=stats, path=str(path))

    def _layer_key(self, z: np.ndarray) -> np.ndarray:
        """(m,) the level holding each z, mm (the lowest level whose top is at or above it)."""
        tops = self.layers.boundaries_mm[1:]
        key = np.searchsorted(tops, np.asarray(z, np.float64) - LAYER_MEET_TOL_MM, side="left")
        return np.clip(key, 0, self.n_layers - 1)

    # -- PointSource ----------------------------------------------------------------------------

    def layer_mid_z(self, k: int) -> float:
        return self.z0_mm + (k + 0.5) * self.layer_height_mm

    def points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        """Material of the grid layers whose middle is in [z_lo, z_hi), plus contact points on
        the layer boundaries in that range: (k, 3) float64, mm.

        The beads are sampled (see `_sample`) and rasterised here on the analysis grid (origin
        `bounds_mm[0]`, cell `xy_mm`), and each occupied cell is returned once, as its centre:
        the pipeline's layer image is the same, from several times fewer points.

        Notes
        -----
        O(segments of those layers + their samples + cells); at most `_CACHE_LAYERS` layers'
        cell sets are kept between calls.
        """
        return self._points(z_lo, z_hi, self._part_rows, self._part_offsets, contacts=True, count=True)

    def layer_raster(self, grid, i: int):
        """Grid layer i's LayerRaster straight from the layer images, or None for another grid.

        What rasterise_layer(points_in(*grid.slab(i))) gives, without making the cell centres
        and rasterising them again: the filled cells are layer i's image (its contact points
        with the layers below and above lie on its own cells), the upper band the cells
        extruded in both i and i + 1. Only for the grid laid on this source (origin
        bounds_mm[0], cell xy_mm, layers from z0_mm every layer_height_mm), which
        analyze_gcode uses; any other grid gets None and the points. O(cells of the layer).
        """
        from gatekeeper.topology.layers import LayerRaster, raster_from_cells

        b = self.bounds_mm
        if (grid.x0, grid.y0, grid.z0, grid.xy_mm, grid.layer_height_mm) != (
                float(b[0, 0]), float(b[0, 1]), self.z0_mm, self.xy_mm, self.layer_height_mm) \
                or grid.nx > self._nx or grid.ny > self._ny:
            return None
        n = len(self._part_offsets) - 1
        image = self._layer_image(i) if 0 <= i < n else None
        cells = np.flatnonzero(image) if image is not None else np.zeros(0, np.int64)
        if not len(cells):
            return LayerRaster.empty_layer(i)
        above = np.flatnonzero(image & self._layer_image(i + 1)) if i + 1 < n else np.zeros(0, np.int64)
        below = int(np.count_nonzero(image & self._layer_image(i - 1))) if i > 0 else 0
        points = len(cells) + len(above) + below  # what points_in would have returned
        self.points_yielded += points
        # grid rows and columns: this source's images share the grid's origin and cell size
        return raster_from_cells(i, *np.divmod(cells, self._nx), *np.divmod(above, self._nx), grid.nx, points)

    def view_points(self, budget: int, rng: np.random.Generator) -> np.ndarray:
        """`budget` points on the part's bead centrelines, for a 3D view: (budget, 3) mm (0 without beads).

        Segments are picked with probability proportional to their length and a point placed
        uniformly along each, at its grid layer's middle z (where `points_in` puts the layer's
        material): O(segments), where reading every layer through `points_in` would sample
        every bead (1.6 s of a report's 2.2 s for a 17.6 MB job).
        """
        seg = self._part_rows
        if not len(seg) or budget <= 0:
            return np.zeros((0, 3))
        rows = np.asarray(seg, dtype=np.float64)
        length = np.hypot(rows[:, 2] - rows[:, 0], rows[:, 3] - rows[:, 1]) + 1e-9  # (m,) a dot still counts
        picked = np.sort(rng.choice(len(rows), size=budget, p=length / length.sum()))  # a long bead, many points
        t = rng.random(len(picked))
        layer = np.searchsorted(self._part_offsets, picked, side="right") - 1  # (k,) grid layer of each
        r = rows[picked]
        return np.column_stack([r[:, 0] + t * (r[:, 2] - r[:, 0]), r[:, 1] + t * (r[:, 3] - r[:, 1]),
                                self.z0_mm + (layer + 0.5) * self.layer_height_mm])

    def support_points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        """Support material points of the grid layers whose middle is in [z_lo, z_hi): (k, 3)."""
        return self._points(z_lo, z_hi, self._support_rows, self._support_offsets, contacts=False, count=False)

    def _points(self, z_lo, z_hi, rows, offsets, *, contacts: bool, count: bool) -> np.ndarray:
        n = len(offsets) - 1
        dz = self.layer_height_mm
        k_lo = max(0, math.ceil((z_lo - self.z0_mm) / dz - 0.5 - 1e-9))
        k_hi = min(n - 1, math.ceil((z_hi - self.z0_mm) / dz - 0.5 - 1e-9) - 1)
        out = []
        for k in range(k_lo, k_hi + 1):
            if contacts:  # the part: one point per occupied cell (its centre) is the same image
                out.append(self._centres(self._layer_cells(k), self.layer_mid_z(k)))
            else:
                pts = self._sample(rows[offsets[k] : offsets[k + 1]])
                out.append(np.column_stack([pts, np.full(len(pts), self.layer_mid_z(k))]))
        if contacts:
            # boundary between k and k+1 sits at z0 + (k+1) dz
            b_lo = max(0, math.ceil((z_lo - self.z0_mm) / dz - 1 - 1e-9))
            b_hi = min(n - 2, math.ceil((z_hi - self.z0_mm) / dz - 1 - 1e-9) - 1)
            for k in range(b_lo, b_hi + 1):
                both = np.flatnonzero(self._layer_image(k) & self._layer_image(k + 1))
                out.append(self._centres(both, self.z0_mm + (k + 1) * dz))
        if not out:
            return np.zeros((0, 3))
        pts = np.concatenate(out)
        if count:
            self.points_yielded += len(pts)
        return pts

    def _centres(self, cells: np.ndarray, z: float) -> np.ndarray:
        """(k, 3) centres of flat cells (row * nx + col) at height z."""
        row, col = np.divmod(cells, self._nx)
        return np.column_stack([self.bounds_mm[0, 0] + (col + 0.5) * self.xy_mm,
                                self.bounds_mm[0, 1] + (row + 0.5) * self.xy_mm, np.full(len(cells), z)])

    @property
    def _nx(self) -> int:
        return int(math.floor((self.bounds_mm[1, 0] - self.bounds_mm[0, 0]) / self.xy_mm)) + 2

    @property
    def _ny(self) -> int:
        return int(math.floor((self.bounds_mm[1, 1] - self.bounds_mm[0, 1]) / self.xy_mm)) + 2

    def _layer_cells(self, k: int) -> np.ndarray:
        """Sorted flat cells (row * nx + col) holding part material of grid layer k."""
        return np.flatnonzero(self._layer_image(k))

    def _layer_image(self, k: int) -> np.ndarray:
        """(ny * nx,) bool: the cells holding part material of grid layer k.

        O(samples + cells): the samples are scattered into a boolean image of the bounds, and
        every cell a bead's centreline passes through is set too (`supercover_cells`), so a
        continuous bead is a 4-connected run of cells that 8-connected air cannot cross; the
        seams of the level's closed outer loops (the short chord from a loop's end back to its
        start) likewise. The last `_CACHE_LAYERS` images are kept (the pipeline walks the layers
        in order).
        """
        image = self._cells_cache.get(k)
        if image is None:
            nx, ny = self._nx, self._ny
            image = np.zeros(nx * ny, bool)
            off = self._part_offsets
            if 0 <= k < len(off) - 1:
                seg = np.asarray(self._part_rows[off[k] : off[k + 1]], dtype=np.float64)
                for x, y in self._sample_lanes(seg):
                    # truncation, not floor: the same cells once clipped at 0, and one pass fewer
                    col = np.clip(((x - self.bounds_mm[0, 0]) / self.xy_mm).astype(np.int64), 0, nx - 1)
                    row = np.clip(((y - self.bounds_mm[0, 1]) / self.xy_mm).astype(np.int64), 0, ny - 1)
                    image[row * nx + col] = True
                image[supercover_cells(np.concatenate([seg[:, :4], self._seams(k)]), self.bounds_mm[0, :2],
                                       self.xy_mm, nx, ny)] = True
            if len(self._cells_cache) >= _CACHE_LAYERS:
                self._cells_cache.pop(next(iter(self._cells_cache)))
            self._cells_cache[k] = image
        return image

    def _seams(self, k: int) -> np.ndarray:
        """(s, 4) level k's seam gaps: a closed outer loop's last extruded point to its first, when
        less than a bead apart (PrusaSlicer stops 15 % of the nozzle short of the start)."""
        chords = self._seam_chords.get(k, [])
        return np.array(chords) if chords else np.zeros((0, 4))

    def _half(self, width: np.ndarray) -> np.ndarray:
        """Half the span of a bead's sample lanes, mm (see `_sample`)."""
        return np.maximum(0.0, np.asarray(width, np.float64) / 2 - BEAD_INSET_CELLS * self.xy_mm)

    def _lanes(self, width: np.ndarray) -> np.ndarray:
        """Sample lines across each bead: (s,) int >= 1 (see `_sample`)."""
        half = self._half(width)
        return np.where(half > 0, np.ceil(2 * half / self.sample_step_mm).astype(np.int64) + 1, 1)

    def _sample(self, seg: np.ndarray) -> np.ndarray:
        """Points covering each bead, at most `sample_step_mm` apart along and across: (p, 2).

        A bead of width w is sampled on lanes parallel to its centreline, evenly spread over
        +-(w/2 - BEAD_INSET_CELLS r) (r the cell size): every cell the bead covers (by more
        than that inset) receives a point, so solid infill, wide first layers and beads that
        touch rasterise without false air between them, while a real gap wider than a cell
        (a missing segment) stays open. The points come lane by lane (`_sample_lanes`).
        """
        lanes = list(self._sample_lanes(seg))
        if not lanes:
            return np.zeros((0, 2))
        return np.column_stack([np.concatenate([x for x, _ in lanes]), np.concatenate([y for _, y in lanes])])

    def _sample_lanes(self, seg: np.ndarray):
        """Yield (x, y) float64 arrays: the sample points of lane j of every bead with more than
        j lanes, for j = 0, 1, ... (see `_sample`).

        O(p): the points along the first lane are computed once, with one repeat per
        per-segment value; lane j adds j times the step across. (The lanes share the
        along-part, so a point is base + along * step + lane * across, summed in that order.)
        """
        if not len(seg):
            return
        seg = np.asarray(seg, dtype=np.float64)
        p0 = seg[:, 0:2]
        d = seg[:, 2:4] - p0
        length = np.hypot(d[:, 0], d[:, 1])
        n = np.maximum(1, np.ceil(length / self.sample_step_mm).astype(np.int64))  # intervals per segment
        if seg.shape[1] > 5:
            lanes = self._lanes(seg[:, 5])
            half = self._half(seg[:, 5])
        else:
            lanes, half = np.ones(len(seg), np.int64), np.zeros(len(seg))
        # per segment: first lane's start, step along, step across (all (m, 2))
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(length, 1e-12)[:, None]
        base = p0 - normal * half[:, None]
        along_step = d / n[:, None]
        across_step = normal * (2 * half / np.maximum(lanes - 1, 1))[:, None]
        reps = n + 1
        along = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
        first = [np.repeat(base[:, axis], reps) + np.repeat(along_step[:, axis], reps) * along for axis in range(2)]
        for j in range(int(lanes.max())):
            if j == 0:
                yield first[0], first[1]
                continue
            more = lanes > j
            if more.all():
                yield tuple(first[axis] + np.repeat(across_step[:, axis] * j, reps) for axis in range(2))
            else:
                keep = np.repeat(more, reps)
                yield tuple(np.compress(keep, first[axis]) + np.repeat(across_step[more, axis] * j, reps[more])
                            for axis in range(2))

    def _count_points(self, rows: np.ndarray) -> int:
        if not len(rows):
            return 0
        total = 0
        for i in range(0, len(rows), 1 << 20):
            seg = np.asarray(rows[i : i + (1 << 20)], dtype=np.float64)
            length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
            along = np.maximum(1, np.ceil(length / self.sample_step_mm)) + 1
            total += int((along * self._lanes(seg[:, 5])).sum())
        return total

    # -- inside / outside -----------------------------------------------------------------------

    @property
    def has_inside(self) -> bool:
        """True when the G-code marks outer perimeters (PrusaSlicer, Cura), so inside is known."""
        return self.stats.outer_loops > 0

    def grid_layer_of(self, z_mm: float) -> int:
        """The level whose (bottom, top] holds z, mm (real z, as `level_bottoms_mm` gives them)."""
        return int(np.searchsorted(self.layers.boundaries_mm, z_mm, side="left")) - 1

    def level_bottoms_mm(self, n: int) -> tuple[float, ...]:
        """The real z of levels 0..n-1's bottoms and of level n-1's top (n + 1 values), mm; levels
        past the last printed one continue at the nominal layer height."""
        b = list(self.layers.boundaries_mm[: n + 1])
        while len(b) < n + 1:
            b.append(b[-1] + self.layer_height_mm)
        return tuple(float(v) for v in b)

    def inside_mask(self, z_mm: float, xs_mm: np.ndarray, ys_mm: np.ndarray) -> np.ndarray:
        """Cells inside the part at height z: even-odd fill of that layer's outer perimeter loops.

        Parameters
        ----------
        z_mm : float
            Any z within the grid layer (the pipeline asks at the layer centre).
        xs_mm : ndarray, shape (nx,)  ;  ys_mm : ndarray, shape (ny,)
            Cell-centre coordinates, ascending, mm.

        Returns
        -------
        ndarray, shape (ny, nx) bool

        Notes
        -----
        "Inside" for toolpaths is the region the outermost wall encloses: the outer perimeter
        (PrusaSlicer `External perimeter`, Cura `WALL-OUTER`) of every contour and hole,
        followed as the nozzle went (short travels inside a loop, such as a gap the slicer or
        an edit left, are part of the loop, so a missing wall segment leaves inside air
        touching outside air), and filled by even-odd parity, so a hole's outer wall cuts the
        hole out. O(crossings + nx * ny).
        """
        k = self.grid_layer_of(z_mm)
        xs, ys = np.asarray(xs_mm, dtype=np.float64), np.asarray(ys_mm, dtype=np.float64)
        loops = list(self.outer_loops.get(k, []))
        # a layer bridged over air has only overhang perimeters, outer and inner alike: keep
        # the boundary loop of each concentric family (see `boundary_loops`)
        probe = (lambda lp: self._extrudes_within(k, lp)) if self.stats.loops_from_runs else None
        loops += boundary_loops(self.outer_loops.get(-1 - k, []), self.xy_mm, probe)
        return even_odd_mask(loops, xs, ys)

    def _extrudes_within(self, k: int, loop: np.ndarray) -> bool:
        """Whether level k extrudes inside `loop`, 2-5 cells from it: past its own bead and the next
        perimeter's, where a contour's infill meets its perimeters (a skirt's or a hole's loop has
        air there)."""
        image = self._layer_image(k).reshape(self._ny, self._nx)
        b, r = self.bounds_mm[0], self.xy_mm
        lo = np.clip(np.floor((loop.min(axis=0) - b[:2]) / r).astype(int), 0, None)
        hi = np.minimum(np.ceil((loop.max(axis=0) - b[:2]) / r).astype(int) + 1, (self._nx, self._ny))
        xs, ys = b[0] + (np.arange(lo[0], hi[0]) + 0.5) * r, b[1] + (np.arange(lo[1], hi[1]) + 0.5) * r
        within = even_odd_mask([loop], xs, ys)
        edge = np.zeros(self._nx * self._ny, bool)
        edge[supercover_cells(np.column_stack([loop, np.roll(loop, -1, axis=0)]), b[:2], r, self._nx, self._ny)] = True
        edge = edge.reshape(self._ny, self._nx)[lo[1]:hi[1], lo[0]:hi[0]]
        grown = [edge]
        for _ in range(5):
            e = grown[-1]
            grown.append(e | np.roll(e, 1, 0) | np.roll(e, -1, 0) | np.roll(e, 1, 1) | np.roll(e, -1, 1))
        return bool(np.any(image[lo[1]:hi[1], lo[0]:hi[0]] & within & grown[5] & ~grown[2]))


def supercover_cells(seg: np.ndarray, origin: np.ndarray, cell_mm: float, nx: int, ny: int) -> np.ndarray:
    """Flat cells (row * nx + col) of every cell each segment's line passes through.

    Parameters
    ----------
    seg : (m, 4) x0 y0 x1 y1, mm ; origin : (2,) corner of cell (0, 0), mm ; cell_mm : float
    nx, ny : int
        Grid size; cells beyond it are clamped onto its edge.

    Returns
    -------
    (c,) int64, repeats allowed: per segment its start cell and the cell entered at each grid
    line it crosses, in order (a 4-connected run: at a corner crossing one of the two side
    cells is included).

    Notes
    -----
    O(m + cells crossed), vectorised: the crossings' parameters along each segment are sorted
    per segment and turned into unit steps.

    Examples
    --------
    >>> sorted(supercover_cells(np.array([[0.5, 0.5, 2.5, 1.5]]), np.zeros(2), 1.0, 4, 4).tolist())
    [0, 1, 5, 6]
    """
    a = (np.asarray(seg[:, 0:2], np.float64) - origin) / cell_mm
    b = (np.asarray(seg[:, 2:4], np.float64) - origin) / cell_mm
    c0 = np.floor(a).astype(np.int64)
    c1 = np.floor(b).astype(np.int64)
    d = b - a
    steps = np.abs(c1 - c0)  # (m, 2) grid lines crossed in x and in y
    seg_ids, ts, axes = [], [], []
    for axis in (0, 1):
        n = steps[:, axis]
        sid = np.repeat(np.arange(len(a)), n)
        k = np.arange(len(sid)) - np.repeat(np.cumsum(n) - n, n)
        up = d[sid, axis] > 0
        line = np.where(up, c0[sid, axis] + 1 + k, c0[sid, axis] - k)
        ts.append((line - a[sid, axis]) / np.where(d[sid, axis] == 0, 1.0, d[sid, axis]))
        seg_ids.append(sid)
        axes.append(np.full(len(sid), axis, np.int8))
    sid, t, axis = np.concatenate(seg_ids), np.concatenate(ts), np.concatenate(axes)
    # one float key orders the crossings by segment, then along it (t in [0, 1] stays below 1)
    order = np.argsort(sid + np.clip(t, 0.0, 1.0) * 0.999, kind="stable")
    sid, axis = sid[order], axis[order]
    sign = np.sign(d).astype(np.int64)
    step_x = np.where(axis == 0, sign[sid, 0], 0)
    step_y = np.where(axis == 1, sign[sid, 1], 0)
    # running position within each segment: cumulative steps minus those of earlier segments
    cx, cy = np.cumsum(step_x), np.cumsum(step_y)
    first = np.searchsorted(sid, np.arange(len(a)))  # index of each segment's first crossing
    before_x = np.concatenate([[0], cx])[first]
    before_y = np.concatenate([[0], cy])[first]
    col = np.concatenate([c0[:, 0], c0[sid, 0] + cx - before_x[sid]])
    row = np.concatenate([c0[:, 1], c0[sid, 1] + cy - before_y[sid]])
    return np.clip(row, 0, ny - 1) * nx + np.clip(col, 0, nx - 1)


def even_odd_mask(loops: list[np.ndarray], xs: np.ndarray, ys: np.ndarray, rule: str = "even-odd") -> np.ndarray:
    """Even-odd (or non-zero winding) fill of closed polygons at cell centres.

    Parameters
    ----------
    loops : list of (p, 2) float arrays
        Polygon vertices (closed implicitly: last -> first), mm.
    xs : (nx,) ascending ; ys : (ny,) ascending
        Cell centres, mm.

    rule : "even-odd" or "nonzero"
        Inside where a ray to -x crosses the polygons an odd number of times, or where the
        signed crossings (the winding number) do not sum to zero.

    Returns
    -------
    (ny, nx) bool

    Notes
    -----
    O(crossings + nx * ny): each edge toggles, in every row it spans (half-open in y, so a
    vertex on a row is counted once), all cells right of its crossing; a cumulative sum per
    row gives the parity.

    Examples
    --------
    >>> sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4.0]])
    >>> int(even_odd_mask([sq], np.arange(-0.5, 5), np.arange(-0.5, 5)).sum())
    16
    """
    ny, nx = len(ys), len(xs)
    if not loops or nx == 0 or ny == 0:
        return np.zeros((ny, nx), bool)
    p0 = np.concatenate([lp for lp in loops])
    p1 = np.concatenate([np.roll(lp, -1, axis=0) for lp in loops])
    ya, yb = np.minimum(p0[:, 1], p1[:, 1]), np.maximum(p0[:, 1], p1[:, 1])
    r_lo = np.searchsorted(ys, ya, side="left")  # first row with y >= ya
    r_hi = np.searchsorted(ys, yb, side="left")  # rows with y < yb
    spans = np.maximum(r_hi - r_lo, 0)
    if spans.sum() == 0:
        return np.zeros((ny, nx), bool)
    e = np.repeat(np.arange(len(p0)), spans)
    start = np.cumsum(spans) - spans
    rows = r_lo[e] + (np.arange(len(e)) - start[e])
    y = ys[rows]
    dy = p1[e, 1] - p0[e, 1]
    x = p0[e, 0] + (y - p0[e, 1]) * (p1[e, 0] - p0[e, 0]) / dy
    cols = np.searchsorted(xs, x, side="right")  # cells from here on have the crossing to their left
    flat = rows * (nx + 1) + cols
    # bincount, not np.add.at: the same integer sums, several times faster
    if rule == "nonzero":
        toggles = np.bincount(flat, weights=np.where(dy > 0, 1.0, -1.0), minlength=ny * (nx + 1))
        return np.cumsum(toggles.astype(np.int32).reshape(ny, nx + 1)[:, :nx], axis=1) != 0
    toggles = np.bincount(flat, minlength=ny * (nx + 1)).astype(np.int32).reshape(ny, nx + 1)
    return (np.cumsum(toggles[:, :nx], axis=1) % 2).astype(bool)


def _polygon_area(lp: np.ndarray) -> float:
    x, y = lp[:, 0], lp[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def boundary_loops(loops: list[np.ndarray], width_mm: float,
                   holds_material: Callable[[np.ndarray], bool] | None = None) -> list[np.ndarray]:
    """From all perimeter loops of a layer, the ones that bound the part (for even-odd fill).

    Perimeters come in concentric families, one loop per perimeter about one line width
    apart. Each loop's parent is the smallest loop containing it; a loop within 1.6 widths of
    its parent (area difference over perimeter) belongs to its family, otherwise it starts a
    new family, which alternates between contour and hole going inwards. A contour family is
    bounded by its outermost loop, a hole family by its innermost. A family in no loop is a
    contour, unless `holds_material(its innermost loop)` says nothing is extruded within it (a
    file without markers, whose loops are every perimeter): then its loops are a ring's, a
    contour's and a hole's perimeters closer than a family's spacing, bounded by its outermost
    and innermost loops (one loop alone bounds nothing: a one-bead ring).

    O(L^2 p) for L loops of p vertices (L is a few dozen at most).

    Examples
    --------
    >>> sq = lambda r: np.array([[-r, -r], [r, -r], [r, r], [-r, r]], float)
    >>> [round(abs(_polygon_area(lp)), 2) for lp in boundary_loops([sq(10), sq(9.6), sq(5), sq(4.6)], 0.4)]
    [400.0, 84.64]
    """
    if len(loops) <= 1 and holds_material is None:
        return list(loops)
    areas = np.array([abs(_polygon_area(lp)) for lp in loops])
    lengths = np.array([float(np.hypot(*(np.roll(lp, -1, axis=0) - lp).T).sum()) for lp in loops])
    order = np.argsort(-areas)  # parents before children
    parent = {}
    for pos, i in enumerate(order):
        probe = loops[i][:1]
        for j in order[:pos][::-1]:  # the smallest containing loop first
            if even_odd_mask([loops[j]], probe[:, 0], probe[:, 1])[0, 0]:
                parent[int(i)] = int(j)
                break
    family, is_hole = {}, {}
    for i in order.tolist():
        j = parent.get(i)
        if j is not None and (areas[j] - areas[i]) / max(lengths[i], 1e-9) <= 1.6 * width_mm:
            family[i] = family[j]
        else:
            family[i] = i
            is_hole[i] = False if j is None else not is_hole[family[j]]
    ring = set()  # root families with nothing extruded within their innermost loop
    if holds_material is not None:
        for root in {f for f in family.values() if parent.get(f) is None}:
            innermost = min((i for i, f in family.items() if f == root), key=lambda i: areas[i])
            if not holds_material(loops[innermost]):
                ring.add(root)
    keep = []
    for root in set(family.values()):
        members = [i for i, f in family.items() if f == root]
        if root in ring:  # a contour's and a hole's perimeters in one family: the ring between
            keep += [loops[i] for i in {max(members, key=lambda i: areas[i]), min(members, key=lambda i: areas[i])}] \
                if len(members) > 1 else []
            continue
        pick = min(members, key=lambda i: areas[i]) if is_hole[root] else max(members, key=lambda i: areas[i])
        keep.append(loops[pick])
    return keep


def _outer_loops(moves: list[np.ndarray], tol_mm: float,
                 seams: dict[int, list[np.ndarray]] | None = None) -> tuple[dict[int, list[np.ndarray]], int]:
    """Closed outer-perimeter paths per printed layer from the perimeter-typed moves.

    `moves` are (k, 7) rows x0 y0 x1 y1 layer how outer, in file order (layer: the
    printed layer's number, see gatekeeper.gcode.layers; how: 1 extruding, 0 travel, -1 wipe).

    A loop opens at an outer- or overhang-typed extruding move and follows every such move
    (extruding or not: a travel inside a loop is a gap in the wall, not the loop's end) until
    the nozzle is back within `tol_mm` of the loop's start, after at least 12 `tol_mm` of
    path; the start may also be where the outer-typed travels leading into it began (a wall
    whose first stretch lays nothing). Overhang-only loops are kept under key -1 - layer
    when the layer has no outer loop, or when they lie outside all of them. A loop still open when an extrusion starts another layer, or at the end, is closed
    by its chord. A path that jumps (its next move starts elsewhere, because moves of other
    types came between) before it met an outer move was an overhang piece of an inner
    perimeter: it is dropped; after, it ends there (a thin outer piece that the nozzle left,
    closed by its chord only if back near its start). A wipe (a retracting move over the wall
    just laid) is not a travel leading into the next loop. A layer keeps its loops that hold an outer move; a layer with
    none (bridged over air: all "Overhang perimeter") keeps its overhang loops under key
    -1 - layer, for `boundary_loops`.

    Returns
    -------
    ({printed layer: [loop (p, 2)]}, number of loops closed by a chord) ; `seams`, when given,
    receives per printed layer the (x0, y0, x1, y1) from each closed loop's last extruded point
    to its first (the seam's gap).

    Notes
    -----
    O(moves) array work, with one Python step per loop rather than per move: each loop's
    end (closure, jump or layer change) is found with a vectorised search over its layer.
    """
    found: dict[int, list[tuple[np.ndarray, bool]]] = {}
    if not moves:
        return {}, 0
    m = np.concatenate(moves).astype(np.float64)
    n = len(m)
    x0, y0, x1, y1 = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
    ext, wipe, outer = m[:, 5] > 0, m[:, 5] < 0, m[:, 6] > 0
    key = m[:, 4].astype(np.int64)
    seg_len = np.hypot(x1 - x0, y1 - y0)
    jump2 = np.zeros(n)
    jump2[1:] = (x0[1:] - x1[:-1]) ** 2 + (y0[1:] - y1[:-1]) ** 2  # start vs the previous move's end
    tol2 = tol_mm * tol_mm
    ext_idx = np.flatnonzero(ext)
    # for each extruding move: the next extruding move on another layer (where an open loop is cut)
    run_start = np.ones(len(ext_idx), bool)
    run_start[1:] = key[ext_idx[1:]] != key[ext_idx[:-1]]
    run_first = ext_idx[run_start]
    run_of = np.cumsum(run_start) - 1
    next_cut = np.append(run_first[1:], n)[run_of]  # aligned with ext_idx
    cut_at = dict(zip(ext_idx.tolist(), next_cut.tolist()))
    n_open = 0

    def emit(j: int, last: int, forced: bool, has_outer: bool) -> None:
        nonlocal n_open
        # the loop's points: move j's start and end, then each later move's end, and its start
        # too where it does not begin at the previous end
        span = slice(j + 1, last + 1)
        pts = np.empty((last - j, 2, 2))
        pts[:, 0, 0], pts[:, 0, 1], pts[:, 1, 0], pts[:, 1, 1] = x0[span], y0[span], x1[span], y1[span]
        keep = np.ones((last - j, 2), bool)
        keep[:, 0] = jump2[span] > 1e-12
        loop = np.concatenate([[[x0[j], y0[j]], [x1[j], y1[j]]], pts[keep]])
        if len(loop) >= (4 if forced else 3):
            found.setdefault(int(key[j]), []).append((loop, has_outer))
            n_open += int(forced)
            if seams is not None and not forced:
                first = j + int(np.argmax(ext[j : last + 1]))
                final = last - int(np.argmax(ext[j : last + 1][::-1]))
                seams.setdefault(int(key[j]), []).append(np.array([x1[final], y1[final], x0[first], y0[first]]))

    pos = 0  # index into ext_idx of the next candidate loop start
    floor = 0  # the first move after the last loop (a leading travel chain stops there)
    while pos < len(ext_idx):
        j = int(ext_idx[pos])
        e = cut_at[j]
        # outer-typed travels that lead into this loop (extrusion removed at its start): the loop
        # may come back to where they began instead
        lead = j
        # (a wipe is not one of them: it retraces the wall before, which the leading travel left)
        while (lead - 1 >= max(floor, j - 64) and not ext[lead - 1] and not wipe[lead - 1] and key[lead - 1] == key[j]
               and jump2[lead] <= 1e-12):
            lead -= 1
        # the loop's end is searched in a window that doubles until it holds the end (a closure
        # or a jump) or reaches the layer's cut: first hits in a prefix are the first hits, and
        # a layer of many loops costs O(moves), not O(loops x moves)
        span = 256
        while True:
            w_end = min(e, j + 1 + span)
            w = slice(j + 1, w_end)
            cum_outer = np.maximum.accumulate(np.concatenate([[outer[j]], outer[w]]))  # outer met up to and incl. i
            # a jump (moves of other types came between) ends the path: before it met an outer
            # move it was an overhang piece of an inner perimeter (dropped), after, the wall left
            # it (a thin piece followed by a travel away), so the jump is no edge of the loop
            jumped = jump2[w] > tol2
            abandon = jumped & ~cum_outer[:-1]
            left = jumped & cum_outer[:-1]
            cum_len = seg_len[j] + np.cumsum(seg_len[w])
            # (w, chain) closes at the start of one of the leading travels
            near_lead = ((x1[w, None] - x0[None, lead:j]) ** 2 + (y1[w, None] - y0[None, lead:j]) ** 2) <= tol2
            at_lead = near_lead.any(axis=1)
            # a loop ends where its extrusion stops (a travel, a wipe, another feature next), so a
            # wall that passes near its own start (a notch) does not close there
            nxt = np.arange(j + 2, w_end + 1)
            goes_on = np.zeros(len(nxt), bool)
            inside = nxt < n
            goes_on[inside] = ext[nxt[inside]] & (jump2[nxt[inside]] <= 1e-12)
            closes = (cum_len > 12 * tol_mm) & ~goes_on & ((((x1[w] - x0[j]) ** 2 + (y1[w] - y0[j]) ** 2) <= tol2) | at_lead)
            a = np.flatnonzero(abandon)
            c = np.flatnonzero(closes)
            lft = np.flatnonzero(left)
            a = int(a[0]) if len(a) else None
            c = int(c[0]) if len(c) else None
            lft = int(lft[0]) if len(lft) else None
            if a is not None or c is not None or lft is not None or w_end == e:
                break
            span *= 2
        if a is not None and (c is None or a <= c):
            restart = j + 1 + a  # the move that jumped: a new loop if it extrudes
        elif lft is not None and (c is None or lft <= c):
            emit(j, j + lft, True, True)  # open unless it came back to its start (see _closed_loops)
            restart = j + 1 + lft
        elif c is not None:
            start = lead + int(np.argmax(near_lead[c])) if at_lead[c] else j
            emit(start, j + 1 + c, False, bool(cum_outer[c + 1]))
            restart = j + 2 + c
        else:
            emit(j, e - 1, True, bool(cum_outer[-1]))
            restart = e
        pos = int(np.searchsorted(ext_idx, restart))
        floor = restart
    loops: dict[int, list[np.ndarray]] = {}
    for k, items in found.items():
        outer_loops = [lp for lp, is_outer in items if is_outer]
        overhang = [lp for lp, is_outer in items if not is_outer]
        if outer_loops:
            loops[k] = outer_loops
            # an overhang-only loop outside every outer loop is a contour of its own (a wall that
            # overhangs all round); one inside them is an overhang piece of an inner perimeter
            overhang = [lp for lp in overhang if not even_odd_mask(outer_loops, lp[:1, 0], lp[:1, 1])[0, 0]]
        if overhang:
            loops[-1 - k] = overhang  # see boundary_loops
    return loops, n_open


class _PathHeights:
    """The smallest `;HEIGHT:` path height of each marker layer's part paths (and support paths).

    That is the layer's own height: PrusaSlicer's `;HEIGHT:` right after `;LAYER_CHANGE` is the
    step from the previous layer in file order, which interleaved support layers make smaller
    than the object layer's, and bridges carry larger path heights.
    """

    def __init__(self):
        self.part: dict[int, float] = {}
        self.support: dict[int, float] = {}

    def feed(self, layer: np.ndarray, height: np.ndarray, part: np.ndarray, support: np.ndarray) -> None:
        """One block: (m,) marker layers (non-decreasing), path heights and the part / support masks."""
        for mask, out in ((part, self.part), (support, self.support)):
            sel = np.flatnonzero(mask & np.isfinite(height) & (height > 0) & (layer >= 0))
            if not len(sel):
                continue
            lay = layer[sel]
            starts = np.concatenate([[0], np.flatnonzero(np.diff(lay)) + 1])
            for k, h in zip(lay[starts].tolist(), np.minimum.reduceat(height[sel], starts).tolist()):
                out[k] = min(h, out.get(k, math.inf))

    def per_layer(self, stated: list[float]) -> np.ndarray:
        """(L,) each marker layer's height: its part paths', else its support paths', else `stated`."""
        h = np.asarray(stated, np.float64).copy()
        for src in (self.support, self.part):
            for k, v in src.items():
                if k < len(h):
                    h[k] = v
        return h


def _printed_layers(parser: GcodeParser, heights: _PathHeights, part: np.ndarray, support: np.ndarray,
                    outer: np.ndarray, nominal_mm: float | None):
    """The job's printed layers and the printed layer of every part, support and outer row.

    With layer markers a row's layer is its marker layer (column 6); without, the layers are
    the distinct extrusion z of part and support, and every row (and outer move) takes the
    layer of its z. Returns (PrintedLayers, part (m,), support (s,), outer (k,)) int64 arrays;
    -1 marks a row before the first marker.
    """
    s = parser.summary
    if s.layer_markers:
        is_part = np.zeros(len(s.layer_z_mm), bool)
        is_part[np.unique(np.asarray(part[:, 6], np.int64)).clip(0)] = len(part) > 0
        layers = printed.from_markers(s.layer_z_mm, heights.per_layer(s.layer_height_mm), is_part, s.layer_number,
                                      nominal_mm)
        return (layers, np.asarray(part[:, 6], np.int64), np.asarray(support[:, 6], np.int64),
                np.asarray(outer[:, 7], np.int64))
    ids, layers = printed.from_moves(np.concatenate([np.asarray(part[:, 4], np.float64),
                                                    np.asarray(support[:, 4], np.float64)]), nominal_mm)
    tops = layers.top_mm
    near = np.clip(np.searchsorted(tops, np.asarray(outer[:, 4], np.float64) - LAYER_MEET_TOL_MM), 0, max(len(tops) - 1, 0))
    return layers, ids[: len(part)], ids[len(part):], near.astype(np.int64)


def _layer_stats(stats: ToolpathStats, layers: PrintedLayers, part_layer: np.ndarray) -> None:
    """First and top z, the count of printed layers and the span of their heights (above the first)."""
    used = np.unique(part_layer)
    top, base = layers.top_mm[used], layers.base_mm[used]
    stats.z_first_mm, stats.z_top_mm, stats.print_layers = float(top.min()), float(top.max()), len(used)
    upper = base > LAYER_MEET_TOL_MM
    if upper.any():
        h = (top - base)[upper]
        stats.min_layer_step_mm, stats.max_layer_step_mm = float(h.min()), float(h.max())


def _by_level(rows: np.ndarray, layer: np.ndarray, layers: PrintedLayers, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows grouped by level: (rows sorted by level, offsets (n + 1,)); a row of a layer that fills
    several levels is in each. The spooled rows are kept as they are when already in order."""
    if not len(rows):
        return rows, np.zeros(n + 1, np.int64)
    idx, level = layers.spread(layer)
    if idx is not None:
        rows = np.asarray(rows)[idx]
    if np.any(np.diff(level) < 0):  # sequential printing: objects one after another
        order = np.argsort(level, kind="stable")
        rows, level = np.asarray(rows)[order], level[order]
    return rows, np.searchsorted(level, np.arange(n + 1), side="left")


def _closed_loops(loops: dict[int, list[np.ndarray]], near_mm: float) -> dict[int, list[np.ndarray]]:
    """The loops that close: back at their start, or ending within `near_mm` (a bead) of it.

    An outer path that ends far from its start (Arachne's open thin-wall lines, pieces of a
    perimeter the slicer split) bounds nothing: the chord that would close it runs through air.
    """
    out = {}
    for k, items in loops.items():
        keep = [lp for lp in items if float(np.hypot(*(lp[-1] - lp[0]))) <= near_mm]
        if keep:
            out[k] = keep
    return out


def _walls_only(loops: dict[int, list[np.ndarray]], layers: PrintedLayers, filler: np.ndarray) -> None:
    """Drop the loops of printed layers that lay nothing but their outer perimeters.

    Such a layer (a spiral vase's turn, a single-bead wall) encloses no material of its own:
    the space inside its loop is the cavity of a shell, air that belongs with the outside (a
    vase is open at the top), not the part's inside.
    """
    for key in list(loops):
        layer = key if key >= 0 else -1 - key
        if layer >= len(filler) or filler[layer] == 0:
            del loops[key]


def _loops_by_level(loops: dict[int, list[np.ndarray]], layers: PrintedLayers) -> dict[int, list[np.ndarray]]:
    """Outer loops keyed by printed layer -> by level (each level the layer fills; overhang-only
    layers keep their key -1 - level)."""
    out: dict[int, list[np.ndarray]] = {}
    for key, items in loops.items():
        layer = key if key >= 0 else -1 - key
        for level in range(int(layers.first_level[layer]), int(layers.end_level[layer])):
            out.setdefault(level if key >= 0 else -1 - level, []).extend(items)
    return out
