"""A pair's model against its G-code: align, compare each copy layer by layer, say what differs.

    align (scale, quarter turns, position, copies) -> per layer and copy: footprint IoU,
    components and holes -> sentences a user can act on

The verdict is not made here: the rule ``same_model`` (rules/default.toml, gatekeeper.rule_checks)
reads the copies' IoU; the sentences become the verdict's warnings. May import: results,
models, topology, crosscheck (never judge, rules, profile).
"""

from __future__ import annotations

import numpy as np

from gatekeeper.crosscheck.align import align
from gatekeeper.crosscheck.compare import Event, layer_counts, layer_events
from gatekeeper.crosscheck.footprint import GcodeFootprint, ModelFootprint, Placement, Window, iou
from gatekeeper.results import AnalysisOutcome, AnalysisReport, CrossCheckReport, PairedCopy

__all__ = ["cross_check", "MAX_SENTENCES", "NEAR_MM"]

MAX_SENTENCES = 8
NEAR_MM = 2.0  # differences (or islands) this close, on consecutive layers, are one


def cross_check(model: AnalysisOutcome, gcode: AnalysisOutcome) -> CrossCheckReport:
    """Align the model of a pair to its G-code's toolpaths and compare them.

    Parameters
    ----------
    model : AnalysisOutcome
        The model's analysis (a mesh: its placed vertices and faces are read).
    gcode : AnalysisOutcome
        The G-code's analysis (its ToolpathSource and grid are read).

    Returns
    -------
    CrossCheckReport
        One PairedCopy per copy found, with its footprint IoU per G-code layer that holds
        material in either; `sentences` name each disagreement (layer, place, width);
        `agrees` None with the reason in `status` when nothing could be compared.
    """
    path = model.report.model.path
    faces = getattr(model.model, "faces", None)
    if gcode.topology is None or model.topology is None:
        return CrossCheckReport(model_path=path, status="one of the two analyses stopped before any layer")
    if faces is None or not len(faces):
        return CrossCheckReport(model_path=path, status="the model is a bare point cloud: it has no cross-sections")
    grid, printed = gcode.topology.grid, GcodeFootprint(gcode.source, gcode.topology)
    footprint = ModelFootprint(model.model.vertices, faces, grid.xy_mm)
    (_, _, z0), (_, _, z1) = gcode.report.model.bounds_mm
    found = align(footprint, printed, z1 - z0)
    copies, events = [], []
    for place, window in zip(found.copies, found.windows):
        values, differences = _compare_copy(footprint, printed, place, window)
        copies.append(PairedCopy(x_mm=round(place.at[0], 2), y_mm=round(place.at[1], 2), turn_deg=90 * place.turns,
                                 scale=round(place.scale, 5), iou=values))
        events += differences
    sentences = [f"the G-code has a part at x {(b[0] + b[2]) / 2:.1f}, y {(b[1] + b[3]) / 2:.1f} "
                 f"({b[2] - b[0]:.1f} x {b[3] - b[1]:.1f} mm) that the model does not: supports, or another model?"
                 for b in found.extra_parts]
    sentences += _sealing(model.report, gcode.report)
    sentences += _islands(model.report, gcode.report, found.copies, grid)
    sentences += _event_sentences(events, grid)
    if len(sentences) > MAX_SENTENCES:
        more = len(sentences) - MAX_SENTENCES
        sentences = sentences[:MAX_SENTENCES] + [f"and {more} more difference{'s' if more != 1 else ''}"]
    return CrossCheckReport(
        model_path=path, copies=copies, extra_parts_mm=[[round((b[0] + b[2]) / 2, 2), round((b[1] + b[3]) / 2, 2)]
                                                        for b in found.extra_parts],
        layers_compared=sum(len(c.iou) for c in copies), agrees=not sentences if copies else None,
        status="compared" if copies else "the G-code has no part to align the model with", sentences=sentences)


