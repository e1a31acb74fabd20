"""Rule files: validation errors that name file, line and key; merging; globs; tighten-only job rules."""

from __future__ import annotations

from pathlib import Path

import pytest

from gatekeeper.errors import RulesError
from gatekeeper.rules import (beside_rules_path, evaluate, key_lines, load_rule_file, load_rule_set,
                              merge_rule_sets, rules_for_model)
from test_rules_eval import make_report

ROOT = Path(__file__).resolve().parents[1]

GOOD = """\
# a comment
[ruleset]
name = "hub"
models = ["hub*.stl"]

[[rule]]
name = "sealed"
check = "watertight"

[[rule]]
name = "bore"
check = "holes_per_component"
exactly = 1
z_mm = [0, 40]
"""


def write(tmp_path, text, name="r.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path):
    with pytest.raises(RulesError) as info:
        load_rule_file(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    return message


def test_key_lines_counts_array_tables():
    lines = key_lines(GOOD)
    assert lines[("ruleset",)] == 2 and lines[("ruleset", "models")] == 4
    assert lines[("rule", 0)] == 6 and lines[("rule", 1, "exactly")] == 13 and lines[("rule", 1, "z_mm")] == 14


def test_key_lines_dotted_keys_stand_under_each_prefix():
    lines = key_lines('ruleset.name = "a"\nruleset.models = ["*.stl"]\n[a . "b.c"]\nd = 1\n')
    assert lines[("ruleset",)] == 1 and lines[("ruleset", "models")] == 2
    assert lines[("a",)] == 3 and lines[("a", "b.c", "d")] == 4


def test_key_lines_skips_multiline_strings():
    text = 'a = """\nb = 1\n"""\nc = 2\n'
    lines = key_lines(text)
    assert ("b",) not in lines and lines[("c",)] == 4


def test_unknown_key_names_line_and_key(tmp_path):
    path = write(tmp_path, GOOD.replace("exactly = 1", "exaclty = 1"))
    message = error_of(path)
    assert "line 13" in message and "'exaclty'" in message and "unknown key" in message and "'bore'" in message


def test_unknown_check(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace('"watertight"', '"watertite"')))
    assert "line 8" in message and "unknown check 'watertite'" in message


def test_missing_name(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace('name = "sealed"\n', "")))
    assert "line 6" in message and "'name'" in message and "missing" in message


def test_bad_value_and_bad_severity(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace("exactly = 1", "exactly = -1")))
    assert "line 13" in message and "'exactly'" in message
    message = error_of(write(tmp_path, GOOD.replace('check = "watertight"', 'check = "watertight"\nseverity = "stop"')))
    assert "line 9" in message and "'severity'" in message


def test_contradictory_bounds(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace("exactly = 1", "exactly = 1\nat_most = 3")))
    assert "exactly cannot be combined" in message and "line 13" in message and "'exactly'" in message
    message = error_of(write(tmp_path, GOOD.replace("exactly = 1\n", "")))
    assert "needs one of exactly, at_least, at_most" in message


def test_both_ranges_is_an_error(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace("z_mm = [0, 40]", "z_mm = [0, 40]\nlayers = [0, 3]")))
    assert "z_mm or layers" in message
    message = error_of(write(tmp_path, GOOD.replace("z_mm = [0, 40]", "z_mm = [40, 0]")))
    assert "[low, high]" in message and "line 14" in message


def test_unknown_header_and_top_level_keys(tmp_path):
    message = error_of(write(tmp_path, GOOD.replace('name = "hub"', 'nmae = "hub"')))
    assert "line 3" in message and "'nmae'" in message and "[ruleset]" in message
    message = error_of(write(tmp_path, "rules_version = 2\n" + GOOD))
    assert "line 1" in message and "'rules_version'" in message


def test_invalid_toml_and_missing_file(tmp_path):
    message = error_of(write(tmp_path, "[[rule]\nname = 1\n"))
    assert "invalid TOML" in message and "line 1" in message
    with pytest.raises(RulesError, match="cannot read rule file"):
        load_rule_file(tmp_path / "absent.toml")


def test_wrong_key_for_a_check(tmp_path):
    # islands allow only at_most: at_least is an unknown key, not silently ignored
    message = error_of(write(tmp_path, '[[rule]]\nname="i"\ncheck="islands"\nat_most=0\nat_least=0\n'))
    assert "line 5" in message and "'at_least'" in message and "unknown key" in message


def test_merge_strictest_wins(tmp_path):
    a = write(tmp_path, '[[rule]]\nname="few"\ncheck="bodies"\nat_most=3\nseverity="warn"\n', "a.toml")
    b = write(tmp_path, '[[rule]]\nname="fewer"\ncheck="bodies"\nat_most=1\n', "b.toml")
    merged = load_rule_set([a, b])
    assert len(merged.rules) == 1
    rule = merged.rules[0]
    assert (rule.hi, rule.severity) == (1, "hold") and len(rule.origins) == 2
    verdict = evaluate(make_report(bodies=2), merged)
    assert verdict.decision == "hold"
    assert verdict.rules[0].origins == [f"{a}:1", f"{b}:1"]  # where the merged rule came from
    # different scopes stay separate rules
    c = write(tmp_path, '[[rule]]\nname="shell"\ncheck="bodies"\nat_most=5\nview="shell"\n', "c.toml")
    assert len(load_rule_set([a, c]).rules) == 2


