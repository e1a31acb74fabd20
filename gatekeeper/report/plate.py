"""The report's section on a plate's objects (AnalysisReport.objects): one row and verdict each.

`objects_text` is what `gatekeeper analyze` prints, `objects_html` the HTML report's section;
both are empty for a job that labels fewer than two objects. docs/plates.md.
"""

from __future__ import annotations

import html

__all__ = ["objects_text", "objects_html"]

_WATERTIGHT = {True: "yes", False: "NO", None: "undetermined"}


def _size(obj) -> str:
    if not obj.bounds_mm:
        return "nothing printed"
    lo, hi = obj.bounds_mm
    return " x ".join(f"{b - a:.1f}" for a, b in zip(lo, hi)) + " mm"


def _figures(obj) -> str:
    return (f"{_size(obj)}, {obj.layers} layers, {obj.bodies} bod{'y' if obj.bodies == 1 else 'ies'}, "
            f"{obj.holes} holes, {obj.islands} islands, watertight {_WATERTIGHT[obj.watertight]}")


def objects_text(report) -> list[str]:
    """Lines of the text summary, one per object and one per reason or warning (empty: no plate)."""
    lines = []
    for obj in report.objects:
        lines.append(f"object {obj.index}    {obj.name!r} ({obj.label}): {obj.decision.upper()}; {_figures(obj)}")
        lines.extend(f"  reason:  {r}" for r in obj.reasons)
        lines.extend(f"  warning: {w}" for w in obj.warnings)
    return lines


def objects_html(report) -> str:
    """The ``<section id="objects">`` of the HTML report, or "" when the job is no labelled plate."""
    if not report.objects:
        return ""
    e = lambda value: html.escape(str(value), quote=True)  # noqa: E731
    rows = []
    for obj in report.objects:
        why = "".join(f"<li>{e(r)}</li>" for r in obj.reasons + obj.warnings)
        rows.append(f'<tr class="{"fail" if obj.decision == "hold" else "pass"}"><td>{obj.index}</td>'
                    f"<td>{e(obj.name)}</td><td>{e(obj.label)}</td><td class=\"result\">{e(obj.decision)}</td>"
                    f"<td>{e(_figures(obj))}</td><td><ul>{why}</ul></td></tr>")
    return ('<section id="objects"><h2>Objects on the plate</h2><p>Each object judged alone, as printed '
            "with the others cancelled.</p><table class=\"rules\"><thead><tr><th>#</th><th>object</th>"
            "<th>labels</th><th>verdict</th><th>measured</th><th>why</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table></section>")
