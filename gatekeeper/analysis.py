"""One model + one Resolution -> an AnalysisReport (no verdict): the paper's analysis, end to end.

This module joins the parts: it places the model on the bed, checks its extent before any
grid exists, turns a mesh into a per-slab point source (densified) with a containment test,
runs the layer topology (filled and empty space) and the manifold3d reference. The verdict is
gatekeeper.judge's. It reads nothing but the model file (in `analyze_file`) and prints nothing.
May import: results, errors, models, gcode, topology, reference (docs/architecture.md).

Imports are deferred to the function that needs them: a bare point cloud never imports
trimesh or manifold3d, and `gatekeeper analyze --help` imports no numpy at all.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from gatekeeper import __version__
from gatekeeper.columns import column_bounds, column_min
from gatekeeper.errors import ModelError, ResolutionError
from gatekeeper.results import (
    SCHEMA_ANALYSIS,
    AnalysisOutcome,
    AnalysisReport,
    EmptySpace,
    GraphSummary,
    ModelInfo,
    ReferenceCheck,
    Resolution,
    Timings,
)

if TYPE_CHECKING:  # imported for annotations only; the real imports happen inside the functions
    from gatekeeper.models.model import LoadedModel

__all__ = [
    "AnalysisOutcome",
    "analyze_model",
    "analyze_file",
    "extent_problems",
    "GCODE_SUFFIXES",
    "MIN_EXTENT_MM",
    "MAX_CELLS_PER_LAYER",
    "MAX_LAYERS",
]

GCODE_SUFFIXES = (".gcode", ".gco", ".g", ".bgcode")
MIN_EXTENT_MM = 1.0  # below this the file is almost surely in metres or inches
# 25 M cells = 5000 x 5000: a 250 mm plate at 0.05 mm. The per-layer label images (int32) and
# masks then hold ~0.5 GB, the most we allow on a print host; anything finer is an error.
MAX_CELLS_PER_LAYER = 25_000_000
MAX_LAYERS = 200_000  # a 10 m column at 0.05 mm: beyond this the layer height is a typo
# --------------------------------------------------------------------------- public API


def analyze_model(
    model: "LoadedModel",
    resolution: Resolution,
    *,
    homology: str = "euler",
    persistence: bool = False,
    points_only: bool = False,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
) -> AnalysisOutcome:
    """Analyse a loaded model at a printer resolution (gatekeeper.judge decides the verdict).

    Parameters
    ----------
    model : LoadedModel
        Vertices (v, 3) in mm, z up; faces (f, 3) for a mesh, None for a point cloud.
    resolution : Resolution
        Layer height, xy cell size and overlap (mm); its build volume, when known, bounds
        the model's extent.
    homology : {"euler", "ripser"}
        How holes per layer component are counted: linear-time Euler numbers, or Ripser on
        each component's cell centres (the paper's way; same counts, much slower).
    persistence : bool
        Add each hole's size (and Ripser's birth/death with ``homology="ripser"``).
    points_only : bool
        Analyse a mesh's vertices alone as a bare point cloud (the paper's raw dragon): no
        densification, no mesh containment, no manifold3d reference.
    progress : callable(layers_done, layers_total) or None
        Called as layers are processed.
    workers : int or None
        Processes for the layer stream (topology.parallel): None picks one per core (at most
        MAX_WORKERS) for a model big enough to pay for the forks, 1 for a small one; 1 runs
        in this process only. Any number gives the same report. Forking needs a process with
        one thread; from any other, the analysis runs in this process.

    Returns
    -------
    AnalysisOutcome
        ``report.verdict`` is None; ``report.timings_s.load`` is 0 here (`analyze_file` fills it
        in). A model that does not fit (`extent_problems`) has no layers and no topology.

    Raises
    ------
    ModelError
        No finite points, or the grid would exceed MAX_CELLS_PER_LAYER / MAX_LAYERS.
    ResolutionError
        `homology` is neither "euler" nor "ripser".

    Notes
    -----
    The order is cheap-first: placement O(v), extent checks O(1), then the topology run,
    which streams layer by layer (O(cells + points) time, one layer pair of memory).
    """
    t_start = time.perf_counter()
    if homology not in ("euler", "ripser"):
        raise ResolutionError(f"homology must be 'euler' or 'ripser', not {homology!r}", model.path)
    placed = _place_on_bed(model, points_only=points_only)
    bounds = column_bounds(placed.vertices)  # (2, 3) mm, min corner at the origin

    unfit = extent_problems(bounds, resolution) + _flat_problems(placed)
    if unfit:  # the judge holds it: nothing below is worth computing
        report = _unfit_report(placed, resolution, bounds, homology, time.perf_counter() - t_start)
        return AnalysisOutcome(report=report, topology=None, model=placed, source=None, unfit=unfit)

    from gatekeeper.topology.pipeline import LayerGrid, run_topology

    _check_grid_size(bounds, resolution, placed.path)  # before LayerGrid, which has its own (higher) cap
    grid = LayerGrid.covering(bounds, resolution.xy_mm, resolution.layer_height_mm, resolution.overlap_mm)

    t_topo = time.perf_counter()  # the analysis time includes building the densified source and containment
    n_workers = _workers_for(workers, placed, grid)
    source, inside, inside_method, parts = _make_source(placed, resolution, grid, parallel=n_workers > 1)
    topology = run_topology(source, grid, inside=inside, homology=homology, persistence=persistence,
                            progress=progress, workers=n_workers, parts=parts)
    t_analysis = time.perf_counter() - t_topo

    t_ref = time.perf_counter()
    reference = _reference(placed, topology.empty.watertight, resolution.xy_mm)
    t_reference = time.perf_counter() - t_ref

    empty = topology.empty
    if empty.inside_method != inside_method:  # say how "inside" was decided, whatever the kernel assumed
        empty = empty.model_copy(update={"inside_method": inside_method})

    report = AnalysisReport(
        schema=SCHEMA_ANALYSIS,
        gatekeeper_version=__version__,
        model=_model_info(placed, bounds, source, densified=inside is not None, points_read=topology.points_read),
        resolution=resolution,
        layers=grid.n_layers,
        homology=homology,
        filled=topology.filled,
        solid=topology.solid,
        empty=empty,
        reference=reference,
        timings_s=Timings(analysis=t_analysis, reference=t_reference,
                          total=time.perf_counter() - t_start),
    )
    return AnalysisOutcome(report=report, topology=topology, model=placed, source=source)


def analyze_file(
    path: str | Path,
    *,
    resolution: Resolution,
    units: str = "mm",
    up: str = "z",
    scale_to_height_mm: float | None = None,
    points_only: bool = False,
    homology: str = "euler",
    persistence: bool = False,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
) -> AnalysisOutcome:
    """Load a model file (or hand a G-code file to the toolpath analysis) and analyse it.

    Parameters
    ----------
    path : str or Path
        STL/OBJ/PLY/OFF/3MF/point file (optionally .gz), or G-code (.gcode/.gco/.g/.bgcode).
    resolution : Resolution
        See `analyze_model`; used as given (gatekeeper.judge merges a G-code header's
        settings into it first).
    units, up, scale_to_height_mm, points_only
        Passed to `gatekeeper.models.load.load_model`.
    homology, persistence, progress, workers
        See `analyze_model`.

    Returns
    -------
    AnalysisOutcome
        No verdict; ``report.timings_s.load`` (read + parse + weld) and ``total`` including it.

    Raises
    ------
    ModelError, GcodeError, ResolutionError
        One-line messages naming the file.
    """
    t_start = time.perf_counter()
    path = Path(path)
    if path.suffix.lower() in GCODE_SUFFIXES:
        from gatekeeper.gcode.analysis import analyze_gcode

        return analyze_gcode(path, resolution=resolution, homology=homology, persistence=persistence,
                             progress=progress, workers=workers)
    # The topology stack is imported on a second thread while the file is read (inflating and
    # numpy's loops release the GIL). The loader is imported first, so the two threads share
    # as few module locks as possible.
    from gatekeeper.models.load import load_model

    prefetch = _prefetch("gatekeeper.topology.pipeline")
    model = load_model(path, units=units, up=up, scale_to_height_mm=scale_to_height_mm, points_only=points_only)
    t_load = time.perf_counter() - t_start
    prefetch.join()
    outcome = analyze_model(model, resolution, homology=homology, persistence=persistence, points_only=points_only, progress=progress, workers=workers)
    timings = outcome.report.timings_s.model_copy(update={"load": t_load,
                                                          "total": time.perf_counter() - t_start})
    outcome.report = outcome.report.model_copy(update={"timings_s": timings})
    return outcome


def extent_problems(bounds_mm: np.ndarray, resolution: Resolution) -> list[str]:
    """Why a model cannot be printed at its size, as sentences (empty when it fits).

    Parameters
    ----------
    bounds_mm : ndarray, shape (2, 3)
        [[xmin, ymin, zmin], [xmax, ymax, zmax]] in mm.
    resolution : Resolution
        Its ``build_volume_mm`` [x, y, z], when known, is the printable extent.

    Returns
    -------
    list of str
        A model under MIN_EXTENT_MM in its largest extent (a file in metres or inches), or
        larger than the build volume (a rotation by 90 degrees about z is allowed, as every
        slicer offers it).

    Examples
    --------
    >>> res = Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.1, build_volume_mm=[250, 210, 220])
    >>> extent_problems(np.array([[0, 0, 0], [200, 240, 100]]), res)  # fits turned by 90 degrees
    []
    >>> extent_problems(np.array([[0, 0, 0], [0.05, 0.04, 0.03]]), res)[0][:44]
    'the model is only 0.05 mm across, under 1 mm'
    """
    bounds_mm = np.asarray(bounds_mm, dtype=float).reshape(2, 3)
    size = bounds_mm[1] - bounds_mm[0]  # (3,) mm
    largest = float(size.max())
    problems = []
    if largest < MIN_EXTENT_MM:
        problems.append(
            f"the model is only {_fmt_len(largest)} mm across, under {MIN_EXTENT_MM:g} mm: the file is probably "
            "in metres or inches (give --units m or --units inch, or --scale-to-height)"
        )
    volume = resolution.build_volume_mm
    if volume is not None and len(volume) == 3:
        bx, by, bz = (float(v) for v in volume)
        fits_xy = (size[0] <= bx and size[1] <= by) or (size[0] <= by and size[1] <= bx)
        if not fits_xy or size[2] > bz:
            problems.append(
                f"the model is {_fmt_size(size)} mm, larger than the build volume {_fmt_size(volume)} mm"
                f"{' of ' + resolution.profile if resolution.profile else ''}: is the file in another unit "
                "(--units) or meant to be scaled (--scale-to-height)?"
            )
    return problems


# --------------------------------------------------------------------------- helpers


def _place_on_bed(model: "LoadedModel", *, points_only: bool) -> "LoadedModel":
    """The model moved so its min corner is the origin (min z = 0 is the bed); finite points only."""
    vertices = np.asarray(model.vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices) == 0:
        raise ModelError("the model has no points", model.path)
    if not np.isfinite(vertices).all():
        raise ModelError("the model has NaN or infinite coordinates", model.path)
    placed = vertices - column_min(vertices)  # (v, 3) mm; a new array, the input is untouched
    faces, notes = model.faces, list(model.notes)
    if points_only:  # the vertices alone, as a bare point cloud (the paper's raw dragon)
        faces = None
        notes.append("analysed as a bare point cloud of its vertices (--points-only): no densification, "
                     "no mesh inside, no manifold3d reference")
    return dataclasses.replace(model, vertices=placed, faces=faces, notes=notes)


def _flat_problems(model: "LoadedModel") -> list[str]:
    """[the flat reason] when the placed model has nothing to print (models.flatness), else []."""
    from gatekeeper.models.flatness import flat_problem

    problem = flat_problem(model.vertices, model.faces)
    return [problem] if problem else []


def _check_grid_size(bounds_mm: np.ndarray, resolution: Resolution, path: str | None) -> None:
    """Refuse a grid too large to stream, from the extent alone (nothing is allocated yet).

    The counts are upper bounds of LayerGrid.covering's (cells of size r from the min corner,
    the max point included).
    """
    size = bounds_mm[1] - bounds_mm[0]  # (3,) mm
    nx, ny = (int(math.floor(float(s) / resolution.xy_mm)) + 1 for s in size[:2])
    n_layers = int(math.floor(float(size[2]) / resolution.layer_height_mm)) + 1
    cells = nx * ny
    if cells > MAX_CELLS_PER_LAYER:
        raise ModelError(
            f"{nx:,} x {ny:,} = {cells:,} cells per layer at xy {resolution.xy_mm:g} mm exceeds the "
            f"limit of {MAX_CELLS_PER_LAYER:,}: use a coarser --xy-resolution or check the units (--units)",
            path,
        )
    if n_layers > MAX_LAYERS:
        raise ModelError(
            f"{n_layers:,} layers at {resolution.layer_height_mm:g} mm exceeds the limit of {MAX_LAYERS:,}: "
            "use a thicker --layer-height or check the units (--units)",
            path,
        )


def _workers_for(requested: int | None, model: "LoadedModel", grid) -> int:
    """Processes for this job: `requested` (capped to what forking allows), or by its size."""
    from gatekeeper.topology.parallel import choose_workers

    return choose_workers(requested, grid, faces=len(model.faces) if model.is_mesh else 0)


def _make_source(model: "LoadedModel", resolution: Resolution, grid=None, *, parallel: bool = False):
    """(source, inside callable or None, inside_method, parts or None) for a placed model.

    `grid` is the LayerGrid it is read on. With `parallel`, a mesh comes as MeshParts (each
    process builds the sampling and containment of its own layers) and a source and inside
    mask that build the whole mesh's only if a later pass reads them.
    """
    if not model.is_mesh:
        from gatekeeper.topology.source import PointCloudSource

        return PointCloudSource(model.vertices), None, "point-cloud", None
    from gatekeeper.models.containment import MeshContainment
    from gatekeeper.models.densify import MeshSource

    # r/2 in xy and o/2 in z: every xy cell a triangle crosses and every overlap band holds a
    # sample, so the raster has no false gaps and adjacent layers always share points. Told the
    # layer grid, the source needs no z spacing for the bands: a sample at each layer boundary
    # (the middle of its band) does it, with about half the samples (8.2 M instead of 14.9 M on
    # the dragon at 0.2 / 0.4 mm, 106 M instead of 183 M at 0.05 mm).
    layers = None if grid is None else (grid.z0, grid.layer_height_mm, grid.overlap_mm)
    steps = {"xy_step_mm": resolution.xy_mm / 2, "z_step_mm": resolution.overlap_mm / 2}
    if parallel and layers is not None:
        from gatekeeper.models.mesh_parts import LazyContainment, LazyMeshSource, MeshParts

        parts = MeshParts(model.vertices, model.faces, layers=layers, **steps)
        return LazyMeshSource(parts), LazyContainment(parts), "mesh", parts
    source = MeshSource(model.vertices, model.faces, layers=layers, **steps)
    containment = MeshContainment(model.vertices, model.faces)
    return source, containment.inside_mask, "mesh", None


def _reference(model: "LoadedModel", print_watertight: bool | None, xy_mm: float) -> ReferenceCheck:
    if not model.is_mesh:  # no manifold3d import for a point cloud
        return ReferenceCheck(applicable=False, status="not applicable", engine="manifold3d")
    from gatekeeper.reference import check_reference, explain_disagreement

    ref = check_reference(model)
    if ref.manifold is None or print_watertight is None:
        agrees = None
    else:
        agrees = bool(ref.manifold) == bool(print_watertight)
    explanation = explain_disagreement(ref, print_watertight, xy_mm) if agrees is False else None
    return ref.model_copy(update={"agrees": agrees, "explanation": explanation or ref.explanation})


def _points_count(source: Any) -> int:
    """Points the analysis rasterised: what the source yielded, else its size."""
    for name in ("points_yielded", "n_points", "points_count"):
        value = getattr(source, name, None)
        if isinstance(value, (int, np.integer)):
            return int(value)
    try:
        return len(source)
    except TypeError:
        return 0


def _model_info(model: "LoadedModel", bounds: np.ndarray, source: Any, *, densified: bool,
                points_read: int | None = None) -> ModelInfo:
    """`points_read`: the main pass's slab points, which a densified mesh reports (the same
    however the layers were split; a later pass's re-reads are not counted)."""
    if source is None:
        points = len(model.vertices)
    elif densified and points_read is not None:
        points = points_read
    else:
        points = _points_count(source)
    return ModelInfo(
        path=str(model.path),
        format=model.format,
        points=points,
        vertices=len(model.vertices) if model.is_mesh else None,
        faces=len(model.faces) if model.is_mesh else None,
        bounds_mm=[[round(float(v), 6) for v in row] for row in bounds],
        units=model.units,
        up=model.up,
        densified=densified,
        notes=list(model.notes),
    )


