"""Rule files: what topology a model must have, as TOML, evaluated on an AnalysisReport.

A rule file holds an optional ``[ruleset]`` table (``name``, ``description``, ``models``:
the file-name globs it applies to) and any number of ``[[rule]]`` tables, each with a
``name``, a ``check`` (one of `CHECKS`), a ``severity`` (``hold`` or ``warn``) and the
check's own keys. Unknown keys are errors, reported with the file, the line and the key.

Rule sets that apply to one model merge, and the strictest wins: two rules of the same check
on the same scope (view, z range, component selector) become one, with the intersection of
their bounds and the higher severity. A rule file beside a job (``<stem>.rules.toml``) merges
the same way on top of the configured rules, so it can only tighten them; an attempt to
loosen one is ignored and named in the verdict's warnings.

What each check measures, and its sentences, is in gatekeeper.rule_checks (one function per
check). Vocabulary (docs/topology.md): a *hole* is H1 of one layer component (the paper's
"tunnels per component"); a *cycle* is an independent loop of the Mapper graph.
"""

from __future__ import annotations

import fnmatch
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gatekeeper.errors import RulesError
from gatekeeper.rule_checks import MEASURES, expectation
from gatekeeper.rule_checks import measure as measure_rule
from gatekeeper.toml_lines import key_lines, line_of
from gatekeeper.results import AnalysisReport, RuleResult, Verdict

__all__ = [
    "CHECKS",
    "Rule",
    "RuleSet",
    "load_rule_file",
    "load_rule_set",
    "rules_for_model",
    "merge_rule_sets",
    "evaluate",
    "beside_rules_path",
    "key_lines",
    "line_of",
]

Severity = Literal["hold", "warn"]
Policy = Literal["pass", "warn", "hold"]  # what an unmeasurable rule does
_RANK = {"pass": 0, "warn": 1, "hold": 2}


# ----------------------------------------------------------------------------------------
# The file format: one pydantic model per check (extra keys forbidden)
# ----------------------------------------------------------------------------------------


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    check: str
    severity: Severity = "hold"
    severity_with_supports: Severity | None = None  # used instead when the job prints with supports


class _Unmeasurable(BaseModel):
    undetermined: Policy = "warn"  # when the value cannot be measured (no mesh, no persistence...)


class _Viewed(BaseModel):
    view: Literal["solid", "shell"] = "solid"  # printed solid, or the paper's filled shell


class _ZRanged(BaseModel):
    z_mm: tuple[float, float] | None = None  # [lo, hi] mm above the bed, layer centres inside
    layers: tuple[int, int] | None = None  # [first, last] layer numbers, inclusive

    @model_validator(mode="after")
    def _one_range(self):
        if self.z_mm is not None and self.layers is not None:
            raise ValueError("@layers: give z_mm or layers, not both")
        for key in ("z_mm", "layers"):
            rng = getattr(self, key)
            if rng is not None and rng[0] > rng[1]:
                raise ValueError(f"@{key}: must be [low, high], got {list(rng)}")
            if rng is not None and rng[0] < 0:
                raise ValueError(f"@{key}: starts below the bed (z 0, layer 0)")
        return self


class _Exactly(BaseModel):
    exactly: int | None = Field(None, ge=0)


class _AtMost(BaseModel):
    at_most: int | None = Field(None, ge=0)


class _AtLeast(BaseModel):
    at_least: int | None = Field(None, ge=0)


def _check_bounds(spec) -> None:
    given = {k: getattr(spec, k) for k in ("exactly", "at_least", "at_most") if getattr(spec, k, None) is not None}
    if not given:
        allowed = [k for k in ("exactly", "at_least", "at_most") if k in type(spec).model_fields]
        raise ValueError(f"needs one of {', '.join(allowed)}")
    if "exactly" in given and len(given) > 1:
        raise ValueError("@exactly: exactly cannot be combined with at_least or at_most")
    if "at_least" in given and "at_most" in given and given["at_least"] > given["at_most"]:
        raise ValueError("@at_least: at_least is larger than at_most")


class _Bounded(BaseModel):
    """A count check: one of exactly / at_least / at_most, consistent (`_check_bounds`).

    Listed first among a spec's bases, so its check runs after the others' (a bad z range is
    reported before a missing bound, as when each spec had its own copy of this validator).
    """

    @model_validator(mode="after")
    def _bounds(self):
        _check_bounds(self)
        return self


class WatertightSpec(_Spec, _Unmeasurable):
    check: Literal["watertight"]


