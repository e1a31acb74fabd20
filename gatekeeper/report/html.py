"""One self-contained HTML report: the paper's linked views of a print's topology, and the verdict.

The file has no external reference at all (a Content-Security-Policy forbids any fetch), so it
opens offline, from a mail attachment or the daemon's reports/ folder, on a phone too. It shows:
the filled-space Mapper graph laid out by layer (z up; node size by cells; a red dot per hole),
the empty-space graph (outside air, the model's interior, sealed voids and leaking interior in
different colours), a slice view of the selected layer (components coloured, holes and leaks
marked), a 3D view of the points (drag to rotate) and, below, the verdict table with every rule,
the resolution with the source of each value, the reference check and the model.
Clicking a node (or a slice cell) selects it in every view.

Every string that comes from a file (model name, rule names, loader notes) is HTML-escaped,
and the embedded JSON has "<", ">" and "&" as \\u escapes, so `</script>` in a model name
cannot end the data block.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from gatekeeper.report.json import write_atomic
from gatekeeper.report.plate import objects_html
from gatekeeper.report.layout import filled_columns, graph_columns
from gatekeeper.report.points import quantise, sample_points, tag_points
from gatekeeper.report.slices import choose_layers, encode_view, worst_layer
from gatekeeper.report.pair_section import pair_section

__all__ = ["write_html", "report_data", "render_html", "MAX_SLICES", "MAX_SLICE_SIDE", "MAX_POINTS"]

MAX_SLICES = 40  # embedded layer views: ~10 kB each when run-length coded
MAX_SLICE_SIDE = 160  # cells along the longest side of an embedded slice
MAX_POINTS = 15_000  # points in the 3D view: smooth rotation on a phone
# Beyond this the empty-space graph is drawn with each layer's air merged per region: a sliced
# job's infill pockets made 1.3 M edges, a 17 MB page and 4.8 s to write, for a drawing no one
# can read; merged, the same regions and layers are a few chains.
MAX_EMPTY_EDGES = 20_000


def _asset(name: str) -> str:
    return resources.files("gatekeeper.report").joinpath(name).read_text(encoding="utf-8")


def _finite(value):
    """JSON has no NaN or infinity: they become null (JSON.parse would reject the page)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _script_json(data) -> str:
    """JSON safe inside <script>: no "<", ">" or "&" can close the element or open a comment."""
    try:
        text = json.dumps(data, separators=(",", ":"), allow_nan=False)
    except ValueError:  # a NaN or infinity somewhere: walk the data once to null it (rare, slower)
        text = json.dumps(_finite(data), separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def report_data(outcome, *, max_slices: int = MAX_SLICES, max_side: int = MAX_SLICE_SIDE,
                max_points: int = MAX_POINTS) -> dict:
    """Everything the page's script draws, as plain JSON-ready data.

    Returns
    -------
    dict
        ``grid`` (origin, cell sizes and counts, mm), ``filled`` / ``solid`` / ``empty``
        (graph columns, see layout.graph_columns), ``slices`` (run-length coded layer views,
        at most `max_slices`), ``initial_layer``, ``points`` (quantised, with layer and
        component tags), ``leaks`` ([layer, x, y] mm), ``decision``. None topology (a job held
        before the analysis ran) gives a dict with ``grid`` None.
    """
    report = outcome.report
    topology = outcome.topology
    data = {"decision": report.verdict.decision, "model": Path(report.model.path).name,
            "leaks": [[lk.layer, lk.x_mm, lk.y_mm] for lk in report.empty.leaks[:500]],
            "islands": [[i.layer, i.x_mm, i.y_mm] for i in (report.solid or report.filled).island_nodes[:500]],
            "grid": None}
    if topology is None:
        return data
    grid = topology.grid
    span = grid.nx * grid.xy_mm
    data["grid"] = {"x0": grid.x0, "y0": grid.y0, "z0": grid.z0, "xy": grid.xy_mm, "dz": grid.layer_height_mm,
                    "nx": grid.nx, "ny": grid.ny, "layers": grid.n_layers}
    data["filled"] = filled_columns(topology, "filled", span_mm=span)
    data["solid"] = filled_columns(topology, "solid", span_mm=span)
    merged = _empty_merged(report)
    empty = topology.empty_region_graph() if merged else topology.empty_graph
    data["empty"] = graph_columns(empty, kind="empty", span_mm=span)
    data["empty_merged"] = merged

    layers = choose_layers(report, grid.n_layers, max_slices)
    first = worst_layer(report, grid.n_layers)
    if first not in layers and layers:
        layers[int(np.argmin([abs(i - first) for i in layers]))] = first
        layers.sort()
    # A layer view is a dozen full-grid arrays (47 MB at 0.05 mm on the dragon: 40 of them took a
    # resin report to 2.3 GB), so one at a time: encoded, its points tagged, dropped.
    points = sample_points(outcome.model, outcome.source, max_points)
    tags = tag_points(points, grid, {})  # (layer, filled, solid) per point, -1 until a view tags it
    data["slices"] = []
    for i in layers:
        view = topology.layer_view(i)
        data["slices"].append(encode_view(view, max_side=max_side))
        _, filled, solid = tag_points(points, grid, {i: view})
        mine = tags[0] == i
        tags[1][mine], tags[2][mine] = filled[mine], solid[mine]
        del view
    data["initial_layer"] = first
    islands = (report.solid or report.filled).island_nodes
    first_island = next((i for i in islands if i.layer == first), None)
    # the island that explains a hold is selected when the page opens
    data["initial_node"] = None if first_island is None else [first_island.layer, first_island.component]

    if len(points):
        bounds = np.stack([points.min(axis=0), points.max(axis=0)])  # (2, 3) mm
        layer, filled, solid = tags
        data["points"] = {"bounds": bounds.round(4).tolist(), "q": quantise(points, bounds),
                          "layer": layer.tolist(), "filled": filled.tolist(), "solid": solid.tolist()}
    else:
        data["points"] = None
    return data


def _e(value) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if value is None:
        return "—"
    return str(value)


def _rows(pairs) -> str:
    return "".join(f"<tr><th>{_e(k)}</th><td>{_e(_fmt(v))}</td></tr>" for k, v in pairs)


def _verdict_section(report) -> str:
    v = report.verdict
    rows = []
    for rule in v.rules:
        state = "pass" if rule.passed else ("fail" if rule.severity == "hold" else "warn")
        origin = "".join(f"<br><small>{_e(o)}</small>" for o in getattr(rule, "origins", []))
        rows.append(
            f'<tr class="{state}"><td>{_e(rule.name)}{origin}</td><td>{_e(rule.severity)}</td>'
            f"<td>{_e(_fmt(rule.measured))}</td><td>{_e(rule.expected)}</td>"
            f'<td class="result">{"pass" if rule.passed else "FAIL"}</td><td>{_e(rule.sentence)}</td></tr>')
    table = ('<table class="rules"><thead><tr><th>rule</th><th>severity</th><th>measured</th><th>expected</th>'
             f'<th>result</th><th>why</th></tr></thead><tbody>{"".join(rows)}</tbody></table>'
             if rows else "<p>No rule file was applied: the analysis' default verdict.</p>")
    lists = ""
    if v.reasons:
        lists += "<h3>Held because</h3><ul>" + "".join(f"<li>{_e(r)}</li>" for r in v.reasons) + "</ul>"
    if v.warnings:
        lists += "<h3>Warnings</h3><ul>" + "".join(f"<li>{_e(w)}</li>" for w in v.warnings) + "</ul>"
    files = ("<p class=\"files\">Rule files: " + ", ".join(f"<code>{_e(f)}</code>" for f in v.rule_files) + "</p>"
             if v.rule_files else "")
    return f'<section id="verdict"><h2>Verdict</h2>{table}{lists}{files}</section>'


def _resolution_section(report) -> str:
    r = report.resolution
    values = [("layer height", "layer_height_mm", f"{r.layer_height_mm:g} mm"),
              ("xy resolution", "xy_mm", f"{r.xy_mm:g} mm"),
              ("overlap", "overlap_mm", f"{r.overlap_mm:g} mm"),
              ("build volume", "build_volume_mm",
               " x ".join(f"{v:g}" for v in r.build_volume_mm) + " mm" if r.build_volume_mm else "unknown")]
    nozzle = getattr(r, "nozzle_diameter_mm", None)
    if nozzle is not None:
        values.append(("nozzle", "nozzle_diameter_mm", f"{nozzle:g} mm"))
    rows = "".join(f"<tr><th>{_e(label)}</th><td>{_e(value)}</td><td>{_e(r.sources.get(key, '—'))}</td></tr>"
                   for label, key, value in values)
    profile = f"<p>Profile: <code>{_e(r.profile)}</code></p>" if r.profile else ""
    if not r.sources:
        profile += f"<p>Origin: {_e(r.source)}</p>"
    return (f'<section id="resolution"><h2>Resolution</h2><table><thead><tr><th></th><th>value</th><th>from</th>'
            f"</tr></thead><tbody>{rows}</tbody></table>{profile}</section>")


def _graph_rows(name: str, g) -> list:
    if g is None:
        return []
    return [(f"{name}: nodes / edges", f"{g.nodes} / {g.edges}"), (f"{name}: bodies", g.bodies),
            (f"{name}: cycles", g.cycles), (f"{name}: holes (all layers)", g.holes),
            (f"{name}: islands", g.islands), (f"{name}: most components in a layer", g.max_components_per_layer)]


def _empty_merged(report) -> bool:
    """Whether the empty-space graph is drawn merged per layer and region (too big otherwise)."""
    return max(report.empty.edges, report.empty.nodes) > MAX_EMPTY_EDGES


def _analysis_section(report) -> str:
    e = report.empty
    rows = [("layers", report.layers), ("homology", report.homology)]
    rows += _graph_rows("printed solid", report.solid) + _graph_rows("filled shell", report.filled)
    rows += [("empty space: nodes / edges", f"{e.nodes} / {e.edges}"
              + (" (drawn merged per layer and air region)" if _empty_merged(report) else ""))]
    rows += [("air regions", e.regions), ("enclosed air regions", e.enclosed_regions),
             ("sealed voids", e.enclosed_voids), ("inside decided by", e.inside_method),
             ("watertight", "undetermined" if e.watertight is None else e.watertight), ("leak places", len(e.leaks))]
    leaks = ""
    if e.leaks:
        items = "".join(f"<li>layer {lk.layer} (z {lk.z_mm:.2f} mm) at x {lk.x_mm:.1f}, y {lk.y_mm:.1f} mm</li>"
                        for lk in e.leaks[:20])
        more = f"<li>… and {len(e.leaks) - 20} more</li>" if len(e.leaks) > 20 else ""
        leaks = f"<h3>Leaks (the wall is open here)</h3><ul>{items}{more}</ul>"
    islands = ""
    graph = report.solid or report.filled
    if graph.island_nodes:
        items = "".join(f"<li>layer {i.layer} (z {i.z_mm:.2f} mm) at x {i.x_mm:.1f}, y {i.y_mm:.1f} mm"
                        + (" (on support material)" if i.supported else "") + "</li>"
                        for i in graph.island_nodes[:20])
        more = f"<li>… and {len(graph.island_nodes) - 20} more</li>" if len(graph.island_nodes) > 20 else ""
        islands = f"<h3>Islands (start in mid-air)</h3><ul>{items}{more}</ul>"
    return f'<section id="analysis"><h2>Analysis</h2><table>{_rows(rows)}</table>{leaks}{islands}</section>'


def _model_section(report) -> str:
    m, ref = report.model, report.reference
    size = " x ".join(f"{hi - lo:.2f}" for lo, hi in zip(*m.bounds_mm)) + " mm"
    rows = [("file", m.path), ("format", m.format), ("points analysed", m.points), ("vertices", m.vertices),
            ("faces", m.faces), ("size", size), ("units / up", f"{m.units} / {m.up}"), ("densified", m.densified)]
    ref_rows = [("engine", ref.engine), ("applicable", ref.applicable), ("closed manifold", ref.manifold),
                ("status", ref.status), ("genus", ref.genus),
                ("volume", None if ref.volume_mm3 is None else f"{ref.volume_mm3:.1f} mm³"),
                ("agrees with the print", ref.agrees)]
    notes = "".join(f"<li>{_e(n)}</li>" for n in m.notes)
    explanation = f"<p>{_e(ref.explanation)}</p>" if ref.explanation else ""
    timing = report.timings_s
    return (f'<section id="model"><h2>Model</h2><table>{_rows(rows)}</table>'
            + (f"<ul>{notes}</ul>" if notes else "")
            + f"<h2>Reference check</h2><table>{_rows(ref_rows)}</table>{explanation}"
            + f'<p class="files">load {timing.load:.2f} s · analysis {timing.analysis:.2f} s · reference '
            f"{timing.reference:.2f} s · total {timing.total:.2f} s</p></section>")


_VIEWS = """
<section id="views">
  <div class="panel"><h2>Filled space <span class="toggle"><label><input type="radio" name="gk-view" value="solid" checked>
    printed solid</label> <label><input type="radio" name="gk-view" value="filled">filled shell</label></span></h2>
    <canvas id="gk-filled" class="graph" aria-label="Mapper graph of the filled space"></canvas>
    <p class="legend"><i class="dot node"></i>component (size: cells) <i class="dot hole"></i>hole
      <i class="dot island"></i>island · z up · wheel to zoom, drag to pan, double-click to reset</p></div>
  <div class="panel"><h2>Empty space</h2>
    <canvas id="gk-empty" class="graph" aria-label="Mapper graph of the empty space"></canvas>
    <p class="legend"><i class="dot outside"></i>outside air <i class="dot interior"></i>inside the model
      <i class="dot void"></i>sealed void <i class="dot leaking"></i>inside, open to the outside</p></div>
  <div class="panel"><h2>Slice <span id="gk-layer-label"></span></h2>
    <canvas id="gk-slice" class="slice" aria-label="the selected layer"></canvas>
    <div class="controls"><button id="gk-prev" type="button">&#9660; lower</button>
      <input id="gk-layer" type="range" min="0" max="0" step="1" aria-label="embedded layer">
      <button id="gk-next" type="button">higher &#9650;</button></div>
    <p class="legend slice-legend"><i class="dot hole"></i>hole <i class="dot leak"></i>leak <i class="dot island"></i>island <i class="dot interior"></i>interior air
      <i class="dot void"></i>sealed void</p></div>
  <div class="panel"><h2>Points <small>(drag to rotate)</small></h2>
    <canvas id="gk-3d" class="view3d" aria-label="3D view of the points"></canvas>
    <p id="gk-selection" class="selection">Click a node or a slice cell (shift-click adds nodes).</p></div>
</section>
"""


def render_html(outcome, **limits) -> str:
    """The whole page as a string (see `write_html`)."""
    report = outcome.report
    name = Path(report.model.path).name
    decision = report.verdict.decision
    data = report_data(outcome, **limits)
    views = _VIEWS if data["grid"] is not None else (
        '<section id="views"><p>No layer topology: the job was judged before any layer was made '
        "(see the verdict).</p></section>")
    summary = (report.verdict.reasons[0] if report.verdict.reasons else
               report.verdict.warnings[0] if report.verdict.would_hold else  # advisory mode's would-hold sentence
               "every rule passed" if report.verdict.rules else "the default checks passed")
    script = _asset("report.js")
    # only the page's own script may run (its hash), so even an injected <script> would not
    script_hash = base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")
    csp = f"default-src 'none'; script-src 'sha256-{script_hash}'; style-src 'unsafe-inline'; img-src data:"
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{csp}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{_e(decision.upper())}: {_e(name)} — gatekeeper</title>
<style>{_asset("report.css")}</style>
</head>
<body>
<header class="{_e(decision)}"><h1><span class="decision">{_e(decision.upper())}</span> {_e(name)}</h1>
<p>{_e(summary)}</p></header>
<main>
{views}
{_verdict_section(report)}
{objects_html(report)}
{pair_section(report)}
{_analysis_section(report)}
{_resolution_section(report)}
{_model_section(report)}
</main>
<footer>gatekeeper {_e(report.gatekeeper_version)} · schema {_e(report.schema_)}</footer>
<script type="application/json" id="gk-data">{_script_json(data)}</script>
<script>{script}</script>
</body>
</html>
"""


def write_html(outcome, path, **limits) -> None:
    """Write the self-contained HTML report of one analysis.

    Parameters
    ----------
    outcome : AnalysisOutcome
        ``.report`` (its verdict is the one shown), ``.topology`` (None: tables only),
        ``.model`` and ``.source`` (for the 3D view's points).
    path : str or Path
        Written atomically (temporary file + rename).
    limits
        ``max_slices``, ``max_side``, ``max_points``: the embedded layers, their size in cells
        and the points of the 3D view (defaults MAX_SLICES, MAX_SLICE_SIDE, MAX_POINTS).
    """
    write_atomic(path, render_html(outcome, **limits).encode("utf-8"))
