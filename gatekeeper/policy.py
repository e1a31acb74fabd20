"""What a hold reason is (advice or safety), and the advisory mode's verdict: the one place of that rule.

`[policy] mode = "advisory"` releases a job whose every hold reason is *advice*: a failed rule
of a rule file (rules/*.toml: the topology and quality checks of rule_checks.py, such as
watertight or no islands), except the checks in `SAFETY_RULE_CHECKS`. Everything else is
*safety* and is held in either mode: the G-code checks (temperatures over the profile's limits,
the build volume, a forbidden command, framing, a truncated file, another printer or nozzle),
a model that does not fit or was not measured, and any file that cannot be read or changed
after it was claimed. A reason no rule result explains is safety: a hold is never released
because it could not be classified. docs/daemon.md ("Advisory mode") says the same for users.
May import: results (pure; no daemon, no printer).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from gatekeeper.results import RuleResult, Verdict

__all__ = ["ADVICE", "SAFETY", "SAFETY_RULE_CHECKS", "NOT_READ", "RELEASE_CHECK", "Hold", "kind_of", "classify", "error_hold",
           "advisory_verdict", "would_hold_line"]

ADVICE, SAFETY = "advice", "safety"
# Rule-file checks that guard the machine rather than the print: a part larger than the build volume.
SAFETY_RULE_CHECKS = frozenset({"build_volume"})
OTHER = "other"  # the rule key of a reason no rule result explains
NOT_READ = "not read"  # the rule key of a file held unread (a link, a FIFO, too large, unreadable)
RELEASE_CHECK = "release check"  # the rule key of a hold just before sending (another printer, changed bytes)
# The rule key of a job the judging stopped with an error, by the error's class (its first match up the MRO).
_ERROR_RULES = {"BytesChanged": "changed after claim", "NotRegularFile": NOT_READ, "GcodeError": "bad G-code",
                "ModelError": "bad model", "RulesError": "bad rule file", "ProfileError": "bad profile",
                "ResolutionError": "bad resolution"}


@dataclass(frozen=True)
class Hold:
    """One reason a job is (or would be) held: `rule` names it for `gatekeeper jobs stats`."""

    rule: str  # the rule's or check's name ("watertight", "gcode.hotend_temperature", "extent")
    kind: str  # ADVICE or SAFETY
    sentence: str  # the reason as the verdict words it

    def as_dict(self) -> dict:
        return asdict(self)


def kind_of(result: RuleResult) -> str:
    """ADVICE for a rule of a rule file (it has a `check`) outside SAFETY_RULE_CHECKS, else SAFETY."""
    check = getattr(result, "check", None)
    return ADVICE if check is not None and check not in SAFETY_RULE_CHECKS else SAFETY


def _explains(result: RuleResult, reason: str) -> bool:
    # a rule file's reason reads "name: sentence", a check's "sentence"; a prefix ("toolpaths: ") may precede either
    return reason == result.sentence or reason.endswith(f": {result.sentence}")


def classify(verdict: Verdict, named: dict[str, str] | None = None) -> list[Hold]:
    """Each of `verdict.reasons` as a Hold, in order.

    Parameters
    ----------
    verdict : Verdict
        Its failed hold `rules` explain its reasons.
    named : dict or None
        reason -> rule key for reasons no rule result words (the model's extent): SAFETY.

    Returns
    -------
    list of Hold
        A reason neither explained nor named is ``Hold("other", SAFETY, reason)``.
    """
    failed = [r for r in verdict.rules if not r.passed and r.severity == "hold"]
    holds = []
    for reason in verdict.reasons:
        result = next((r for r in failed if _explains(r, reason)), None)
        if result is not None:
            holds.append(Hold(result.name, kind_of(result), reason))
        else:
            holds.append(Hold((named or {}).get(reason, OTHER), SAFETY, reason))
    return holds


def error_hold(exc: Exception) -> Hold:
    """The Hold of a job whose judging raised `exc` (a GatekeeperError): always SAFETY."""
    rule = next((_ERROR_RULES[c.__name__] for c in type(exc).__mro__ if c.__name__ in _ERROR_RULES), "bad input")
    return Hold(rule, SAFETY, str(exc))


def would_hold_line(reasons: list[str]) -> str:
    """The sentence an advisory release carries in its report, its journal entry and its log line."""
    return "advisory mode: this job would have been held: " + "; ".join(reasons)


def advisory_verdict(verdict: Verdict, holds: list[Hold]) -> Verdict | None:
    """The verdict advisory mode gives a held job whose every reason is advice (None: it stays held).

    The release keeps the reasons in ``would_hold`` and says so first among its warnings.
    """
    if verdict.decision != "hold" or not holds or any(h.kind != ADVICE for h in holds):
        return None
    return verdict.model_copy(update={"decision": "release", "reasons": [], "would_hold": list(verdict.reasons),
                                      "warnings": [would_hold_line(verdict.reasons)] + list(verdict.warnings)})
