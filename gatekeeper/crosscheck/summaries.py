"""The model's and the G-code's reports side by side, when they are already aligned: bodies,
watertightness and each layer's components and holes, matched by z.

What a pair whose model has no cross-sections (a bare point cloud) is compared by; a mesh is
compared copy by copy on footprints (gatekeeper.crosscheck.check). May import: results.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gatekeeper.results import AnalysisReport, GraphSummary

__all__ = ["CrossCheck", "compare_with_model"]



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