def _compare_copy(footprint: ModelFootprint, printed: GcodeFootprint, place: Placement, window: Window):
    """(IoU per layer with material, the layers' differences) of one copy."""
    grid = printed.grid
    values, counts = [], []
    n, dz = grid.n_layers, grid.layer_height_mm
    # a model taller than the print (by more than half a layer) has layers the G-code never
    # reaches: they count, as misses
    printed_top = grid.layer_bottom(n)
    above = int(np.floor(((footprint.hi[2] - footprint.lo[2]) * place.scale - printed_top) / dz - 0.5))
    z_of = lambda k: grid.layer_centre(k) if k < n else printed_top + (k - n + 0.5) * dz  # noqa: E731
    for k in range(n + max(0, above)):
        g = printed.mask(k, window)
        m = footprint.mask(place, grid, z_of(k), window)
        v = iou(g, m)
        if v is not None:
            values.append(round(v, 3))
        counts.append((layer_counts(m), layer_counts(g)))
    events = []
    x_of = lambda col: grid.x0 + (window.col0 + col + 0.5) * grid.xy_mm  # noqa: E731
    y_of = lambda row: grid.y0 + (window.row0 + row + 0.5) * grid.xy_mm  # noqa: E731
    for k in range(1, len(counts) - 1):
        # a face of the part on a layer boundary lands on either side of it in the two stacks:
        # a layer that matches the model one layer up or down is not a difference
        if counts[k][1] in (counts[k - 1][0], counts[k][0], counts[k + 1][0]):
            continue
        g = printed.mask(k, window)
        m = footprint.mask(place, grid, z_of(k), window)
        events += layer_events(m, g, k, x_of, y_of, grid.xy_mm)
    return values, events


_WORDS = {
    "closed_gap": "the slicer closed a {size:.1f} mm gap of the mesh at {where}: the two sides print joined",
    "split": "the G-code leaves a {size:.1f} mm gap at {where} where the model is one piece "
             "(a wall thinner than the nozzle's line?)",
    "closed_hole": "the slicer closed a {size:.1f} mm hole of the mesh at {where}",
    "new_hole": "the G-code has a {size:.1f} mm hole at {where} that the model does not",
    "extra": "the G-code has a part at {where} that the model does not: supports, or another model?",
    "missing": "the model has a part at {where} that the G-code does not print (thinner than a line, "
               "or left out by the slicer?)",
}


def _event_sentences(events: list[Event], grid) -> list[str]:
    """Consecutive layers that differ the same way, at the same place, make one sentence."""
    runs: list[list] = []  # [first layer, last layer, event]
    for ev in sorted(events, key=lambda e: (e.kind, e.layer, e.x_mm, e.y_mm)):
        for run in runs:
            last = run[2]
            if last.kind == ev.kind and run[1] in (ev.layer - 1, ev.layer) and \
                    abs(last.x_mm - ev.x_mm) <= NEAR_MM and abs(last.y_mm - ev.y_mm) <= NEAR_MM:
                run[1] = ev.layer
                break
        else:
            runs.append([ev.layer, ev.layer, ev])
    out = []
    for first, last, ev in sorted(runs, key=lambda r: r[0]):
        span = f"layer {first}" if first == last else f"layers {first}-{last}"
        where = f"{span} (z {grid.layer_bottom(first):.2f} mm) near x {ev.x_mm:.1f}, y {ev.y_mm:.1f}"
        out.append(_WORDS[ev.kind].format(size=ev.size_mm, where=where))
    return out


def _sealing(model: AnalysisReport, gcode: AnalysisReport) -> list[str]:
    mw, gw = model.empty.watertight, gcode.empty.watertight
    if mw is None or gw is None or mw == gw:
        return []
    if mw:
        leak = min(gcode.empty.leaks, key=lambda lk: lk.layer, default=None)
        where = f" at layer {leak.layer} near x {leak.x_mm:.1f}, y {leak.y_mm:.1f}" if leak else ""
        return [f"the model is watertight but the G-code leaks{where}: a wall the slicer left open"]
    return ["the model leaks but the G-code is sealed: the slicer closed the mesh's opening"]


def _islands(model: AnalysisReport, gcode: AnalysisReport, copies: list[Placement], grid) -> list[str]:
    """G-code islands no model island explains (each copy's islands placed on the bed)."""
    placed = []
    for place in copies:
        for isl in (model.solid or model.filled).island_nodes:
            x, y = place.to_bed(isl.x_mm, isl.y_mm)
            placed.append((x, y, isl.z_mm * place.scale))
    out = []
    tol_z = 2 * grid.layer_height_mm
    for isl in (gcode.solid or gcode.filled).island_nodes:
        if not any(abs(x - isl.x_mm) <= NEAR_MM and abs(y - isl.y_mm) <= NEAR_MM and abs(z - isl.z_mm) <= tol_z + 1e-6
                   for x, y, z in placed):
            out.append(f"the G-code starts a part in mid-air at layer {isl.layer} (z {isl.z_mm:.2f} mm) near "
                       f"x {isl.x_mm:.1f}, y {isl.y_mm:.1f} where the model does not")
    return out