def _unfit_report(model: "LoadedModel", resolution: Resolution, bounds: np.ndarray, homology: str,
                  elapsed: float) -> AnalysisReport:
    """The report of a model that does not fit (`extent_problems`): no layers, no graphs."""
    empty_graph = GraphSummary(nodes=0, edges=0, bodies=0, cycles=0, holes=0, islands=0,
                               max_components_per_layer=0)
    return AnalysisReport(
        schema=SCHEMA_ANALYSIS,
        gatekeeper_version=__version__,
        model=_model_info(model, bounds, None, densified=False),
        resolution=resolution,
        layers=0,
        homology=homology,
        filled=empty_graph,
        solid=None,
        empty=EmptySpace(regions=0, enclosed_regions=0, watertight=None,
                         inside_method="mesh" if model.is_mesh else "point-cloud"),
        reference=ReferenceCheck(applicable=model.is_mesh, status="not run: held before the analysis"),
        timings_s=Timings(total=elapsed),
    )


def _prefetch(*modules: str):
    """Import `modules` on a daemon thread; returns the thread (join it before relying on it).

    A failed import is ignored here: the real import later raises it where it is handled.
    """
    import importlib
    import sys
    import threading

    def work() -> None:
        for name in modules:
            if name not in sys.modules:
                try:
                    importlib.import_module(name)
                except Exception:  # noqa: BLE001 - re-raised by the caller's own import
                    pass

    thread = threading.Thread(target=work, name="gatekeeper-prefetch", daemon=True)
    thread.start()
    return thread


def _fmt_len(value: float) -> str:
    return f"{value:.3g}" if value < 10 else f"{value:.1f}"


def _fmt_size(size) -> str:
    return " x ".join(f"{float(v):.1f}" if float(v) >= 1 else f"{float(v):.3g}" for v in size)
