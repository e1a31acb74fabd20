"""The advisory rule (gatekeeper/policy.py): which hold reasons are advice, which are safety."""

from __future__ import annotations

import pytest

from gatekeeper.config import config_from_text
from gatekeeper.daemon.job_bytes import BytesChanged
from gatekeeper.errors import ConfigError, GcodeError, ModelError
from gatekeeper.policy import ADVICE, SAFETY, Hold, advisory_verdict, classify, error_hold, would_hold_line
from gatekeeper.results import RuleResult, Verdict


def _rule(name, sentence, check=None, passed=False, severity="hold"):
    return RuleResult(name=name, severity=severity, measured=None, expected="", passed=passed, sentence=sentence,
                      check=check)


WATERTIGHT = _rule("watertight", "air inside reaches the outside at layer 40", check="watertight")
ISLANDS = _rule("no islands", "a part starts in mid-air at layer 15", check="islands")
TOO_BIG = _rule("fits", "the part is 300 mm tall, the build volume 220 mm", check="build_volume")
HOT = _rule("gcode.hotend_temperature", "line 13 sets the hotend to 320 °C, above the printer's limit of 305 °C")


def _verdict(reasons, rules):
    return Verdict(decision="hold" if reasons else "release", reasons=reasons, rules=rules, warnings=["thin wall"])


def test_rule_file_rules_are_advice_and_checks_safety():
    v = _verdict(["watertight: air inside reaches the outside at layer 40",
                  "toolpaths: no islands: a part starts in mid-air at layer 15",
                  "line 13 sets the hotend to 320 °C, above the printer's limit of 305 °C",
                  "fits: the part is 300 mm tall, the build volume 220 mm"], [WATERTIGHT, ISLANDS, HOT, TOO_BIG])
    assert [(h.rule, h.kind) for h in classify(v)] == [
        ("watertight", ADVICE), ("no islands", ADVICE), ("gcode.hotend_temperature", SAFETY), ("fits", SAFETY)]


def test_a_reason_no_rule_explains_is_safety_under_its_given_name_or_other():
    v = _verdict(["the model is only 0.05 mm across", "something new"], [WATERTIGHT])
    holds = classify(v, named={"the model is only 0.05 mm across": "extent"})
    assert holds == [Hold("extent", SAFETY, "the model is only 0.05 mm across"), Hold("other", SAFETY, "something new")]


def test_a_passed_or_warning_rule_explains_no_reason():
    passed = _rule("watertight", "air inside reaches the outside at layer 40", check="watertight", passed=True)
    warned = _rule("watertight", "air inside reaches the outside at layer 40", check="watertight", severity="warn")
    v = _verdict(["watertight: air inside reaches the outside at layer 40"], [passed, warned])
    assert classify(v)[0].kind == SAFETY


def test_advisory_releases_only_a_job_held_on_advice_alone():
    reasons = ["watertight: air inside reaches the outside at layer 40", "no islands: a part starts in mid-air at layer 15"]
    v = _verdict(reasons, [WATERTIGHT, ISLANDS])
    released = advisory_verdict(v, classify(v))
    assert released.decision == "release" and released.reasons == [] and released.would_hold == reasons
    assert released.warnings == [would_hold_line(reasons), "thin wall"]
    assert would_hold_line(reasons) == "advisory mode: this job would have been held: " + "; ".join(reasons)
    unsafe = _verdict(reasons + [HOT.sentence], [WATERTIGHT, ISLANDS, HOT])
    assert advisory_verdict(unsafe, classify(unsafe)) is None
    clean = _verdict([], [])
    assert advisory_verdict(clean, classify(clean)) is None


def test_errors_are_safety_named_by_their_class():
    assert error_hold(BytesChanged("changed after it was claimed", "a.gcode")).rule == "changed after claim"
    assert error_hold(GcodeError("line 3 is not UTF-8", "a.gcode")) == Hold("bad G-code", SAFETY,
                                                                              "a.gcode: line 3 is not UTF-8")
    assert error_hold(ModelError("truncated")).rule == "bad model"
    assert error_hold(RuntimeError("x")).rule == "bad input"


def test_the_mode_is_enforce_unless_the_config_says_advisory():
    assert config_from_text("").policy.mode == "enforce"
    assert config_from_text('[policy]\nmode = "advisory"\n').policy.mode == "advisory"
    with pytest.raises(ConfigError, match=r"^c.toml: line 2: policy.mode: Input should be 'enforce' or 'advisory'"):
        config_from_text('[policy]\nmode = "warn"\n', source="c.toml")


def _judge(tmp_path, policy: str, **resolution):
    from gatekeeper.daemon.worker import JudgeRequest, judge
    from gatekeeper.samples import leaky_box

    model = tmp_path / "box.stl"
    leaky_box().export(model)
    return judge(JudgeRequest(job_id=1, name="box", model_path=str(model), gcode_path=None, profile="generic",
                              reports_prefix=str(tmp_path / "reports" / "box"), reports=["json"], policy=policy,
                              cli_resolution={"layer_height_mm": 0.5, "xy_mm": 0.5, **resolution}))


def test_the_worker_releases_advice_in_advisory_mode_and_holds_a_model_too_large(tmp_path):
    enforce = _judge(tmp_path, "enforce")
    assert enforce.decision == "hold" and enforce.would_hold == []
    assert [(h["rule"], h["kind"]) for h in enforce.holds] == [("watertight", ADVICE)]
    advisory = _judge(tmp_path, "advisory")
    assert advisory.decision == "release" and advisory.reasons == [] and advisory.would_hold == enforce.reasons
    assert advisory.holds == enforce.holds and advisory.warnings[0] == would_hold_line(enforce.reasons)
    too_large = _judge(tmp_path, "advisory", build_volume_mm=[10.0, 10.0, 10.0])
    assert too_large.decision == "hold" and too_large.would_hold == []
    assert [(h["rule"], h["kind"]) for h in too_large.holds][0] == ("extent", SAFETY), too_large.holds