class BodiesSpec(_Bounded, _Spec, _Viewed, _Exactly, _AtMost):
    check: Literal["bodies"]


class IslandsSpec(_Spec, _Viewed, _AtMost):
    check: Literal["islands"]
    at_most: int = Field(ge=0)


class HolesSpec(_Bounded, _Spec, _Viewed, _ZRanged, _Exactly, _AtLeast, _AtMost):
    check: Literal["holes_per_component"]
    component: Literal["every", "largest"] = "every"  # which components of each layer are held to it


class ComponentsSpec(_Bounded, _Spec, _Viewed, _ZRanged, _Exactly, _AtMost):
    check: Literal["components_per_layer"]


class CyclesSpec(_Bounded, _Spec, _Viewed, _Exactly, _AtMost):
    check: Literal["cycles"]


class VoidsSpec(_Spec, _AtMost):
    check: Literal["enclosed_voids"]
    at_most: int = Field(ge=0)


class ManifoldSpec(_Spec, _Unmeasurable):
    check: Literal["manifold"]


class BuildVolumeSpec(_Spec, _Unmeasurable):
    check: Literal["build_volume"]
    margin_mm: float = Field(0.0, ge=0)  # clearance kept free on every side


class MinHoleSpec(_Spec, _Unmeasurable, _Viewed, _ZRanged):
    check: Literal["min_hole_size"]
    min_area_mm2: float | None = Field(None, gt=0)
    min_diameter_mm: float | None = Field(None, gt=0)  # as the diameter of a circle of equal area

    @model_validator(mode="after")
    def _one_size(self):
        if (self.min_area_mm2 is None) == (self.min_diameter_mm is None):
            raise ValueError("give exactly one of min_area_mm2, min_diameter_mm")
        return self


class SameModelSpec(_Spec, _Unmeasurable):
    """A pair's G-code is of its model: enough layers' footprints overlap the aligned model's."""

    check: Literal["same_model"]
    min_iou: float = Field(gt=0, le=1)  # a layer overlaps when its intersection over union reaches this
    min_share: float = Field(gt=0, le=1)  # ... and this share of the G-code's layers must overlap


CHECKS: dict[str, type[_Spec]] = {
    "watertight": WatertightSpec,
    "bodies": BodiesSpec,
    "islands": IslandsSpec,
    "holes_per_component": HolesSpec,
    "components_per_layer": ComponentsSpec,
    "cycles": CyclesSpec,
    "enclosed_voids": VoidsSpec,
    "manifold": ManifoldSpec,
    "build_volume": BuildVolumeSpec,
    "min_hole_size": MinHoleSpec,
    "same_model": SameModelSpec,
}


if set(CHECKS) != set(MEASURES):  # a check needs a spec (rule files) and a measure (rule_checks)
    raise ImportError(f"rules.CHECKS and rule_checks.MEASURES differ: {sorted(set(CHECKS) ^ set(MEASURES))}")


