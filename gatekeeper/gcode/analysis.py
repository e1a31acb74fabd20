"""G-code job -> the same AnalysisOutcome as a model: the topology of what will really be printed.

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
criterion of ../shared/TOPOLOGY.md applies (enclosed air => watertight).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from gatekeeper import __version__
from gatekeeper.errors import ResolutionError
from gatekeeper.results import (
    SCHEMA_ANALYSIS,
    AnalysisReport,
    GraphSummary,
    IslandInfo,
    ModelInfo,
    ReferenceCheck,
    Resolution,
    RuleResult,
    Timings,
    Verdict,
)

__all__ = ["analyze_gcode", "gcode_resolution", "resolution_inputs", "compare_with_model", "CrossCheck",
           "SUPPORT_REACH_LAYERS"]

SUPPORT_REACH_LAYERS = 3  # support this many layers below an island (the contact gap) still holds it up
MAX_PREVIEW_POINTS = 200_000  # toolpath points kept as the outcome's "model" vertices (for reports)


def resolution_inputs(settings: dict) -> dict:
    """The G-code's own figures as the ``gcode=`` argument of gatekeeper.profile.resolve_resolution.

    Parameters
    ----------
    settings : dict
        From `gatekeeper.gcode.parse.read_settings`.

    Returns
    -------
    dict
        layer_height_mm, xy_mm (the extrusion width, else the nozzle), nozzle_diameter_mm when
        the file states them, and ``sources`` naming the lines they came from.

    Examples
    --------
    >>> resolution_inputs({"layer_height_mm": 0.2, "settings_source": {"layer_height_mm": "; layer_height = 0.2"}})
    {'layer_height_mm': 0.2, 'sources': {'layer_height_mm': '; layer_height = 0.2'}}
    """
    src = settings.get("settings_source", {})
    out: dict = {}
    sources: dict = {}
    if settings.get("layer_height_mm"):
        out["layer_height_mm"] = float(settings["layer_height_mm"])
        sources["layer_height_mm"] = src.get("layer_height_mm", "layer height")
    if settings.get("extrusion_width_mm"):
        out["xy_mm"] = float(settings["extrusion_width_mm"])
        sources["xy_mm"] = src.get("extrusion_width_mm", "extrusion width")
    if settings.get("nozzle_diameter_mm"):
        out["nozzle_diameter_mm"] = float(settings["nozzle_diameter_mm"])
        sources["nozzle_diameter_mm"] = src.get("nozzle_diameter_mm", "nozzle diameter")
    out["sources"] = sources
    return out


def gcode_resolution(settings: dict, base: Resolution) -> Resolution:
    """`base` with the G-code's own layer height, xy and nozzle (the job knows what was sliced).

    Parameters
    ----------
    settings : dict
        From `gatekeeper.gcode.parse.read_settings`.
    base : Resolution
        What the CLI / printer / profile resolved to.

    Returns
    -------
    Resolution
        layer_height_mm from `; layer_height` (or Cura's `;Layer height:`), xy_mm from the
        extrusion width (else the nozzle diameter), each with a source such as
        "gcode (; layer_height = 0.2)"; the overlap is kept when it is still below the
        layer height and came from the user, else min(0.5, layer height / 2).
    """
    from gatekeeper.profile import default_overlap_mm

    src_of = settings.get("settings_source", {})
    data = base.model_dump()
    sources = dict(base.sources)
    if settings.get("layer_height_mm"):
        data["layer_height_mm"] = float(settings["layer_height_mm"])
        sources["layer_height_mm"] = f"gcode ({src_of.get('layer_height_mm', 'layer height')})"
    width = settings.get("extrusion_width_mm")
    nozzle = settings.get("nozzle_diameter_mm")
    if width:
        data["xy_mm"] = float(width)
        sources["xy_mm"] = f"gcode ({src_of.get('extrusion_width_mm', 'extrusion width')})"
    elif nozzle:
        data["xy_mm"] = float(nozzle)
        sources["xy_mm"] = f"gcode ({src_of.get('nozzle_diameter_mm', 'nozzle diameter')} nozzle diameter)"
    if nozzle and "nozzle_diameter_mm" in Resolution.model_fields:
        data["nozzle_diameter_mm"] = float(nozzle)
        sources["nozzle_diameter_mm"] = f"gcode ({src_of.get('nozzle_diameter_mm', 'nozzle diameter')})"
    lh = data["layer_height_mm"]
    user_overlap = sources.get("overlap_mm", "default") not in ("default",) and not str(sources.get("overlap_mm", "")).startswith("profile")
    if not (user_overlap and 0 < data["overlap_mm"] < lh):
        data["overlap_mm"] = default_overlap_mm(lh)
        sources["overlap_mm"] = "default"
    data["sources"] = sources
    parts = sorted({v.split(" (")[0] for k, v in sources.items() if k in ("layer_height_mm", "xy_mm", "overlap_mm", "build_volume_mm")})
    data["source"] = ", ".join(f"{k.removesuffix('_mm')} {sources[k]}" for k in ("layer_height_mm", "xy_mm", "overlap_mm", "build_volume_mm") if k in sources) if len(parts) > 1 else (parts[0] if parts else base.source)
    return Resolution.model_validate(data)


def analyze_gcode(
    path: str | Path,
    *,
    resolution: Resolution,
    homology: str = "euler",
    persistence: bool = False,
    supports: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
    profile=None,
    printer_info=None,
    allow: tuple[str, ...] | list[str] = (),
    purge_allowance_mm: float | None = None,
    checks: bool | None = None,
    model_report: AnalysisReport | None = None,
    workers: int | None = None,
):
    """Analyse the toolpaths of a G-code job (.gcode/.gco/.g/.bgcode) and judge them.

    Parameters
    ----------
    path : str or Path
    resolution : Resolution
        The resolved CLI/printer/profile resolution; the G-code's own layer height and
        extrusion width override it (see `gcode_resolution`).
    homology, persistence, progress, workers
        As in gatekeeper.analysis.analyze_model (the toolpaths, built once, are shared with
        the processes by fork).
    supports : bool or None
        True: every island is a warning (the user says it is supported). False or None
        (default; the CLI passes False when --supports is not given): decided from the
        toolpaths: an island is a warning when the job's support material lies below it
        within SUPPORT_REACH_LAYERS layers, else a reason to hold.
    profile : PrinterProfile or None
        The printer, for the safety checks (gatekeeper.gcode.checks).
    printer_info, allow, purge_allowance_mm
        Passed to the checks.
    checks : bool or None
        Run the safety checks in the same pass and join them to the verdict. None (default):
        when `profile` is given. True without a profile: against the profile named by
        `resolution.profile`, else only the printer-independent checks (refused commands,
        completeness). The daemon runs `check_gcode` itself with its config's allow list, so
        it leaves this off.
    model_report : AnalysisReport or None
        The analysis of the job's model, when it has one: the report's `reference` then
        holds the model/toolpath cross-check (see `compare_with_model`).

    Returns
    -------
    gatekeeper.analysis.AnalysisOutcome
        report.model.format is "gcode" (or "bgcode"); `source` is the ToolpathSource;
        `model` a LoadedModel of toolpath sample points (a preview, no faces).

    Raises
    ------
    GcodeError
        Unreadable or undecodable file, or no extrusion at all.
    ResolutionError
        Inconsistent layer height / overlap.

    Notes
    -----
    One streaming pass over the file (parse + spool of the extruding segments, and the
    checks), then the topology pipeline layer by layer: O(file + points + cells) time,
    memory of one chunk and a few layers.
    """
    from gatekeeper.analysis import AnalysisOutcome, default_verdict
    from gatekeeper.gcode.parse import GcodeParser, read_settings
    from gatekeeper.gcode.source import ToolpathSource
    from gatekeeper.models.model import LoadedModel
    from gatekeeper.topology.pipeline import LayerGrid, run_topology

    t_start = time.perf_counter()
    path = Path(path)
    if homology not in ("euler", "ripser"):
        raise ResolutionError(f"homology must be 'euler' or 'ripser', not {homology!r}", path)
    settings = read_settings(path)
    res = gcode_resolution(settings, resolution)
    parser = GcodeParser(path)
    checker = None
    if checks or (checks is None and profile is not None):
        if profile is None and resolution.profile:
            from gatekeeper.profile import load_profile

            profile = load_profile(resolution.profile)
        from gatekeeper.gcode.checks import GcodeChecker

        checker = GcodeChecker(path, profile=profile, printer_info=printer_info, allow=allow,
                               settings=settings, purge_allowance_mm=purge_allowance_mm)
    source = ToolpathSource.from_gcode(
        path, xy_mm=res.xy_mm, layer_height_mm=res.layer_height_mm,
        extrusion_width_mm=settings.get("extrusion_width_mm") or settings.get("nozzle_diameter_mm"),
        on_block=checker.feed if checker is not None else None, parser=parser)
    check_results: list[RuleResult] = checker.finish(parser) if checker is not None else []
    t_load = time.perf_counter() - t_start

    grid = LayerGrid.covering(source.bounds_mm, res.xy_mm, res.layer_height_mm, res.overlap_mm)
    inside = source.inside_mask if source.has_inside else None
    t_topo = time.perf_counter()
    from gatekeeper.topology.parallel import choose_workers

    topology = run_topology(source, grid, inside=inside, homology=homology, persistence=persistence,
                            progress=progress, workers=choose_workers(workers, grid))
    t_analysis = time.perf_counter() - t_topo

    filled = _mark_supported(topology.filled, source, grid)
    solid = _mark_supported(topology.solid, source, grid) if topology.solid is not None else None
    empty = topology.empty.model_copy(update={"inside_method": "toolpaths" if inside is not None else "point-cloud"})
    reference = ReferenceCheck(engine="toolpaths", applicable=False,
                               status="not applicable: G-code has no mesh to check")
    notes = _notes(settings, source, parser)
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
        reference=reference, verdict=Verdict(decision="release"),
        timings_s=Timings(load=t_load, analysis=t_analysis, total=time.perf_counter() - t_start),
    )
    if model_report is not None:
        cross = compare_with_model(model_report, report)
        report = report.model_copy(update={"reference": ReferenceCheck(
            engine="model vs toolpaths", applicable=True, manifold=model_report.reference.manifold,
            status="compared", genus=model_report.reference.genus,
            volume_mm3=model_report.reference.volume_mm3, agrees=cross.agrees,
            explanation="; ".join(cross.sentences) if cross.sentences else None)})
    report = report.model_copy(update={"verdict": _verdict(report, supports, check_results, default_verdict)})
    return AnalysisOutcome(report=report, topology=topology, model=model, source=source)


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
    z = source.z0_mm + (k + 0.5) * source.layer_height_mm
    return np.column_stack([seg[:, 2], seg[:, 3], z])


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


def _island_supported(isl: IslandInfo) -> bool:
    return bool(getattr(isl, "supported", False))


def _verdict(report: AnalysisReport, supports: bool | None, checks: list[RuleResult], default_verdict) -> Verdict:
    """default_verdict on the part's islands that no support reaches, plus the safety checks."""
    view = report.solid if report.solid is not None else report.filled
    reached = [i for i in view.island_nodes if _island_supported(i)]
    if not supports and reached:
        # judge as if the supported islands were not there, then say they are held up by support
        keep = [i for i in view.island_nodes if not _island_supported(i)]
        trimmed = view.model_copy(update={"island_nodes": keep, "islands": max(0, view.islands - len(reached))})
        key = "solid" if report.solid is not None else "filled"
        verdict = default_verdict(report.model_copy(update={key: trimmed}), supports=False)
        verdict.warnings.extend(
            f"a part starts in mid-air at layer {i.layer} (z {i.z_mm:.1f} mm) near x {i.x_mm:.1f}, y {i.y_mm:.1f}, "
            "held up by the job's support material" for i in reached)
    else:
        verdict = default_verdict(report, supports=bool(supports))
    reasons, warnings = list(verdict.reasons), list(verdict.warnings)
    for r in checks:
        if not r.passed:
            (reasons if r.severity == "hold" else warnings).append(r.sentence)
    if report.reference.applicable and report.reference.agrees is False and report.reference.explanation:
        if report.reference.explanation not in warnings:
            warnings.append(report.reference.explanation)
    return Verdict(decision="hold" if reasons else "release", reasons=reasons, warnings=warnings,
                   rules=list(verdict.rules) + list(checks), rule_files=list(verdict.rule_files))


def _notes(settings: dict, source, parser) -> list[str]:
    st = source.stats
    notes = []
    slicer = settings.get("slicer")
    if slicer:
        notes.append(f"sliced by {slicer}" + (f" for {settings['printer_model']}" if settings.get("printer_model") else ""))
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
                     f"snapped to {source.layer_height_mm:g} mm layers")
    if not source.has_inside:
        notes.append("no outer perimeter markers: inside/outside by the point-cloud criterion")
    elif st.open_outer_loops:
        notes.append(f"{st.open_outer_loops} outer perimeter path(s) did not return to their start (closed by a chord)")
    notes.append(f"grid z0 {source.z0_mm:.3f} mm (first layer at z {st.z_first_mm:.3f} mm)")
    return notes


