"""What each rule check measures on an AnalysisReport: one small function per check, in `MEASURES`.

The way the simulator has one handler per G-code: `gatekeeper.rules` validates and merges the
rule files, then calls ``MEASURES[rule.check](report, rule)`` for each rule. To add a check,
add its spec to `rules.CHECKS` and its function here (the import checks the two tables agree).
Vocabulary (docs/topology.md): a *hole* is H1 of one layer component, a *cycle* a loop of the
Mapper graph. May import: results, and the standard library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from gatekeeper.results import AnalysisReport, ComponentInfo, GraphSummary

if TYPE_CHECKING:
    from gatekeeper.rules import Rule

__all__ = ["Measure", "MEASURES", "measure", "expectation"]


@dataclass
class Measure:
    measured: str | int | float | bool | None
    passed: bool | None  # None = could not be measured
    sentence: str
    supported: bool = False  # a failure that support material already answers (G-code islands)


_MAX_LISTED = 3  # islands spelled out one by one in a sentence


def _leak_sentence(empty) -> str:
    """Where inside air first reaches the outside, and how many places and layers leak."""
    leaks = empty.leaks
    if not leaks:
        return "air inside the model reaches the outside air: the print is not watertight"
    first = min(leaks, key=lambda leak: (leak.layer, leak.y_mm, leak.x_mm))
    sentence = (f"air inside reaches the outside at layer {first.layer} (z {first.z_mm:.1f} mm) "
                f"near x {first.x_mm:.1f}, y {first.y_mm:.1f}")
    layers = sorted({leak.layer for leak in leaks})
    if len(leaks) > 1:
        span = f"layer {layers[0]}" if len(layers) == 1 else f"layers {layers[0]}-{layers[-1]}"
        sentence += f"; the wall is open at {len(leaks)} places in {span}"
    return sentence


def _island_sentences(view: GraphSummary, supported: bool) -> list[str]:
    """One clause per island (the first _MAX_LISTED), then how many more start in mid-air."""
    islands = view.island_nodes  # an IslandTable sorts its columns (a resin job has 10^5 islands), a list itself
    islands = islands.sorted_by("layer", "component") if hasattr(islands, "sorted_by") else \
        sorted(islands, key=lambda i: (i.layer, i.component))
    below = ", held up by the job's support material" if supported else " with nothing below it to stand on"
    clauses = [f"a part starts in mid-air at layer {i.layer} (z {i.z_mm:.1f} mm) near x {i.x_mm:.1f}, "
               f"y {i.y_mm:.1f}{below}" for i in islands[:_MAX_LISTED]]
    total = max(view.islands, len(islands))
    if total > len(clauses):
        if clauses:
            more = total - len(clauses)
            clauses.append(f"{more} more part{'s start' if more != 1 else ' starts'} in mid-air")
        else:
            clauses.append(f"{total} part{'s' if total != 1 else ''} start{'' if total != 1 else 's'} in mid-air")
    return clauses


def expectation(rule: "Rule") -> str:
    check = rule.check
    if check == "watertight":
        return "watertight"
    if check == "manifold":
        return "a closed manifold mesh"
    if check == "build_volume":
        return "fits the build volume" + (f" with {rule.margin_mm:g} mm to spare" if rule.margin_mm else "")
    if check == "same_model":
        return (f"the G-code's footprint overlaps the aligned model's (intersection over union >= {rule.min_iou:g}) "
                f"on at least {rule.min_share:.0%} of its layers")
    if check == "min_hole_size":
        area = rule.min_area_mm2
        return f"every hole at least {area:.3g} mm^2 (a {2 * math.sqrt(area / math.pi):.3g} mm circle)"
    lo, hi = rule.lo, rule.hi
    if lo is not None and hi is not None and lo > hi:
        return f"impossible (merged rules ask for at least {lo} and at most {hi})"
    if lo is not None and lo == hi:
        return f"exactly {lo}"
    if lo is not None and hi is not None:
        return f"between {lo} and {hi}"
    if hi is not None:
        return f"at most {hi}"
    return f"at least {lo}"


def _within(rule: "Rule", value: int) -> bool:
    return (rule.lo is None or value >= rule.lo) and (rule.hi is None or value <= rule.hi)


def _graph(report: AnalysisReport, rule: "Rule") -> tuple[GraphSummary, str]:
    if rule.view == "shell" or report.solid is None:
        label = "filled shell" if rule.view == "shell" else "filled shell (no solid view in this report)"
        return report.filled, label
    return report.solid, "printed solid"


def _layer_selection(report: AnalysisReport, rule: "Rule") -> tuple[list[int], str]:
    """Layer indices a z range selects (layer centre inside [lo, hi] mm), and their description."""
    dz = report.resolution.layer_height_mm
    if rule.layers is not None:
        first, last = rule.layers
        chosen = [i for i in range(report.layers) if first <= i <= last]
        where = f"layers {first}-{last}"
    elif rule.z_mm is not None:
        lo, hi = rule.z_mm
        eps = 1e-9 * max(1.0, hi)
        chosen = [i for i in range(report.layers) if lo - eps <= (i + 0.5) * dz <= hi + eps]
        where = f"z {lo:g}-{hi:g} mm"
    else:
        chosen = list(range(report.layers))
        where = ""
    return chosen, where


def _layer_components(graph: GraphSummary) -> dict[int, list[ComponentInfo]]:
    return {layer.index: layer.components for layer in graph.layers}


def _span(values: list[int]) -> int | str:
    lo, hi = min(values), max(values)
    return lo if lo == hi else f"{lo}-{hi}"


def _no_layers(graph: GraphSummary, report: AnalysisReport) -> bool:
    return not graph.layers and graph.nodes > 0


def _watertight(report: AnalysisReport, rule: "Rule") -> Measure:
    tight = report.empty.watertight
    if tight is None:
        return Measure(None, None, "watertightness could not be decided: a bare point cloud has no inside, "
                       "no air is enclosed, and its walls are only a cell or two thick at this resolution")
    if tight:
        return Measure(True, True, "The print is watertight: no inside air reaches the outside air.")
    return Measure(False, False, _leak_sentence(report.empty))


def _manifold(report: AnalysisReport, rule: "Rule") -> Measure:
    ref = report.reference
    if not ref.applicable or ref.manifold is None:
        return Measure(None, None, f"The mesh check does not apply ({ref.status}): there is no mesh to test.")
    if ref.manifold:
        genus = f", genus {ref.genus}" if ref.genus is not None else ""
        return Measure(True, True, f"{ref.engine} finds a closed manifold mesh{genus}.")
    return Measure(False, False, f"{ref.engine} rejects the mesh: {ref.status}.")


def _enclosed_voids(report: AnalysisReport, rule: "Rule") -> Measure:
    voids = report.empty.enclosed_voids
    ok = _within(rule, voids)
    sentence = (f"{voids} sealed cavit{'y' if voids == 1 else 'ies'} inside the part (air enclosed by the print "
                "but outside the model; resin would be trapped there)")
    return Measure(voids, ok, sentence + ("" if ok or rule.hi == 0 else f" (expected {expectation(rule)})"))


def _build_volume(report: AnalysisReport, rule: "Rule") -> Measure:
    volume = report.resolution.build_volume_mm
    (x0, y0, z0), (x1, y1, z1) = report.model.bounds_mm
    size = [x1 - x0, y1 - y0, z1 - z0]
    measured = " x ".join(f"{s:.1f}" for s in size) + " mm"
    if not volume:
        return Measure(measured, None, "No build volume is known (no profile, printer or CLI value).")
    margin = rule.margin_mm or 0.0
    too_big = [axis for axis, s, v in zip("xyz", size, volume) if s + 2 * margin * (axis != "z") > v + 1e-9]
    vol = " x ".join(f"{v:g}" for v in volume) + " mm"
    if too_big:
        return Measure(measured, False, f"The model ({measured}) does not fit the build volume ({vol}) "
                       f"along {', '.join(too_big)}.")
    return Measure(measured, True, f"The model ({measured}) fits the build volume ({vol}).")


def _bodies(report: AnalysisReport, rule: "Rule") -> Measure:
    graph, view = _graph(report, rule)
    ok = _within(rule, graph.bodies)
    return Measure(graph.bodies, ok, f"The {view} has {graph.bodies} separate bod{'y' if graph.bodies == 1 else 'ies'} "
                   f"(expected {expectation(rule)}).")


def _cycles(report: AnalysisReport, rule: "Rule") -> Measure:
    graph, view = _graph(report, rule)
    ok = _within(rule, graph.cycles)
    return Measure(graph.cycles, ok, f"The Mapper graph of the {view} has {graph.cycles} cycle(s), "
                   f"places where the part splits and rejoins (expected {expectation(rule)}).")


def _islands(report: AnalysisReport, rule: "Rule") -> Measure:
    graph, view = _graph(report, rule)
    ok = _within(rule, graph.islands)
    if ok:
        return Measure(graph.islands, ok, f"The {view} has {graph.islands} island(s) starting in mid-air "
                       f"(expected {expectation(rule)}).")
    # G-code jobs know whether support material lies below each island
    supported = bool(graph.island_nodes) and all(i.supported is True for i in graph.island_nodes)
    sentence = "; ".join(_island_sentences(graph, supported))
    return Measure(graph.islands, ok, sentence + ("" if rule.hi == 0 else f" (expected {expectation(rule)})"),
                   supported=supported)


@dataclass
class _Layers:
    """What a per-layer check reads: the view, the chosen layers and their components."""

    graph: GraphSummary
    view: str
    chosen: list[int]
    within: str  # " in z 0.4-1.6 mm", "" for the whole model
    per_layer: dict[int, list[ComponentInfo]]
    dz: float

    def components(self, rule: "Rule") -> list[tuple[int, ComponentInfo]]:
        comps = []
        for i in self.chosen:
            layer_comps = self.per_layer.get(i, [])
            if rule.component == "largest" and layer_comps:
                layer_comps = [max(layer_comps, key=lambda c: c.cells)]
            comps += [(i, c) for c in layer_comps]
        return comps


def _per_layer(check: Callable[[_Layers, "Rule"], Measure]) -> Callable[[AnalysisReport, "Rule"], Measure]:
    """A per-layer check, given the layers its rule selects (or "cannot be checked" without layers)."""

    def measure_layers(report: AnalysisReport, rule: "Rule") -> Measure:
        graph, view = _graph(report, rule)
        if _no_layers(graph, report):
            return Measure(None, None, f"The report holds no per-layer components of the {view}, so this rule "
                           "cannot be checked.")
        chosen, where = _layer_selection(report, rule)
        return check(_Layers(graph, view, chosen, f" in {where}" if where else "", _layer_components(graph),
                             report.resolution.layer_height_mm), rule)

    return measure_layers


def _counted(rule: "Rule", items: list, count: Callable, none: str, failed: Callable, passed: str) -> Measure:
    """A count per item ([(layer, x)], `count(x)`) within the rule's bounds: the first failure named."""
    if not items:
        return Measure(None, False, none)
    values = [count(x) for _, x in items]
    bad = [(i, x) for i, x in items if not _within(rule, count(x))]
    if bad:
        return Measure(_span(values), False, failed(*bad[0], len(bad), len(items)))
    return Measure(_span(values), True, passed)


