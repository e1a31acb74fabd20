"""`gatekeeper analyze MODEL`: analyse one model or G-code file, print the verdict, exit 0 release / 1 hold.

Startup cost matters on a print host: this module imports only argparse-level things at the
top; numpy, the topology stack, the loaders and manifold3d are imported by `run`, and only
the parts the run needs (gatekeeper.analysis defers its own imports the same way).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from gatekeeper.commands.progress import ProgressBar
from gatekeeper.errors import GatekeeperError

__all__ = ["add_arguments", "run", "ProgressBar", "format_summary"]

EXIT_RELEASE, EXIT_HOLD = 0, 1


def _positive_mm(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive length in mm, not {text}")
    return value


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL",
                        help="STL/OBJ/PLY/OFF/3MF/.xyz model (optionally .gz), or a G-code file")
    parser.add_argument("--gcode", metavar="FILE",
                        help="the model's G-code: judge the pair as the daemon does (the G-code decides; docs/pairs.md)")
    res = parser.add_argument_group("resolution (default: a profile's values, else 0.2 mm layers, 0.4 mm xy)")
    res.add_argument("--profile", metavar="NAME|PATH", help="printer profile (profiles/*.toml) or a TOML file")
    res.add_argument("--layer-height", type=_positive_mm, metavar="MM", help="layer height dz")
    res.add_argument("--xy-resolution", type=_positive_mm, metavar="MM", help="xy cell size r (nozzle / pixel)")
    res.add_argument("--overlap", type=_positive_mm, metavar="MM",
                     help="slice overlap o, 0 < o < layer height (default min(0.5, layer height / 2))")
    geo = parser.add_argument_group("model")
    geo.add_argument("--units", choices=["mm", "cm", "m", "inch"], default="mm", help="units of the file (default mm)")
    geo.add_argument("--up", choices=["x", "y", "z"], default="z", help="the file's up axis (default z; scans are often y)")
    geo.add_argument("--scale-to-height", type=_positive_mm, metavar="MM", help="scale the model to this height")
    geo.add_argument("--points-only", action="store_true",
                     help="analyse the vertices alone as a point cloud (no densification, as the paper's raw dragon)")
    ana = parser.add_argument_group("analysis")
    ana.add_argument("--homology", choices=["euler", "ripser"], default="euler",
                     help="holes per layer component: linear-time Euler numbers (default) or Ripser, the paper's way")
    ana.add_argument("--persistence", action="store_true", help="add each hole's size (and Ripser's birth/death)")
    ana.add_argument("--supports", action="store_true", help="printed with supports: islands only warn")
    ana.add_argument("--workers", type=_workers, metavar="N",
                     help="processes for the layers (default: one per core, at most 4, for a big model; "
                          "1: this process only); the result is the same")
    ana.add_argument("--rules", metavar="FILE", action="append", default=[],
                     help="rule file (TOML) deciding the verdict; may be repeated")
    out = parser.add_argument_group("output")
    out.add_argument("--json", action="store_true", help="print the AnalysisReport as JSON (schema gatekeeper.analysis/1)")
    out.add_argument("--graph", metavar="FILE", help="write the filled and empty Mapper graphs as node-link JSON")
    out.add_argument("--report", metavar="OUT.html", help="write a self-contained HTML report")
    out.add_argument("--png", metavar="OUT.png", help="write a PNG picture of the layers and graphs")
    out.add_argument("--quiet", "-q", action="store_true", help="no progress bar; print only the verdict line")


def run(args: argparse.Namespace) -> int:
    """Judge ``args.model`` and return 0 (release) or 1 (hold); GatekeeperError -> exit 2 in cli.py."""
    from gatekeeper.analysis import GCODE_SUFFIXES
    from gatekeeper.judge import judge_job

    options = _options(args)
    options.progress = None if args.quiet else ProgressBar.for_stderr()
    is_gcode = Path(args.model).suffix.lower() in GCODE_SUFFIXES
    if args.gcode and is_gcode:
        from gatekeeper.errors import ModelError

        raise ModelError("--gcode pairs a model with its G-code, and this file is G-code already", args.model)
    model, gcode = (None, args.model) if is_gcode else (args.model, args.gcode)
    try:
        outcome = judge_job(model, gcode, options)
    finally:
        if options.progress is not None:
            options.progress.close()

    if args.graph:
        _write_graphs(outcome, Path(args.graph))
    if args.report:
        _call_writer("gatekeeper.report.html", "write_html", outcome, args.report)
    if args.png:
        _call_writer("gatekeeper.report.png", "write_png", outcome, args.png)

    report = outcome.report
    if args.json:
        _print_json(report)
    elif args.quiet:
        print(_verdict_line(report))
    else:
        sys.stdout.write(format_summary(report))
    return EXIT_RELEASE if report.verdict.decision == "release" else EXIT_HOLD


# --------------------------------------------------------------------------- resolution


def _print_json(report) -> None:
    """The report's JSON and a newline on stdout, streamed where stdout has bytes underneath
    (a resin job's JSON is hundreds of MB: as one string it was most of the process's peak)."""
    out = getattr(sys.stdout, "buffer", None)
    if out is None:  # a text-only stdout (redirected to a StringIO)
        sys.stdout.write(report.to_json(indent=2) + "\n")
        return
    sys.stdout.flush()
    report.write_json(out, indent=2)
    out.write(b"\n")
    out.flush()


def _options(args: argparse.Namespace):
    """The JudgeOptions of the command line: CLI resolution values over the profile's over the defaults."""
    from gatekeeper.judge import JudgeOptions
    from gatekeeper.profile import load_profile

    cli = {"layer_height_mm": args.layer_height, "xy_mm": args.xy_resolution, "overlap_mm": args.overlap}
    return JudgeOptions(
        profile=load_profile(args.profile) if args.profile else None,
        cli={k: v for k, v in cli.items() if v is not None}, rules=[Path(p) for p in args.rules],
        supports=args.supports, homology=args.homology, persistence=args.persistence, units=args.units,
        up=args.up, scale_to_height_mm=args.scale_to_height, points_only=args.points_only, workers=args.workers)


