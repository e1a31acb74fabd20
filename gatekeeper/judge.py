"""One path from a job's files to a verdict, for `gatekeeper analyze` and the daemon alike.

    analysis (model or toolpaths, no verdict) -> checks (extent, G-code safety, printer match,
    mesh reference) -> rules (rules/default.toml unless others are configured) -> verdict

A job with a model and its G-code is a pair: both are analysed, the model is aligned to the
toolpaths and compared (gatekeeper.crosscheck), and the G-code's verdict decides, since it is
what is sent; the model's own holds and the differences become warnings (docs/pairs.md).

A G-code file is read and parsed once: its header gives the resolution, and the safety checks
ride on the toolpath analysis' pass. The reasons' sentences are the checks' and the rules' own.
May import: analysis, crosscheck, gcode, profile, rules, results, errors (never printer, daemon, commands).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from gatekeeper.errors import ModelError
from gatekeeper.results import AnalysisOutcome, AnalysisReport, RuleResult, Verdict

__all__ = ["JudgeOptions", "judge_job", "judge_outcome", "decide", "default_rules_path"]


@dataclass
class JudgeOptions:
    """What the user chose for a job (command line or daemon config), and what the printer said.

    Attributes
    ----------
    profile : PrinterProfile or None
        The printer profile; None: the generic one for the resolution, no printer checks.
    profile_source : str or None
        How the profile was chosen ("configured", "auto: M115 MACHINE_TYPE ..."), recorded as
        the resolution's ``sources["profile"]``.
    cli : dict
        Resolution values the user gave (layer_height_mm, xy_mm, overlap_mm, build_volume_mm).
    printer : dict
        Resolution values the printer reported (PrinterInfo.resolution_hints()).
    printer_info : PrinterInfo or None
        What the printer reported, for the G-code's printer match (model, nozzle, volume).
    rules : list of Path
        Rule files; empty: rules/default.toml. A ``<stem>.rules.toml`` beside the job tightens them.
    toolpaths : bool
        A job with a model and its G-code: analyse both, cross-check them, and let the G-code's
        verdict decide (default). False: the model alone decides and the G-code only gets its
        safety checks (the behaviour before pairs were checked).
    """

    profile: Any = None
    profile_source: str | None = None
    cli: dict = field(default_factory=dict)
    printer: dict = field(default_factory=dict)
    printer_info: Any = None
    rules: list[Path] = field(default_factory=list)
    supports: bool = False
    homology: str = "euler"
    persistence: bool = False
    units: str = "mm"
    up: str = "z"
    scale_to_height_mm: float | None = None
    points_only: bool = False
    allow: tuple[str, ...] = ()
    toolpaths: bool = True
    workers: int | None = None
    progress: Callable[[int, int], None] | None = None


def default_rules_path() -> Path:
    """rules/default.toml as shipped (source checkout or installed wheel): the default policy."""
    from gatekeeper.errors import RulesError
    from gatekeeper.paths import shipped_dir

    path = shipped_dir("rules") / "default.toml"
    if not path.is_file():
        raise RulesError("the default rule file is missing from this installation", str(path))
    return path


def judge_job(model: Path | str | None, gcode: Path | str | None, options: JudgeOptions) -> AnalysisOutcome:
    """Analyse a job (a model, its G-code, or both) and decide it.

    Parameters
    ----------
    model, gcode : path or None
        The job's model file and G-code file; at least one. With both (a pair), both are
        analysed at the G-code's layer height and the G-code's outcome is returned, its report
        holding the cross-check and the model's analysis; see `JudgeOptions.toolpaths`.
    options : JudgeOptions

    Returns
    -------
    AnalysisOutcome
        ``report.verdict`` filled in; ``checks`` the G-code safety checks' RuleResults.

    Raises
    ------
    GatekeeperError
        A file that cannot be read, a bad resolution, profile or rule file (one line naming it).
    """
    from gatekeeper.profile import gcode_level, resolve_resolution

    if model is None and gcode is None:
        raise ModelError("the job holds no model and no G-code")
    model = Path(model) if model is not None else None
    gcode = Path(gcode) if gcode is not None else None
    settings = None
    if gcode is not None:
        from gatekeeper.gcode.parse import read_settings

        settings = read_settings(gcode)
    resolution = resolve_resolution(profile=options.profile, cli=options.cli, printer=options.printer,
                                    gcode=gcode_level(settings))
    if options.profile_source is not None:
        resolution = resolution.model_copy(update={"sources": {**resolution.sources, "profile": options.profile_source}})
    common = dict(homology=options.homology, persistence=options.persistence, workers=options.workers)
    if model is not None and gcode is not None and options.toolpaths:
        outcome = _judge_pair(model, gcode, resolution, settings, options, common)
    else:
        if model is not None:
            outcome = _analyze_model(model, resolution, options, common)
            if gcode is not None:
                outcome.checks = _check_gcode(gcode, settings, options)
        else:
            outcome = _analyze_gcode(gcode, resolution, settings, options, progress=options.progress, **common)
        outcome = judge_outcome(outcome, options, model or gcode)
    if gcode is not None and (model is None or options.toolpaths):
        outcome = _judge_plate(outcome, gcode, resolution, settings, options)
    return outcome


def _judge_pair(model: Path, gcode: Path, resolution, settings, options: JudgeOptions, common: dict) -> AnalysisOutcome:
    """Both analysed and judged; the G-code's outcome, with the model's and the cross-check, decided."""
    from gatekeeper.crosscheck import cross_check

    paired = judge_outcome(_analyze_model(model, resolution, options, common), options, model)
    outcome = _analyze_gcode(gcode, resolution, settings, options, progress=options.progress, **common)
    outcome.report = outcome.report.model_copy(update={"cross_check": cross_check(paired, outcome),
                                                       "paired_model": paired.report})
    outcome.paired = paired
    return judge_outcome(outcome, options, model)


def judge_outcome(outcome: AnalysisOutcome, options: JudgeOptions | None = None,
                  job_path: Path | str | None = None) -> AnalysisOutcome:
    """`outcome` with its report's verdict decided (`decide` on its report and checks).

    `job_path` names the job for the rule files' globs and the ``<stem>.rules.toml`` beside it
    (default: the report's model path).
    """
    path = Path(job_path if job_path is not None else outcome.report.model.path)
    verdict = decide(outcome.report, outcome.checks, options or JudgeOptions(), path, unfit=outcome.unfit)
    outcome.report = outcome.report.model_copy(update={"verdict": verdict})
    return outcome


def decide(report: AnalysisReport, checks: list[RuleResult], options: JudgeOptions, job_path: Path, *,
           unfit: list[str] = ()) -> Verdict:
    """The verdict on an analysed job: its extent, its checks, then its rules.

    Parameters
    ----------
    report : AnalysisReport
    checks : list of RuleResult
        The G-code safety checks (empty for a model alone).
    options : JudgeOptions
    job_path : Path
        For the rule files' globs and the ``<stem>.rules.toml`` beside the job.
    unfit : list of str
        Why the analysis stopped before any grid (`AnalysisOutcome.unfit`).

    Returns
    -------
    Verdict
        reasons: the extent problems, the rules' failed hold rules, then the failed checks;
        warnings: the rules', the checks' and a mesh/print disagreement. A job the analysis
        stopped early is held on `unfit` alone (the rule files are still read, so a bad one
        is an error).
    """
    import numpy as np

    from gatekeeper.analysis import extent_problems
    from gatekeeper.rules import evaluate, rules_for_model

    rule_set = rules_for_model(job_path, list(options.rules) or [default_rules_path()])
    size = list(unfit) or extent_problems(np.asarray(report.model.bounds_mm, dtype=float), report.resolution)
    if size and (unfit or report.layers == 0):  # nothing was measured: the rules have nothing to judge
        return Verdict(decision="hold", reasons=size, rule_files=list(rule_set.files))
    verdict = evaluate(report, rule_set, supports=options.supports)
    reasons, warnings = size + verdict.reasons, list(verdict.warnings)
    for check in checks:
        if not check.passed:
            (reasons if check.severity == "hold" else warnings).append(check.sentence)
    ref = report.reference
    if ref.applicable and ref.agrees is False and ref.explanation and ref.explanation not in warnings:
        warnings.append(ref.explanation)
    mismatched = any(result.check == "same_model" and not result.passed for result in verdict.rules)
    warnings += _pair_warnings(report, mismatched)
    return Verdict(decision="hold" if reasons else "release", reasons=reasons, warnings=warnings,
                   rules=list(verdict.rules) + list(checks), rule_files=list(verdict.rule_files))


def _judge_plate(outcome: AnalysisOutcome, gcode: Path, resolution, settings, options: JudgeOptions) -> AnalysisOutcome:
    """A labelled plate: each object judged alone, the verdict naming the held ones (gatekeeper.plates)."""
    from gatekeeper.gcode.analysis import analyze_gcode
    from gatekeeper.gcode.objects import read_labels
    from gatekeeper.plates import judge_objects, plate_verdict

    labels = read_labels(gcode)
    if not labels.labelled or outcome.report.verdict is None:
        return outcome

    def judge_one(path: Path):  # the object's toolpaths by the plate's rules (the checks ran on the plate)
        one = analyze_gcode(path, resolution=resolution, settings=settings, homology=options.homology,
                            persistence=options.persistence, workers=options.workers)
        return one.report, decide(one.report, [], options, gcode, unfit=one.unfit)

    objects, failed = judge_objects(gcode, labels, judge_one)
    verdict = plate_verdict(outcome.report.verdict, objects, failed, labelled=len(labels.objects))
    outcome.report = outcome.report.model_copy(update={"verdict": verdict, "objects": objects})
    return outcome


def _analyze_model(model: Path, resolution, options: JudgeOptions, common: dict) -> AnalysisOutcome:
    from gatekeeper.analysis import analyze_file

    return analyze_file(model, resolution=resolution, units=options.units, up=options.up,
                        scale_to_height_mm=options.scale_to_height_mm, points_only=options.points_only,
                        progress=options.progress, **common)


def _pair_warnings(report: AnalysisReport, mismatched: bool) -> list[str]:
    """A pair's G-code report: the model's own holds and the cross-check's differences, as warnings
    (not the differences of a G-code that is not of this model: they would say nothing)."""
    out = []
    if report.paired_model is not None and report.paired_model.verdict is not None:
        out += [f"the model alone would be held: {r}" for r in report.paired_model.verdict.reasons]
    if report.cross_check is not None and not mismatched:
        out += [f"model vs G-code: {s}" for s in report.cross_check.sentences]
    return out


def _checker(gcode: Path, settings: dict, options: JudgeOptions):
    from gatekeeper.gcode.checks import GcodeChecker

    return GcodeChecker(gcode, profile=options.profile, printer_info=options.printer_info, allow=options.allow,
                        settings=settings)


def _analyze_gcode(gcode: Path, resolution, settings: dict, options: JudgeOptions, **common) -> AnalysisOutcome:
    from gatekeeper.gcode.analysis import analyze_gcode

    return analyze_gcode(gcode, resolution=resolution, settings=settings,
                         checker=_checker(gcode, settings, options), **common)


def _check_gcode(gcode: Path, settings: dict, options: JudgeOptions) -> list[RuleResult]:
    """The safety checks alone (a job whose model is analysed instead): one parse pass."""
    from gatekeeper.gcode.parse import GcodeParser

    checker = _checker(gcode, settings, options)
    parser = GcodeParser(gcode)
    for block in parser.blocks():
        checker.feed(parser, block)
    return checker.finish(parser)
