"""A plate judged per object: each labelled object alone, and the plate's verdict naming the held ones.

Each object of a labelled plate (gcode/objects.py) is analysed as the firmware would print it
with every other object cancelled, and judged by the same rules; the plate is held when one
object is, and each reason names its object. What belongs to no object (the G-code checks,
the extent) stays the plate's own; a rule the whole plate fails that no object fails alone
(two objects touching, unlabelled material) is kept too, so nothing the plate analysis found
is lost. docs/plates.md.
May import: gcode, results, errors (the judge passes its analysis and its rules in).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable

from gatekeeper.errors import GcodeError
from gatekeeper.results import AnalysisReport, PlateObjectResult, Verdict

__all__ = ["judge_objects", "plate_verdict", "object_reason", "MAX_LEAKS"]

MAX_LEAKS = 3  # leaks kept per object in the report (the verdict's sentence names the first)

JudgeOne = Callable[[Path], tuple[AnalysisReport, Verdict]]


def object_reason(name: str, reason: str) -> str:
    """The plate's sentence for one object's reason: ``object 'box.stl': <reason>``."""
    return f"object {name!r}: {reason}"


def judge_objects(gcode: Path, labels, judge_one: JudgeOne) -> tuple[list[PlateObjectResult], set[str]]:
    """Each labelled object of `gcode` analysed and judged alone.

    Parameters
    ----------
    gcode : Path
        The plate's G-code.
    labels : gatekeeper.gcode.objects.PlateLabels
        Its objects (`read_labels`); nothing is judged apart unless it has two or more.
    judge_one : callable
        path -> (report, verdict): the judge's analysis and rules on one object's G-code.

    Returns
    -------
    results : list of PlateObjectResult
        In object order. An object that lays no material of its own (a name the file declares
        and never prints) is released with a warning saying so.
    failed_rules : set of str
        The names of the rules (and checks) some object failed alone.
    """
    from gatekeeper.gcode.objects import write_object_gcode

    results, failed = [], set()
    if not labels.labelled:
        return results, failed
    with tempfile.TemporaryDirectory(prefix="gatekeeper-plate-") as work:
        for obj in labels.objects:
            alone = Path(work) / f"object-{obj.index}.gcode"
            with open(alone, "wb") as out:
                write_object_gcode(gcode, labels, {obj.index}, out)
            try:
                report, verdict = judge_one(alone)
            except GcodeError as exc:
                if not exc.problem.startswith("no extrusion"):
                    raise
                results.append(PlateObjectResult(index=obj.index, name=obj.name, label=obj.label, decision="release",
                                                 warnings=["it lays no material of its own"], bounds_mm=[],
                                                 layers=0, bodies=0, holes=0, islands=0, watertight=None))
                continue
            results.append(_result(obj, report, verdict))
            failed |= {r.name for r in verdict.rules if not r.passed}
    return results, failed


def _result(obj, report: AnalysisReport, verdict: Verdict) -> PlateObjectResult:
    view = report.solid or report.filled
    return PlateObjectResult(
        index=obj.index, name=obj.name, label=obj.label, decision=verdict.decision,
        reasons=list(verdict.reasons), warnings=list(verdict.warnings), bounds_mm=report.model.bounds_mm,
        layers=report.layers, bodies=view.bodies, holes=view.holes, islands=view.islands,
        watertight=report.empty.watertight, leaks=list(report.empty.leaks[:MAX_LEAKS]))


def plate_verdict(whole: Verdict, objects: list[PlateObjectResult], object_rules: set[str]) -> Verdict:
    """The plate's verdict from its whole analysis' verdict and its objects' verdicts.

    Parameters
    ----------
    whole : Verdict
        `judge.decide` on the whole plate (its checks included).
    objects : list of PlateObjectResult
    object_rules : set of str
        The names of the rules some object failed alone: the whole plate's sentences of these
        rules are the objects' (named there), not the plate's.

    Returns
    -------
    Verdict
        reasons: the plate's own (checks, extent, rules no object accounts for), then each
        held object's, named; warnings likewise. rules and rule files: the whole plate's.
    """
    if not objects:
        return whole
    failed = [r for r in whole.rules if r.name in object_rules and not r.passed]
    attributed = {r.sentence for r in failed} | {f"{r.name}: {r.sentence}" for r in failed}  # checks' form, rules' form
    reasons = [r for r in whole.reasons if r not in attributed]
    warnings = [w for w in whole.warnings if w not in attributed]
    for obj in objects:
        reasons += [object_reason(obj.name, r) for r in obj.reasons]
        warnings += [object_reason(obj.name, w) for w in obj.warnings]
    return whole.model_copy(update={"decision": "hold" if reasons else "release", "reasons": reasons,
                                    "warnings": warnings})