# --------------------------------------------------------------------------- outputs


def _pair_lines(report) -> list[str]:
    """A pair's model verdict and cross-check, as `format_summary` lines (none for a single file)."""
    pm, cc = report.paired_model, report.cross_check
    if pm is None:
        return []
    lines = [f"model alone  {pm.verdict.decision.upper()} ({pm.model.path})"]
    if cc is not None:
        agrees = {True: "agree", False: "DISAGREE", None: "not compared"}[cc.agrees]
        lines.append(f"cross-check  {agrees}: {len(cc.copies)} cop{'y' if len(cc.copies) == 1 else 'ies'} of the model "
                     f"on the plate, {cc.layers_compared} layers compared ({cc.status})")
        lines.extend(f"  {sentence}" for sentence in cc.sentences)
    return lines


def _call_writer(module_name: str, function: str, outcome, path: str) -> None:
    import importlib  # the writer is imported only when its output is asked for

    module = importlib.import_module(module_name)
    getattr(module, function)(outcome, Path(path))  # a job held on its extent (no topology) gets a verdict page


def _json_default(value: Any):
    """JSON for what networkx attributes hold: numpy scalars/arrays, tuples, pydantic models."""
    if hasattr(value, "model_dump"):
        return value.model_dump()
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def _node_link(graph) -> dict:
    """networkx node-link data with the edge list under "links" (the d3 / networkx < 3.4 key)."""
    from networkx.readwrite import json_graph

    try:
        return json_graph.node_link_data(graph, edges="links")
    except TypeError:  # networkx < 3.4 has no `edges` keyword and uses "links" already
        return json_graph.node_link_data(graph)


def _write_graphs(outcome, path: Path) -> None:
    """Both Mapper graphs (filled shell and empty space, plus the printed solid) as node-link JSON."""
    topo = outcome.topology
    if topo is None:  # held on its extent before any layer was made: the graphs are empty
        import networkx as nx

        filled = solid = empty = nx.Graph()
    else:
        filled, solid, empty = topo.filled_graph, getattr(topo, "solid_graph", None), topo.empty_graph
    doc = {
        "schema": "gatekeeper.graphs/1",
        "model": outcome.report.model.path,
        "filled": _node_link(filled),
        "empty": _node_link(empty),
    }
    if solid is not None:
        doc["solid"] = _node_link(solid)
    try:
        path.write_text(json.dumps(doc, default=_json_default))
    except OSError as exc:
        raise GatekeeperError(f"cannot write the graph file: {exc.strerror or exc}", path) from None


def _verdict_line(report) -> str:
    verdict = report.verdict
    line = f"{verdict.decision.upper()}: {report.model.path}"
    if verdict.reasons:
        line += " - " + "; ".join(verdict.reasons)
    return line


def _plural(n: int, word: str, plural: str | None = None) -> str:
    return f"{n:,} {word if n == 1 else (plural or word + 's')}"