# ---------------------------------------------------------------------------------------------
# Model vs toolpaths


@dataclass
class CrossCheck:
    """Where a model's analysis and its G-code's analysis agree (within the resolution)."""

    agrees: bool
    sentences: list[str] = field(default_factory=list)
    layers_compared: int = 0


def _per_layer(view: GraphSummary) -> list[tuple[float, int, int]]:
    return [(li.z_mm, len(li.components), sum(c.holes for c in li.components)) for li in view.layers]


def _count_words(n: int) -> str:
    words = ["no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine"]
    return words[n] if 0 <= n < len(words) else str(n)


def compare_with_model(model_report: AnalysisReport, toolpath_report: AnalysisReport | None) -> CrossCheck:
    """Do the model and its toolpaths have the same bodies, holes per component and watertightness?

    Parameters
    ----------
    model_report : AnalysisReport
        The model's analysis (gatekeeper.analysis.analyze_file on the STL/3MF...).
    toolpath_report : AnalysisReport
        The G-code's analysis. Both should use the same layer height (the G-code's).

    Returns
    -------
    CrossCheck
        `agrees` is False when the bodies, the watertightness, or the components / holes of a
        layer differ, within the resolution: the first and last layer of the shorter stack
        are not compared, and a toolpath layer that matches the model's layer above or below
        is a face on a layer boundary that the two stacks put on either side, not a
        difference. Each disagreement is a
        sentence, e.g. "layer 12: the model has one component, the toolpaths two — a gap the
        slicer left".

    Notes
    -----
    Layers are matched by z (nearest layer bottom within half a layer); the solid view (what
    a slicer fills) is compared. O(layers + components).
    """
    if toolpath_report is None:
        return CrossCheck(agrees=True)
    mv = model_report.solid or model_report.filled
    tv = toolpath_report.solid or toolpath_report.filled
    sentences: list[str] = []
    if mv.bodies != tv.bodies:
        sentences.append(f"the model has {_count_words(mv.bodies)} bod{'y' if mv.bodies == 1 else 'ies'}, "
                         f"the toolpaths {_count_words(tv.bodies)}")
    mw, tw = model_report.empty.watertight, toolpath_report.empty.watertight
    if mw is not None and tw is not None and mw != tw:
        sentences.append("the model is watertight but the toolpaths leak" if mw else
                         "the model leaks but the toolpaths are sealed (a gap narrower than a line closes in print)")
    ml, tl = _per_layer(mv), _per_layer(tv)
    dz = toolpath_report.resolution.layer_height_mm
    compared = 0
    per_layer: list[tuple[int, str]] = []  # (toolpath layer, what differs there)
    if ml and tl:
        mz = np.array([z for z, _, _ in ml])
        n = min(len(ml), len(tl))
        for j in range(1, n - 1):
            z, t_comp, t_holes = tl[j]
            i = int(np.argmin(np.abs(mz - z)))
            if abs(mz[i] - z) > dz / 2 + 1e-6 or i in (0, len(ml) - 1):
                continue
            compared += 1
            _, m_comp, m_holes = ml[i]
            if (m_comp, m_holes) != (t_comp, t_holes) and any(
                    0 <= i + d < len(ml) and ml[i + d][1:] == (t_comp, t_holes) for d in (-1, 1)):
                # the toolpaths look like the model one layer up or down: a face of the part lies
                # on this layer boundary, and the two stacks put it on either side (within dz)
                continue
            if m_comp != t_comp:
                why = "a gap the slicer left" if t_comp > m_comp else "toolpaths that join what the model keeps apart"
                per_layer.append((j, f"the model has {_count_words(m_comp)} component{'s' if m_comp != 1 else ''}, "
                                     f"the toolpaths {_count_words(t_comp) if t_comp else 'none'} — {why}"))
            elif m_holes != t_holes:
                per_layer.append((j, f"the model has {_count_words(m_holes)} hole{'s' if m_holes != 1 else ''}, "
                                     f"the toolpaths {_count_words(t_holes) if t_holes else 'none'}"))
    # consecutive layers that differ the same way make one sentence ("layers 3-17: ...")
    runs: list[list] = []
    for j, text in per_layer:
        if runs and runs[-1][2] == text and runs[-1][1] == j - 1:
            runs[-1][1] = j
        else:
            runs.append([j, j, text])
    for first, last, text in runs:
        sentences.append(f"layer {first}: {text}" if first == last else f"layers {first}-{last}: {text}")
    limit = 5
    if len(sentences) > limit:
        extra = len(sentences) - limit
        sentences = sentences[:limit] + [f"and {extra} more difference{'s' if extra != 1 else ''}"]
    return CrossCheck(agrees=not sentences, sentences=sentences, layers_compared=compared)
