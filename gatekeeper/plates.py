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
from gatekeeper.results import AnalysisReport, PlateObjectResult, RuleResult, Verdict

__all__ = ["judge_objects", "plate_verdict", "object_reason", "objects_to_skip", "firmware_cancels", "MAX_LEAKS",
           "MAX_OBJECTS"]

MAX_LEAKS = 3  # leaks kept per object in the report (the verdict's sentence names the first)
MAX_OBJECTS = 32  # objects judged apart at most: one analysis each; Marlin cancels objects 0..31 only

JudgeOne = Callable[[Path], tuple[AnalysisReport, Verdict]]


def object_reason(name: str, reason: str) -> str:
    """The plate's sentence for one object's reason: ``object 'box.stl': <reason>``."""
    return f"object {name!r}: {reason}"


def judge_objects(gcode: Path, labels, judge_one: JudgeOne) -> tuple[list[PlateObjectResult], list[RuleResult]]:
    """Each labelled object of `gcode` analysed and judged alone.

    Parameters
    ----------
    gcode : Path
        The plate's G-code.
    labels : gatekeeper.gcode.objects.PlateLabels
        Its objects (`read_labels`); nothing is judged apart unless it has two or more, and at
        most MAX_OBJECTS (a plate of more is judged whole, `plate_verdict` says so).
    judge_one : callable
        path -> (report, verdict): the judge's analysis and rules on one object's G-code.

    Returns
    -------
    results : list of PlateObjectResult
        In object order. An object that lays no material of its own (a name the file declares
        and never prints) is released with a warning saying so.
    failed_rules : list of RuleResult
        The rules some object failed alone (their sentences are the objects' reasons).
    """
    from gatekeeper.gcode.objects import write_object_gcode

    results: list[PlateObjectResult] = []
    failed: list[RuleResult] = []
    if not labels.labelled or len(labels.objects) > MAX_OBJECTS:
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
            failed += [r for r in verdict.rules if not r.passed]
    return results, failed


def _result(obj, report: AnalysisReport, verdict: Verdict) -> PlateObjectResult:
    view = report.solid or report.filled
    return PlateObjectResult(
        index=obj.index, name=obj.name, label=obj.label, decision=verdict.decision,
        reasons=list(verdict.reasons), warnings=list(verdict.warnings), bounds_mm=report.model.bounds_mm,
        layers=report.layers, bodies=view.bodies, holes=view.holes, islands=view.islands,
        watertight=report.empty.watertight, leaks=list(report.empty.leaks[:MAX_LEAKS]))


def plate_verdict(whole: Verdict, objects: list[PlateObjectResult], object_rules: list[RuleResult],
                  labelled: int = 0) -> Verdict:
    """The plate's verdict from its whole analysis' verdict and its objects' verdicts.

    Parameters
    ----------
    whole : Verdict
        `judge.decide` on the whole plate (its checks included).
    objects : list of PlateObjectResult
    object_rules : list of RuleResult
        The rules some object failed alone (`judge_objects`): the whole plate's sentences of
        these rules are the objects' (named there), not the plate's.
    labelled : int
        How many objects the G-code labels (more than MAX_OBJECTS: a warning says the plate was judged whole).

    Returns
    -------
    Verdict
        reasons: the plate's own (checks, extent, rules no object accounts for), then each
        held object's, named; warnings likewise. rules: the whole plate's, then the objects'
        failed ones (each object reason ends with its rule's sentence); the rule files: the plate's.
    """
    if labelled > MAX_OBJECTS:
        note = f"the plate labels {labelled} objects: judged as a whole (at most {MAX_OBJECTS} are judged apart)"
        return whole.model_copy(update={"warnings": list(whole.warnings) + [note]})
    if not objects:
        return whole
    names = {r.name for r in object_rules}
    failed = [r for r in whole.rules if r.name in names and not r.passed]
    attributed = {r.sentence for r in failed} | {f"{r.name}: {r.sentence}" for r in failed}  # checks' form, rules' form
    reasons = [r for r in whole.reasons if r not in attributed]
    warnings = [w for w in whole.warnings if w not in attributed]
    for obj in objects:
        reasons += [object_reason(obj.name, r) for r in obj.reasons]
        warnings += [object_reason(obj.name, w) for w in obj.warnings]
    return whole.model_copy(update={"decision": "hold" if reasons else "release", "reasons": reasons,
                                    "warnings": warnings, "rules": list(whole.rules) + list(object_rules)})


def firmware_cancels(configured: bool | None, profile) -> bool:
    """Does the printer's firmware cancel objects (M486)? The config's ``[objects] firmware_cancels``,
    else the profile's ``cancel_objects`` (no profile: no)."""
    if configured is not None:
        return bool(configured)
    return bool(getattr(profile, "cancel_objects", False))


def objects_to_skip(verdict: Verdict, objects: list[PlateObjectResult], cancels: bool) -> tuple[list[str], str]:
    """The held objects a plate can print without, or why it cannot (then the whole plate stays held).

    Returns
    -------
    names : list of str
        The held objects' names when skipping them leaves a sound plate: every reason is an
        object's, some object is released, and the firmware cancels objects; else empty.
    why_not : str
        Empty when `names` is not; else one sentence for the hold.
    """
    held = [o for o in objects if o.decision == "hold"]
    if verdict.decision != "hold" or not held:
        return [], ""
    own = [r for r in verdict.reasons if not any(r.startswith(object_reason(o.name, "")) for o in held)]
    if own:
        return [], "the plate itself is held, not only its objects: it cannot be printed without them"
    if len(held) == len(objects):
        return [], "every object of the plate is held: nothing is left to print"
    if not cancels:
        return [], ("the firmware does not cancel objects (M486; [objects] firmware_cancels or the profile's "
                    "cancel_objects): the whole plate is held")
    return [o.name for o in held], ""