def _holes_by_layer_range(summary, max_ranges: int = 8) -> str:
    """'layers 0-3: 0, layers 4-9: 1, ...': total holes per layer, runs of equal counts joined."""
    if not summary.layers:
        return "-"
    per_layer = [(info.index, sum(c.holes for c in info.components)) for info in summary.layers]
    runs: list[list[int]] = []  # [first, last, holes]
    for index, holes in per_layer:
        if runs and runs[-1][2] == holes and runs[-1][1] == index - 1:
            runs[-1][1] = index
        else:
            runs.append([index, index, holes])
    parts = [(f"layer {a}" if a == b else f"layers {a}-{b}") + f": {h}" for a, b, h in runs[:max_ranges]]
    if len(runs) > max_ranges:
        parts.append(f"... ({len(runs) - max_ranges} more ranges, see --json)")
    return ", ".join(parts)


def _graph_line(summary) -> str:
    return (f"{_plural(summary.bodies, 'body', 'bodies')}, {_plural(summary.cycles, 'cycle')}, "
            f"{_plural(summary.holes, 'hole')}, {_plural(summary.islands, 'island')}, "
            f"up to {summary.max_components_per_layer} per layer ({summary.nodes} nodes, {summary.edges} edges)")


def format_summary(report) -> str:
    """The human summary of an AnalysisReport (what `gatekeeper analyze` prints without --json)."""
    m, r, e, ref, v = report.model, report.resolution, report.empty, report.reference, report.verdict
    size = [b - a for a, b in zip(*m.bounds_mm)]
    if m.faces:
        kind = f"{m.faces:,} faces, {m.vertices:,} vertices"
    else:
        kind = "toolpaths" if "gcode" in m.format else "point cloud"
    sources = r.sources or {}

    def src(field: str) -> str:
        return f" ({sources[field]})" if field in sources else ""

    lines = [
        f"model        {m.path}",
        f"             {m.format}, {kind}, {m.points:,} points analysed, "
        f"{size[0]:.1f} x {size[1]:.1f} x {size[2]:.1f} mm" + (", densified" if m.densified else ""),
        *([f"             {'; '.join(m.notes)}"] if m.notes else []),
        f"resolution   layer {r.layer_height_mm:g} mm{src('layer_height_mm')}, xy {r.xy_mm:g} mm{src('xy_mm')}, "
        f"overlap {r.overlap_mm:g} mm{src('overlap_mm')}"
        + (f", build volume {' x '.join(f'{x:g}' for x in r.build_volume_mm)} mm{src('build_volume_mm')}"
           if r.build_volume_mm else ""),
        f"layers       {report.layers}  (homology: {report.homology})",
    ]
    if report.layers:
        if report.solid is not None:
            lines.append(f"solid        {_graph_line(report.solid)}")
            lines.append(f"  holes/layer {_holes_by_layer_range(report.solid)}")
        lines.append(f"shell        {_graph_line(report.filled)}  (filled cells only, the paper's view)")
        lines.append(f"  holes/layer {_holes_by_layer_range(report.filled)}")
        watertight = {True: "yes", False: "NO", None: "undetermined"}[e.watertight]
        lines.append(f"empty space  {_plural(e.regions, 'air region')}, {e.enclosed_regions} enclosed; "
                     f"watertight: {watertight} (inside from {e.inside_method})")
        if e.leaks:
            shown = ", ".join(f"layer {k.layer} (z {k.z_mm:.1f}) x {k.x_mm:.1f} y {k.y_mm:.1f}" for k in e.leaks[:3])
            more = f" and {len(e.leaks) - 3} more" if len(e.leaks) > 3 else ""
            lines.append(f"leaks        {shown}{more}")
    if ref.applicable and ref.manifold is not None:
        refline = (f"{ref.engine}: {ref.status}, manifold {'yes' if ref.manifold else 'no'}"
                   + (f", genus {ref.genus}" if ref.genus is not None else "")
                   + (f", volume {ref.volume_mm3:,.1f} mm3" if ref.volume_mm3 is not None else ""))
    else:
        refline = f"{ref.engine}: {ref.status}"
    lines.append(f"reference    {refline}")
    if ref.explanation:
        lines.append(f"             {ref.explanation}")
    t = report.timings_s
    lines.append(f"time         load {t.load:.2f} s, analysis {t.analysis:.2f} s, reference {t.reference:.2f} s, "
                 f"total {t.total:.2f} s")
    from gatekeeper.report.plate import objects_text

    lines.extend(objects_text(report))
    lines.extend(_pair_lines(report))
    lines.append(f"verdict      {v.decision.upper()}")
    lines.extend(f"  reason:  {reason}" for reason in v.reasons)
    lines.extend(f"  warning: {warning}" for warning in v.warnings)
    for rule in v.rules:
        if not rule.passed:
            lines.append(f"  rule {rule.name} ({rule.severity}): {rule.sentence}")
    return "\n".join(lines) + "\n"