class _Header(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str | None = None
    description: str | None = None
    models: list[str] = Field(default_factory=lambda: ["*"])  # file-name globs, case-insensitive

    @field_validator("models", mode="before")
    @classmethod
    def _one_glob(cls, value):
        return [value] if isinstance(value, str) else value  # models = "hub*.stl" means one glob


class _File(BaseModel):
    model_config = ConfigDict(extra="forbid")

    ruleset: _Header = Field(default_factory=_Header)
    rule: list[dict] = Field(default_factory=list)  # validated one by one, per check


# ----------------------------------------------------------------------------------------
# Normalised rules and rule sets (what merging and evaluation work on)
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rule:
    """One rule after validation; bounds are an interval so merged rules stay expressible.

    Attributes
    ----------
    lo, hi : int or None
        The allowed count interval [lo, hi] (None = unbounded) for counting checks;
        lo > hi means no value can pass (two merged rules contradict each other).
    min_area_mm2 : float or None
        For min_hole_size: the smallest hole area allowed, mm^2.
    origins : tuple of str
        "file:line" of every rule file entry merged into this rule.
    """

    name: str
    check: str
    severity: Severity = "hold"
    severity_with_supports: Severity | None = None
    undetermined: Policy = "warn"
    view: str | None = None
    z_mm: tuple[float, float] | None = None
    layers: tuple[int, int] | None = None
    component: str | None = None
    lo: int | None = None
    hi: int | None = None
    min_area_mm2: float | None = None
    margin_mm: float | None = None
    min_iou: float | None = None
    min_share: float | None = None
    origins: tuple[str, ...] = ()

    @property
    def scope(self) -> tuple:
        """Rules with equal scope merge into one."""
        return (self.check, self.view, self.z_mm, self.layers, self.component)

    def effective_severity(self, supports: bool) -> Severity:
        if supports and self.severity_with_supports is not None:
            return self.severity_with_supports
        return self.severity


@dataclass
class RuleSet:
    """Merged rules that apply to one model, the files they came from, and merge notes."""

    rules: list[Rule] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # e.g. a job's rule file tried to loosen a rule
    models: tuple[str, ...] = ("*",)  # globs of a single loaded file (merged sets: "*")
    name: str | None = None

    def applies_to(self, model_path: Path | str) -> bool:
        name = Path(model_path).name.lower()
        return any(fnmatch.fnmatchcase(name, glob.lower()) for glob in self.models)


def _to_rule(spec: _Spec, origin: str) -> Rule:
    lo = hi = None
    exactly = getattr(spec, "exactly", None)
    if exactly is not None:
        lo = hi = exactly
    else:
        lo = getattr(spec, "at_least", None)
        hi = getattr(spec, "at_most", None)
    area = getattr(spec, "min_area_mm2", None)
    diameter = getattr(spec, "min_diameter_mm", None)
    if diameter is not None:
        area = math.pi * diameter * diameter / 4.0
    return Rule(
        name=spec.name,
        check=spec.check,
        severity=spec.severity,
        severity_with_supports=spec.severity_with_supports,
        undetermined=getattr(spec, "undetermined", "warn"),
        view=getattr(spec, "view", None),
        z_mm=tuple(spec.z_mm) if getattr(spec, "z_mm", None) is not None else None,
        layers=tuple(spec.layers) if getattr(spec, "layers", None) is not None else None,
        component=getattr(spec, "component", None),
        lo=lo,
        hi=hi,
        min_area_mm2=area,
        margin_mm=getattr(spec, "margin_mm", None),
        min_iou=getattr(spec, "min_iou", None),
        min_share=getattr(spec, "min_share", None),
        origins=(origin,),
    )


# ----------------------------------------------------------------------------------------
# Loading, with the line of every key
# ----------------------------------------------------------------------------------------

def _describe(loc: tuple, data: dict) -> str:
    if len(loc) >= 2 and loc[0] == "rule" and isinstance(loc[1], int):
        rules = data.get("rule") or []
        name = rules[loc[1]].get("name") if loc[1] < len(rules) and isinstance(rules[loc[1]], dict) else None
        where = f"[[rule]] #{loc[1] + 1}" + (f" ({name!r})" if isinstance(name, str) else "")
        return f"key {'.'.join(str(p) for p in loc[2:])!r} in {where}" if len(loc) > 2 else where
    if loc and loc[0] == "ruleset":
        return f"key {'.'.join(str(p) for p in loc[1:])!r} in [ruleset]" if len(loc) > 1 else "[ruleset]"
    return f"key {'.'.join(str(p) for p in loc)!r}"


def _error(path: Path, lines: dict, data: dict, loc: tuple, message: str) -> RulesError:
    line = line_of(lines, loc)
    where = f"line {line}, " if line is not None else ""
    return RulesError(f"{where}{_describe(loc, data)}: {message}", str(path))


def _first_error(exc: ValidationError, prefix: tuple, allowed: list[str] | None) -> tuple[tuple, str]:
    errors = exc.errors(include_url=False)
    err = errors[0]
    loc = prefix + tuple(p for p in err["loc"] if p != "__root__")
    if err["type"] == "extra_forbidden":
        message = "unknown key" + (f" (allowed: {', '.join(allowed)})" if allowed else "")
    elif err["type"] == "missing":
        message = "missing required key"
    else:
        message = err["msg"].removeprefix("Value error, ")
        if message.startswith("@"):  # a cross-field check names the key it blames
            key, message = message[1:].split(": ", 1)
            loc = loc + (key,)
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more)"
    return loc, message


