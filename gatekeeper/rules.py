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

Vocabulary (../shared/TOPOLOGY.md): a *hole* is H1 of one layer component (the paper's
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
from gatekeeper.toml_lines import key_lines, line_of
from gatekeeper.results import AnalysisReport, ComponentInfo, GraphSummary, RuleResult, Verdict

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
}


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
        min_area_mm2=max((v for v in (base.min_area_mm2, extra.min_area_mm2) if v is not None), default=None),
        margin_mm=max((v for v in (base.margin_mm, extra.margin_mm) if v is not None), default=None),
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
        found.append(f"{_expectation(extra)} instead of {_expectation(base)}")
    if base.min_area_mm2 is not None and (extra.min_area_mm2 or 0) < base.min_area_mm2:
        found.append(f"holes of at least {extra.min_area_mm2:.3g} mm^2 instead of {base.min_area_mm2:.3g} mm^2")
    if base.margin_mm is not None and (extra.margin_mm or 0) < base.margin_mm:
        found.append(f"a margin of {extra.margin_mm:g} mm instead of {base.margin_mm:g} mm")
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


@dataclass
class _Measure:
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
    islands = sorted(view.island_nodes, key=lambda i: (i.layer, i.component))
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


def _expectation(rule: Rule) -> str:
    check = rule.check
    if check == "watertight":
        return "watertight"
    if check == "manifold":
        return "a closed manifold mesh"
    if check == "build_volume":
        return "fits the build volume" + (f" with {rule.margin_mm:g} mm to spare" if rule.margin_mm else "")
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


def _within(rule: Rule, value: int) -> bool:
    return (rule.lo is None or value >= rule.lo) and (rule.hi is None or value <= rule.hi)


def _graph(report: AnalysisReport, rule: Rule) -> tuple[GraphSummary, str]:
    if rule.view == "shell" or report.solid is None:
        label = "filled shell" if rule.view == "shell" else "filled shell (no solid view in this report)"
        return report.filled, label
    return report.solid, "printed solid"


def _layer_selection(report: AnalysisReport, rule: Rule) -> tuple[list[int], str]:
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