@_per_layer
def _components_per_layer(layers: _Layers, rule: "Rule") -> Measure:
    expected, within, dz, view = expectation(rule), layers.within, layers.dz, layers.view
    items = [(i, len(layers.per_layer.get(i, []))) for i in layers.chosen]
    return _counted(rule, items, lambda n: n, f"No layer of the model lies{within}.",
                    lambda i, n, bad, total: f"Layer {i} (z {i * dz:.2f} mm) of the {view} has {n} component(s), "
                                             f"expected {expected}; {bad} of {total} layers{within} fail.",
                    f"Every layer{within} of the {view} has {expected} component(s).")


@_per_layer
def _holes_per_component(layers: _Layers, rule: "Rule") -> Measure:
    expected, within, dz, view = expectation(rule), layers.within, layers.dz, layers.view
    which = "the largest component of each layer" if rule.component == "largest" else "every component"
    return _counted(rule, layers.components(rule), lambda c: c.holes, f"The {view} has no component{within}.",
                    lambda i, c, bad, total: f"Component {c.id} of layer {i} (z {i * dz:.2f} mm) in the {view} has "
                                             f"{c.holes} hole(s), expected {expected}; {bad} of {total} "
                                             f"components{within} fail.",
                    f"{which.capitalize()}{within} of the {view} has {expected} hole(s).")


