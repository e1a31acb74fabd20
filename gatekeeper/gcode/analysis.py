"""G-code job -> the same AnalysisOutcome as a model (no verdict): the topology of what will be printed.

The toolpaths are the most faithful answer to the paper's question (what is the printed
object's topology?): the slicer has already decided every line of material. The extruding
moves of the part become points (gatekeeper.gcode.source), the topology core runs on them
unchanged, and the report, rules and daemon read the result as they read a model's.

What "inside" means for toolpaths: the region enclosed by each layer's outer perimeters
(PrusaSlicer `External perimeter`, Cura `WALL-OUTER`), following the nozzle path (a short
travel inside a loop is a gap, not the loop's end), filled by even-odd so holes stay holes.
Inside air is the infill's air and any space the walls enclose; the print leaks where
inside air touches outside air, i.e. where a wall is open, and the leak is reported at that
layer and xy. A G-code without perimeter markers has no inside: the bare point-cloud
criterion of docs/topology.md applies (enclosed air => watertight).

May import: results, errors, models.model, gcode, topology (never analysis, profile, rules, judge).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from gatekeeper import __version__
from gatekeeper.errors import ResolutionError
from gatekeeper.results import (
    SCHEMA_ANALYSIS,
    AnalysisOutcome,
    AnalysisReport,
    GraphSummary,
    IslandInfo,
    ModelInfo,
    ReferenceCheck,
    Resolution,
    Timings,
)

__all__ = ["analyze_gcode", "SUPPORT_REACH_LAYERS"]

SUPPORT_REACH_LAYERS = 3  # support this many layers below an island (the contact gap) still holds it up
SPECK_CELLS = 8  # an island of at most this many cells (1.6 mm² at 0.45 mm) is a speck, not a part
MAX_PREVIEW_POINTS = 200_000  # toolpath points kept as the outcome's "model" vertices (for reports)


def analyze_gcode(
    path: str | Path,
    *,
    resolution: Resolution,
    homology: str = "euler",
    persistence: bool = False,
    progress: Callable[[int, int], None] | None = None,
    settings: "GcodeSettings | None" = None,
    checker=None,
    workers: int | None = None,
) -> AnalysisOutcome:
    """Analyse the toolpaths of a G-code job (.gcode/.gco/.g/.bgcode); the judge decides the verdict.

    Parameters
    ----------
    path : str or Path
    resolution : Resolution
        Used as given: gatekeeper.profile.resolve_resolution has already put the G-code's own
        layer height and extrusion width first.
    homology, persistence, progress, workers
        As in gatekeeper.analysis.analyze_model (the toolpaths, built once, are shared with
        the processes by fork).
    settings : GcodeSettings or None
        `gatekeeper.gcode.parse.read_settings(path)`, when the caller has read it already.
    checker : GcodeChecker or None
        Safety checks fed by the same parse pass; their RuleResults land in `outcome.checks`.

    Returns
    -------
    AnalysisOutcome
        report.model.format is "gcode" (or "bgcode"), ``report.verdict`` None; each island is
        marked `supported` when the job's support material lies below it (within
        SUPPORT_REACH_LAYERS layers); `source` is the ToolpathSource; `model` a LoadedModel of
        toolpath sample points (a preview, no faces).

    Raises
    ------
    GcodeError
        Unreadable or undecodable file, or no extrusion at all.

    Notes
    -----
    One streaming pass over the file (parse + spool of the extruding segments, and the
    checks), then the topology pipeline layer by layer: O(file + points + cells) time,
    memory of one chunk and a few layers.
    """
    from gatekeeper.gcode.parse import GcodeParser, read_settings
    from gatekeeper.gcode.source import ToolpathSource
    from gatekeeper.models.model import LoadedModel
    from gatekeeper.topology.pipeline import LayerGrid, run_topology

    t_start = time.perf_counter()
    path = Path(path)
    if homology not in ("euler", "ripser"):
        raise ResolutionError(f"homology must be 'euler' or 'ripser', not {homology!r}", path)
    settings = read_settings(path) if settings is None else settings
    res = resolution
    parser = GcodeParser(path)
    source = ToolpathSource.from_gcode(
        path, xy_mm=res.xy_mm, layer_height_mm=res.layer_height_mm,
        extrusion_width_mm=settings.extrusion_width_mm or settings.nozzle_diameter_mm,
        on_block=checker.feed if checker is not None else None, parser=parser, settings=settings,
        filament=None if res.filament_diameter_mm is None else (res.filament_diameter_mm,
                                                                res.sources.get("filament_diameter_mm", "")))
    check_results = checker.finish(parser) if checker is not None else []
    t_load = time.perf_counter() - t_start

    grid = LayerGrid.covering(source.bounds_mm, res.xy_mm, res.layer_height_mm, res.overlap_mm)
    # the levels of the printed layers are the grid's layers: report their real z
    grid = dataclasses.replace(grid, bottoms_mm=source.level_bottoms_mm(grid.n_layers))
    inside = source.inside_mask if source.has_inside else None
    t_topo = time.perf_counter()
    from gatekeeper.topology.parallel import choose_workers

    topology = run_topology(source, grid, inside=inside, homology=homology, persistence=persistence,
                            progress=progress, workers=choose_workers(workers, grid))
    t_analysis = time.perf_counter() - t_topo

    specks: list[int] = []
    filled = _mark_supported(_drop_specks(topology.filled, grid, []), source, grid)
    solid = _mark_supported(_drop_specks(topology.solid, grid, specks), source, grid) if topology.solid is not None else None
    empty = topology.empty.model_copy(update={"inside_method": "toolpaths" if inside is not None else "point-cloud"})
    reference = ReferenceCheck(engine="toolpaths", applicable=False,
                               status="not applicable: G-code has no mesh to check")
    notes = _notes(settings, source, parser)
    if specks:
        notes.append(f"{len(specks)} speck(s) of at most {SPECK_CELLS} cells start in mid-air (layer "
                     f"{', '.join(str(k) for k in specks[:5])}{', ...' if len(specks) > 5 else ''}): a few bead "
                     "widths of extrusion the slicer left where the layer below is too thin to print; not held")
    fmt = "bgcode" if _is_bgcode(path) else "gcode"
    preview = _preview_points(source)
    model = LoadedModel(path=str(path), format=fmt, vertices=preview, faces=None, notes=notes)
    info = ModelInfo(
        # The main pass's points (the same however its layers were shared out; later passes'
        # re-reads are not counted).
        path=str(path), format=fmt, points=topology.points_read, vertices=None, faces=None,
        bounds_mm=_print_bounds(source),
        units="mm", up="z", densified=False, notes=notes,
    )
    report = AnalysisReport(
        schema=SCHEMA_ANALYSIS, gatekeeper_version=__version__, model=info, resolution=res,
        layers=grid.n_layers, homology=homology, filled=filled, solid=solid, empty=empty,
        reference=reference,
        timings_s=Timings(load=t_load, analysis=t_analysis, total=time.perf_counter() - t_start),
    )
    return AnalysisOutcome(report=report, topology=topology, model=model, source=source, checks=check_results)


# ---------------------------------------------------------------------------------------------


def _is_bgcode(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"GCDE"
    except OSError:
        return False


def _print_bounds(source) -> list[list[float]]:
    """The printed part's extent on the bed: x/y of its beads, z from the bed to the last layer's nozzle."""
    b = np.array(source.bounds_mm, dtype=np.float64)
    b[0, 2], b[1, 2] = source.z0_mm, max(source.stats.z_top_mm, source.z0_mm)
    return [[round(float(v), 6) for v in row] for row in b]


def _preview_points(source) -> np.ndarray:
    rows = source._part_rows
    if not len(rows):
        return np.zeros((0, 3))
    step = max(1, len(rows) // MAX_PREVIEW_POINTS)
    seg = np.asarray(rows[::step], dtype=np.float64)
    k = source._layer_key(seg[:, 4])
    b = source.layers.boundaries_mm
    z = 0.5 * (b[np.minimum(k, len(b) - 2)] + b[np.minimum(k + 1, len(b) - 1)])  # the level's real middle
    return np.column_stack([seg[:, 2], seg[:, 3], z])


def _drop_specks(view: GraphSummary, grid, dropped: list[int]) -> GraphSummary:
    """`view` without the islands of at most SPECK_CELLS cells (their layers appended to `dropped`).

    A slicer leaves such specks where a feature is thinner than a bead in the layers below (a
    skull's brow, a fillet's tip): they print as a blob hanging from the strands around them,
    not as a part that falls. A real part starting in mid-air is bigger than a few beads.
    """
    if not view.island_nodes:
        return view
    keep = []
    for isl in view.island_nodes:
        comp = next((c for c in view.layers[isl.layer].components if c.id == isl.component), None) \
            if isl.layer < len(view.layers) else None
        if comp is not None and comp.cells <= SPECK_CELLS:
            dropped.append(isl.layer)
        else:
            keep.append(isl)
    if len(keep) == len(view.island_nodes):
        return view
    return view.model_copy(update={"island_nodes": keep, "islands": len(keep)})


def _mark_supported(view: GraphSummary, source, grid) -> GraphSummary:
    """Mark each island `supported` when support material lies under it (a few layers below)."""
    if not view.island_nodes:
        return view
    marked = []
    for isl in view.island_nodes:
        supported = False
        if source.stats.support_segments:
            comp = next((c for c in view.layers[isl.layer].components if c.id == isl.component), None) if isl.layer < len(view.layers) else None
            if comp is not None:
                x0, y0, x1, y1 = comp.bbox_mm
                pad = grid.xy_mm
                for k in range(max(0, isl.layer - SUPPORT_REACH_LAYERS), isl.layer):
                    pts = source.support_points_in(*grid.slab(k))
                    if len(pts) and np.any((pts[:, 0] >= x0 - pad) & (pts[:, 0] <= x1 + pad)
                                           & (pts[:, 1] >= y0 - pad) & (pts[:, 1] <= y1 + pad)):
                        supported = True
                        break
        data = isl.model_dump()
        if "supported" in IslandInfo.model_fields:
            data["supported"] = supported
        marked.append((IslandInfo.model_validate(data), supported))
    return view.model_copy(update={"island_nodes": [m for m, _ in marked]})


def _notes(settings, source, parser) -> list[str]:
    st = source.stats
    notes = []
    if settings.slicer:
        notes.append(f"sliced by {settings.slicer}" + (f" for {settings.printer_model}" if settings.printer_model else ""))
    notes.append(f"{parser.summary.lines:,} lines, {parser.summary.moves:,} moves ({st.part_segments:,} extruding "
                 f"the part, {st.support_segments:,} support, {st.aux_segments:,} skirt/brim/purge, "
                 f"{st.travel_moves:,} travel)")
    if parser.summary.arcs:
        notes.append(f"{parser.summary.arcs:,} arcs (G2/G3) linearised")
    if parser.summary.firmware_retractions:
        notes.append(f"{parser.summary.firmware_retractions:,} firmware retractions (G10)")
    if st.support_segments:
        notes.append(f"support material: {st.support_segments:,} segments, {source.support_points:,} points "
                     "(not part of the part's topology; islands it reaches are not held)")
    if st.min_layer_step_mm is not None and st.max_layer_step_mm is not None and st.max_layer_step_mm - st.min_layer_step_mm > 1e-3:
        notes.append(f"variable layer heights {st.min_layer_step_mm:.3g}-{st.max_layer_step_mm:.3g} mm, "
                     "each printed layer analysed at its own z")
    notes.extend(st.bead_notes)
    if not source.has_inside:
        notes.append("no outer perimeter markers: inside/outside by the point-cloud criterion")
    elif st.loops_from_runs:
        notes.append("no feature markers: inside is what the closed runs of extrusion enclose")
    elif st.open_outer_loops:
        notes.append(f"{st.open_outer_loops} outer perimeter path(s) did not return to their start (closed by a chord)")
    notes.append(f"{st.print_layers:,} printed layers in {source.n_layers:,} levels (first layer at z {st.z_first_mm:.3f} mm)")
    return notes