def _measure(report: AnalysisReport, rule: Rule) -> _Measure:
    check = rule.check
    expected = _expectation(rule)
    if check == "watertight":
        tight = report.empty.watertight
        if tight is None:
            return _Measure(None, None, "watertightness could not be decided: a bare point cloud has no inside, "
                            "no air is enclosed, and its walls are only a cell or two thick at this resolution")
        if tight:
            return _Measure(True, True, "The print is watertight: no inside air reaches the outside air.")
        return _Measure(False, False, _leak_sentence(report.empty))
    if check == "manifold":
        ref = report.reference
        if not ref.applicable or ref.manifold is None:
            return _Measure(None, None, f"The mesh check does not apply ({ref.status}): there is no mesh to test.")
        if ref.manifold:
            genus = f", genus {ref.genus}" if ref.genus is not None else ""
            return _Measure(True, True, f"{ref.engine} finds a closed manifold mesh{genus}.")
        return _Measure(False, False, f"{ref.engine} rejects the mesh: {ref.status}.")
    if check == "enclosed_voids":
        voids = report.empty.enclosed_voids
        ok = _within(rule, voids)
        sentence = (f"{voids} sealed cavit{'y' if voids == 1 else 'ies'} inside the part (air enclosed by the print "
                    "but outside the model; resin would be trapped there)")
        return _Measure(voids, ok, sentence + ("" if ok or rule.hi == 0 else f" (expected {expected})"))
    if check == "build_volume":
        volume = report.resolution.build_volume_mm
        (x0, y0, z0), (x1, y1, z1) = report.model.bounds_mm
        size = [x1 - x0, y1 - y0, z1 - z0]
        measured = " x ".join(f"{s:.1f}" for s in size) + " mm"
        if not volume:
            return _Measure(measured, None, "No build volume is known (no profile, printer or CLI value).")
        margin = rule.margin_mm or 0.0
        too_big = [axis for axis, s, v in zip("xyz", size, volume) if s + 2 * margin * (axis != "z") > v + 1e-9]
        vol = " x ".join(f"{v:g}" for v in volume) + " mm"
        if too_big:
            return _Measure(measured, False, f"The model ({measured}) does not fit the build volume ({vol}) "
                            f"along {', '.join(too_big)}.")
        return _Measure(measured, True, f"The model ({measured}) fits the build volume ({vol}).")

    graph, view = _graph(report, rule)
    if check == "bodies":
        ok = _within(rule, graph.bodies)
        return _Measure(graph.bodies, ok, f"The {view} has {graph.bodies} separate bod{'y' if graph.bodies == 1 else 'ies'} "
                        f"(expected {expected}).")
    if check == "cycles":
        ok = _within(rule, graph.cycles)
        return _Measure(graph.cycles, ok, f"The Mapper graph of the {view} has {graph.cycles} cycle(s), "
                        f"places where the part splits and rejoins (expected {expected}).")
    if check == "islands":
        ok = _within(rule, graph.islands)
        if ok:
            return _Measure(graph.islands, ok, f"The {view} has {graph.islands} island(s) starting in mid-air "
                            f"(expected {expected}).")
        # G-code jobs know whether support material lies below each island
        supported = bool(graph.island_nodes) and all(i.supported is True for i in graph.island_nodes)
        sentence = "; ".join(_island_sentences(graph, supported))
        return _Measure(graph.islands, ok, sentence + ("" if rule.hi == 0 else f" (expected {expected})"),
                        supported=supported)

    # per-layer checks
    if _no_layers(graph, report):
        return _Measure(None, None, f"The report holds no per-layer components of the {view}, so this rule "
                        "cannot be checked.")
    chosen, where = _layer_selection(report, rule)
    within = f" in {where}" if where else ""  # "" = the whole model
    per_layer = _layer_components(graph)
    dz = report.resolution.layer_height_mm
    if check == "components_per_layer":
        if not chosen:
            return _Measure(None, False, f"No layer of the model lies{within}.")
        counts = [len(per_layer.get(i, [])) for i in chosen]
        bad = [(i, c) for i, c in zip(chosen, counts) if not _within(rule, c)]
        if bad:
            i, c = bad[0]
            return _Measure(_span(counts), False, f"Layer {i} (z {i * dz:.2f} mm) of the {view} has {c} component(s), "
                            f"expected {expected}; {len(bad)} of {len(chosen)} layers{within} fail.")
        return _Measure(_span(counts), True, f"Every layer{within} of the {view} has {expected} component(s).")
    comps = []  # (layer, component)
    for i in chosen:
        layer_comps = per_layer.get(i, [])
        if rule.component == "largest" and layer_comps:
            layer_comps = [max(layer_comps, key=lambda c: c.cells)]
        comps += [(i, c) for c in layer_comps]
    if check == "holes_per_component":
        if not comps:
            return _Measure(None, False, f"The {view} has no component{within}.")
        holes = [c.holes for _, c in comps]
        bad = [(i, c) for i, c in comps if not _within(rule, c.holes)]
        which = "the largest component of each layer" if rule.component == "largest" else "every component"
        if bad:
            i, c = bad[0]
            return _Measure(_span(holes), False, f"Component {c.id} of layer {i} (z {i * dz:.2f} mm) in the {view} has "
                            f"{c.holes} hole(s), expected {expected}; {len(bad)} of {len(comps)} components{within} "
                            "fail.")
        return _Measure(_span(holes), True, f"{which.capitalize()}{within} of the {view} has {expected} hole(s).")
    if check == "min_hole_size":
        with_holes = [(i, c) for i, c in comps if c.holes > 0]
        if any(c.hole_sizes is None for _, c in with_holes):
            return _Measure(None, None, "Hole sizes were not measured (run the analysis with persistence).")
        sizes = [(h.area_mm2, i, h) for i, c in with_holes for h in c.hole_sizes]
        if not sizes:
            return _Measure(None, True, f"The {view} has no hole{within}.")
        area, i, hole = min(sizes, key=lambda s: s[0])
        small = [s for s in sizes if s[0] < rule.min_area_mm2]
        if small:
            return _Measure(round(area, 4), False, f"A hole of {area:.3g} mm^2 in layer {i} (z {i * dz:.2f} mm) at "
                            f"x {hole.centroid_mm[0]:.1f}, y {hole.centroid_mm[1]:.1f} mm is smaller than "
                            f"{rule.min_area_mm2:.3g} mm^2; {len(small)} of {len(sizes)} holes are.")
        return _Measure(round(area, 4), True, f"The smallest hole{within} is {area:.3g} mm^2, at least "
                        f"{rule.min_area_mm2:.3g} mm^2.")
    raise AssertionError(f"unhandled check {check}")  # CHECKS and _measure are kept in step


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
        measure = _measure(report, rule)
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
                                  expected=_expectation(rule), passed=passed, sentence=sentence,
                                  origins=list(rule.origins)))
        if not passed:
            (reasons if severity == "hold" else warnings).append(f"{rule.name}: {sentence}")
    return Verdict(decision="hold" if reasons else "release", reasons=reasons, warnings=warnings,
                   rules=results, rule_files=list(rule_set.files))