def test_contradictory_merge_can_never_pass(tmp_path):
    a = write(tmp_path, '[[rule]]\nname="one"\ncheck="bodies"\nexactly=1\n', "a.toml")
    b = write(tmp_path, '[[rule]]\nname="two"\ncheck="bodies"\nexactly=2\n', "b.toml")
    merged = load_rule_set([a, b])
    for bodies in (1, 2):
        result = evaluate(make_report(bodies=bodies), merged).rules[0]
        assert not result.passed and result.expected.startswith("impossible")


def test_globs_select_configured_files(tmp_path):
    hub_rules = write(tmp_path, GOOD, "hub.toml")
    default = ROOT / "rules" / "default.toml"
    for_hub = rules_for_model(tmp_path / "HUB_v2.stl", [default, hub_rules])
    # "sealed" has the scope of the default's "watertight": they merge into one rule
    assert {r.name for r in for_hub.rules} == {"watertight", "no islands", "no sealed cavities", "same model", "bore"}
    assert len([r for r in for_hub.rules if r.check == "watertight"][0].origins) == 2
    for_other = rules_for_model(tmp_path / "bracket.stl", [default, hub_rules])
    assert {r.name for r in for_other.rules} == {"watertight", "no islands", "no sealed cavities", "same model"}
    assert for_other.files == [str(default)]


def test_job_rules_tighten(tmp_path):
    default = ROOT / "rules" / "default.toml"
    model = tmp_path / "part.stl"
    beside_rules_path(model).write_text('[[rule]]\nname="one body"\ncheck="bodies"\nexactly=1\n')
    rs = rules_for_model(model, [default])
    assert {r.name for r in rs.rules} == {"watertight", "no islands", "no sealed cavities", "same model", "one body"}
    assert evaluate(make_report(bodies=2), rs).decision == "hold"
    assert rs.files[-1] == str(tmp_path / "part.rules.toml")


def test_job_rules_cannot_loosen(tmp_path):
    default = ROOT / "rules" / "default.toml"
    model = tmp_path / "part.stl"
    beside_rules_path(model).write_text(
        '[[rule]]\nname="let islands through"\ncheck="islands"\nat_most=10\nseverity="warn"\n'
        '[[rule]]\nname="any seal"\ncheck="watertight"\nseverity="warn"\nundetermined="pass"\n')
    rs = rules_for_model(model, [default])
    verdict = evaluate(make_report(islands=3), rs)
    assert verdict.decision == "hold"
    islands = [r for r in verdict.rules if r.name == "no islands"][0]
    assert islands.expected == "at most 0" and islands.severity == "hold"
    assert any("cannot loosen 'no islands'" in w for w in verdict.warnings)
    assert any("cannot loosen 'watertight'" in w and "undetermined" in w for w in verdict.warnings)
    assert evaluate(make_report(watertight=None), rs).rules[0].severity == "warn"  # not "pass"


def test_malformed_job_rules_raise(tmp_path):
    model = tmp_path / "part.stl"
    beside_rules_path(model).write_text('[[rule]]\nname="x"\ncheck="bodies"\nexatly=1\n')
    with pytest.raises(RulesError, match=r"part\.rules\.toml: line 4"):
        rules_for_model(model, [ROOT / "rules" / "default.toml"])


def test_beside_path_names():
    assert beside_rules_path(Path("q/hub.stl")) == Path("q/hub.rules.toml")
    assert beside_rules_path(Path("q/scan.ply.gz")) == Path("q/scan.rules.toml")
    assert beside_rules_path(Path("q/plate.gcode")) == Path("q/plate.rules.toml")


def test_shipped_rule_files_all_load():
    files = [ROOT / "rules" / "default.toml", *sorted((ROOT / "rules" / "examples").glob("*.toml"))]
    assert len(files) >= 3
    for path in files:
        assert load_rule_file(path).rules, path


def test_merge_empty_sets():
    merged = merge_rule_sets([])
    assert merged.rules == [] and evaluate(make_report(), merged).decision == "release"


def test_models_may_be_one_glob(tmp_path):
    path = write(tmp_path, '[ruleset]\nmodels = "hub*.stl"\n[[rule]]\nname="w"\ncheck="watertight"\n')
    rs = load_rule_file(path)
    assert rs.applies_to("parts/Hub-2.STL") and not rs.applies_to("bracket.stl")
    message = error_of(write(tmp_path, '[ruleset]\nmodels = 3\n'))
    assert "line 2" in message and "'models'" in message


def test_single_bracket_rule_table_is_explained(tmp_path):
    message = error_of(write(tmp_path, '# one rule\n[rule]\nname = "w"\ncheck = "watertight"\n'))
    assert "line 2" in message and "[[rule]]" in message
