"""The HTML report's section on a model + G-code pair: how the model was aligned to the G-code,
each copy's footprint overlap, the differences in words, and the model's own analysis."""

from __future__ import annotations

from html import escape
from statistics import median

__all__ = ["pair_section"]


def _row(label: str, value) -> str:
    return f"<tr><th>{escape(label)}</th><td>{escape(str(value))}</td></tr>"


def _copy_row(i: int, copy) -> str:
    values = copy.iou
    overlap = (f"median {median(values):.2f}, lowest {min(values):.2f}, over {len(values)} layers"
               if values else "no layer compared")
    place = (f"centre x {copy.x_mm:.1f}, y {copy.y_mm:.1f} mm · turned {copy.turn_deg}° · "
             f"scale {copy.scale:.4g}")
    return f"<tr><td>{i}</td><td>{escape(place)}</td><td>{escape(overlap)}</td></tr>"


def pair_section(report) -> str:
    """'' for a job that is not a pair; else the section (id "pair")."""
    cross, model = report.cross_check, report.paired_model
    if cross is None:
        return ""
    rows = _row("model", cross.model_path) + _row("status", cross.status) + _row("layers compared", cross.layers_compared)
    if cross.extra_parts_mm:
        rows += _row("G-code parts no copy explains", "; ".join(f"x {x:.1f}, y {y:.1f}" for x, y in cross.extra_parts_mm))
    copies = "".join(_copy_row(i + 1, c) for i, c in enumerate(cross.copies))
    table = ('<table class="copies"><thead><tr><th>copy</th><th>placement</th><th>footprint overlap '
             f"(intersection over union)</th></tr></thead><tbody>{copies}</tbody></table>" if copies else "")
    said = ("<h3>Differences</h3><ul>" + "".join(f"<li>{escape(s)}</li>" for s in cross.sentences) + "</ul>"
            if cross.sentences else "<p>The model and the G-code agree layer by layer.</p>")
    own = ""
    if model is not None:
        graph = model.solid or model.filled
        verdict = model.verdict
        facts = (_row("decision on the model alone", verdict.decision if verdict else "not judged")
                 + _row("bodies / holes / islands", f"{graph.bodies} / {graph.holes} / {graph.islands}")
                 + _row("watertight", "undetermined" if model.empty.watertight is None else model.empty.watertight)
                 + _row("layers", model.layers))
        reasons = "".join(f"<li>{escape(r)}</li>" for r in (verdict.reasons if verdict else []))
        own = f"<h3>The model's own analysis</h3><table>{facts}</table>" + (f"<ul>{reasons}</ul>" if reasons else "")
    return (f'<section id="pair"><h2>Model and G-code</h2><p>The G-code is what is sent, so its verdict decides; '
            f"the model is aligned to it and compared.</p><table>{rows}</table>{table}{said}{own}</section>")