def load_rule_file(path: Path | str) -> RuleSet:
    """Read and validate one rule file.

    Raises
    ------
    RulesError
        One line, "FILE: line N, key 'K' in [[rule]] #i ('name'): problem", for unreadable
        files, invalid TOML, unknown keys, unknown checks and invalid values.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RulesError(f"cannot read rule file: {exc.__class__.__name__}: {exc}", str(path)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RulesError(f"invalid TOML: {exc}", str(path)) from None
    lines = key_lines(text)
    try:
        parsed = _File.model_validate(data)
    except ValidationError as exc:
        loc, message = _first_error(exc, (), None)
        if loc == ("rule",) and isinstance(data.get("rule"), dict):
            message = "write each rule as [[rule]] (an array of tables), not [rule]"
        elif loc and loc[0] == "ruleset" and "unknown key" in message:
            message += f" (allowed: {', '.join(_Header.model_fields)})"
        elif len(loc) == 1 and "unknown key" in message:
            message = "unknown top-level key (allowed: [ruleset], [[rule]])"
        raise _error(path, lines, data, loc, message) from None
    rules = []
    for index, entry in enumerate(parsed.rule):
        prefix = ("rule", index)
        check = entry.get("check")
        if check is None:
            raise _error(path, lines, data, prefix, f"missing key 'check' (one of: {', '.join(CHECKS)})")
        if check not in CHECKS:
            raise _error(path, lines, data, prefix + ("check",), f"unknown check {check!r} (one of: {', '.join(CHECKS)})")
        spec_type = CHECKS[check]
        try:
            spec = spec_type.model_validate(entry)
        except ValidationError as exc:
            loc, message = _first_error(exc, prefix, list(spec_type.model_fields))
            raise _error(path, lines, data, loc, message) from None
        rules.append(_to_rule(spec, f"{path}:{lines.get(prefix, '?')}"))
    return RuleSet(rules=_merge_rules([], rules, None)[0], files=[str(path)], models=tuple(parsed.ruleset.models),
                   name=parsed.ruleset.name)


# ----------------------------------------------------------------------------------------
# Merging: the strictest wins
# ----------------------------------------------------------------------------------------


def _max_sev(a: str, b: str) -> str:
    return a if _RANK[a] >= _RANK[b] else b


def _larger(a: float | None, b: float | None) -> float | None:
    return max((v for v in (a, b) if v is not None), default=None)


def _combine(base: Rule, extra: Rule) -> Rule:
    lo = max((v for v in (base.lo, extra.lo) if v is not None), default=None)
    hi = min((v for v in (base.hi, extra.hi) if v is not None), default=None)
    severity = _max_sev(base.severity, extra.severity)
    with_supports = _max_sev(base.effective_severity(True), extra.effective_severity(True))
    return replace(
        base,
        severity=severity,
        severity_with_supports=None if with_supports == severity else with_supports,
        undetermined=_max_sev(base.undetermined, extra.undetermined),
        lo=lo,
        hi=hi,
        min_area_mm2=_larger(base.min_area_mm2, extra.min_area_mm2),
        margin_mm=_larger(base.margin_mm, extra.margin_mm),
        min_iou=_larger(base.min_iou, extra.min_iou),
        min_share=_larger(base.min_share, extra.min_share),
        origins=base.origins + extra.origins,
    )


def _looser(base: Rule, extra: Rule) -> list[str]:
    """What `extra` asks for that is looser than `base` (and so is ignored)."""
    found = []
    if _RANK[extra.severity] < _RANK[base.severity]:
        found.append(f"severity {extra.severity} instead of {base.severity}")
    if _RANK[extra.effective_severity(True)] < _RANK[base.effective_severity(True)]:
        found.append(f"severity with supports {extra.effective_severity(True)} instead of {base.effective_severity(True)}")
    if _RANK[extra.undetermined] < _RANK[base.undetermined]:
        found.append(f"undetermined = {extra.undetermined} instead of {base.undetermined}")
    if base.lo is not None and (extra.lo is None or extra.lo < base.lo) or \
            base.hi is not None and (extra.hi is None or extra.hi > base.hi):
        found.append(f"{expectation(extra)} instead of {expectation(base)}")
    if base.min_area_mm2 is not None and (extra.min_area_mm2 or 0) < base.min_area_mm2:
        found.append(f"holes of at least {extra.min_area_mm2:.3g} mm^2 instead of {base.min_area_mm2:.3g} mm^2")
    if base.margin_mm is not None and (extra.margin_mm or 0) < base.margin_mm:
        found.append(f"a margin of {extra.margin_mm:g} mm instead of {base.margin_mm:g} mm")
    for key in ("min_iou", "min_share"):
        if getattr(base, key) is not None and (getattr(extra, key) or 0) < getattr(base, key):
            found.append(f"{key} = {getattr(extra, key):g} instead of {getattr(base, key):g}")
    return found


def _merge_rules(base: list[Rule], extra: list[Rule], extra_file: str | None) -> tuple[list[Rule], list[str]]:
    merged = list(base)
    notes = []
    index = {rule.scope: i for i, rule in enumerate(merged)}
    for rule in extra:
        i = index.get(rule.scope)
        if i is None:
            index[rule.scope] = len(merged)
            merged.append(rule)
            continue
        if extra_file is not None:
            for what in _looser(merged[i], rule):
                notes.append(f"{extra_file}: rule {rule.name!r} cannot loosen {merged[i].name!r} ({what}); "
                             "the configured rule stands")
        merged[i] = _combine(merged[i], rule)
    return merged, notes


def merge_rule_sets(sets: list[RuleSet], *, tighten_only: list[RuleSet] = ()) -> RuleSet:
    """Merge rule sets (the strictest wins), then the job's own sets, which may only tighten.

    Parameters
    ----------
    sets : list of RuleSet
        Configured rule sets that apply together; their rules combine freely.
    tighten_only : list of RuleSet
        Rule sets from beside the job: merged the same way, and every attempt to loosen a
        configured rule is recorded in `RuleSet.notes` (the configured rule stands).
    """
    rules: list[Rule] = []
    files: list[str] = []
    notes: list[str] = []
    for rule_set in sets:
        rules, _ = _merge_rules(rules, rule_set.rules, None)
        files += rule_set.files
        notes += rule_set.notes
    for rule_set in tighten_only:
        rules, found = _merge_rules(rules, rule_set.rules, ", ".join(rule_set.files))
        files += rule_set.files
        notes += rule_set.notes + found
    return RuleSet(rules=rules, files=files, notes=notes)


def load_rule_set(paths: list[Path]) -> RuleSet:
    """Load rule files and merge them all (the strictest wins), whatever their model globs."""
    return merge_rule_sets([load_rule_file(p) for p in paths])


def beside_rules_path(model_path: Path | str) -> Path:
    """``parts/hub.stl`` -> ``parts/hub.rules.toml`` (a trailing .gz is dropped first)."""
    model_path = Path(model_path)
    name = model_path.name
    if name.lower().endswith(".gz"):
        name = name[:-3]
    stem = name.rsplit(".", 1)[0] if "." in name else name
    return model_path.with_name(f"{stem}.rules.toml")


def rules_for_model(model_path: Path, configured: list[Path]) -> RuleSet:
    """The rules that apply to one model: configured files whose globs match its name, tightened
    by ``<stem>.rules.toml`` beside it (which may only tighten).

    Raises
    ------
    RulesError
        When any of these files is malformed (the daemon holds the job with that message).
    """
    matching = [rs for rs in (load_rule_file(p) for p in configured) if rs.applies_to(model_path)]
    beside = beside_rules_path(model_path)
    job_sets = [load_rule_file(beside)] if beside.is_file() else []
    return merge_rule_sets(matching, tighten_only=job_sets)


# ----------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------


def evaluate(report: AnalysisReport, rule_set: RuleSet, *, supports: bool = False) -> Verdict:
    """Judge a report against a rule set.

    Parameters
    ----------
    report : AnalysisReport
    rule_set : RuleSet
    supports : bool
        The job prints with supports: rules with ``severity_with_supports`` use it.

    Returns
    -------
    Verdict
        ``hold`` when any rule of effective severity hold fails; every rule's measured value,
        expectation, pass/fail and sentence; failed warn rules and merge notes as warnings.
        An unmeasurable rule follows its ``undetermined`` policy: pass, warn or hold.
    """
    results: list[RuleResult] = []
    reasons: list[str] = []
    warnings: list[str] = list(rule_set.notes)
    for rule in rule_set.rules:
        measure = measure_rule(report, rule)
        severity = rule.effective_severity(supports or measure.supported)
        if measure.passed is None:
            passed = rule.undetermined == "pass"
            severity = severity if passed else rule.undetermined  # the rule's policy decides alone
        else:
            passed = measure.passed
        sentence = measure.sentence
        if not passed and supports and not measure.supported and severity != rule.severity:
            sentence += " (printed with supports)"  # the user's --supports is what lowered it
        results.append(RuleResult(name=rule.name, severity=severity, measured=measure.measured,
                                  expected=expectation(rule), passed=passed, sentence=sentence,
                                  origins=list(rule.origins), check=rule.check))
        if not passed:
            (reasons if severity == "hold" else warnings).append(f"{rule.name}: {sentence}")
    return Verdict(decision="hold" if reasons else "release", reasons=reasons, warnings=warnings,
                   rules=results, rule_files=list(rule_set.files))