@_per_layer
def _min_hole_size(layers: _Layers, rule: "Rule") -> Measure:
    within, dz = layers.within, layers.dz
    with_holes = [(i, c) for i, c in layers.components(rule) if c.holes > 0]
    if any(c.hole_sizes is None for _, c in with_holes):
        return Measure(None, None, "Hole sizes were not measured (run the analysis with persistence).")
    sizes = [(h.area_mm2, i, h) for i, c in with_holes for h in c.hole_sizes]
    if not sizes:
        return Measure(None, True, f"The {layers.view} has no hole{within}.")
    area, i, hole = min(sizes, key=lambda s: s[0])
    small = [s for s in sizes if s[0] < rule.min_area_mm2]
    if small:
        return Measure(round(area, 4), False, f"A hole of {area:.3g} mm^2 in layer {i} (z {i * dz:.2f} mm) at "
                       f"x {hole.centroid_mm[0]:.1f}, y {hole.centroid_mm[1]:.1f} mm is smaller than "
                       f"{rule.min_area_mm2:.3g} mm^2; {len(small)} of {len(sizes)} holes are.")
    return Measure(round(area, 4), True, f"The smallest hole{within} is {area:.3g} mm^2, at least "
                   f"{rule.min_area_mm2:.3g} mm^2.")


def _overlapping(copy, rule: "Rule") -> tuple[int, int]:
    """(layers whose footprint IoU reaches rule.min_iou, layers compared) of one copy."""
    return sum(v >= rule.min_iou for v in copy.iou), len(copy.iou)


def _same_model(report: AnalysisReport, rule: "Rule") -> Measure:
    cross = report.cross_check
    if cross is None:
        return Measure(None, True, "The job has no model beside its G-code: nothing to compare.")
    if not cross.copies:
        return Measure(None, None, f"The model and the G-code could not be compared: {cross.status}.")
    worst = min(cross.copies, key=lambda c: _overlapping(c, rule)[0] / max(1, _overlapping(c, rule)[1]))
    hits, total = _overlapping(worst, rule)
    share = hits / total if total else 0.0
    placed = (f"turned {worst.turn_deg} degrees, " if worst.turn_deg else "") + \
        (f"scaled x{worst.scale:.3g}, " if abs(worst.scale - 1) > 1e-6 else "")
    where = f"{placed}centred at x {worst.x_mm:.1f}, y {worst.y_mm:.1f}"
    copies = f"{len(cross.copies)} copies" if len(cross.copies) > 1 else "the copy"
    if share >= rule.min_share:
        return Measure(round(share, 3), True, f"The G-code is of this model: {copies} ({where} for the worst) "
                       f"overlap the model on {hits} of {total} layers.")
    return Measure(round(share, 3), False, f"not this model: the G-code's footprint overlaps the model ({where}) "
                   f"on {hits} of {total} layers (intersection over union >= {rule.min_iou:g}; at least "
                   f"{rule.min_share:.0%} needed): the G-code is of another model, or of this one changed")


# check name (as in a rule file) -> what it measures; the keys are rules.CHECKS' keys
MEASURES: dict[str, Callable[[AnalysisReport, "Rule"], Measure]] = {
    "watertight": _watertight,
    "bodies": _bodies,
    "islands": _islands,
    "holes_per_component": _holes_per_component,
    "components_per_layer": _components_per_layer,
    "cycles": _cycles,
    "enclosed_voids": _enclosed_voids,
    "manifold": _manifold,
    "build_volume": _build_volume,
    "min_hole_size": _min_hole_size,
    "same_model": _same_model,
}


def measure(report: AnalysisReport, rule: "Rule") -> Measure:
    """The value, pass/fail (None: unmeasurable) and sentence of one rule on one report."""
    return MEASURES[rule.check](report, rule)
