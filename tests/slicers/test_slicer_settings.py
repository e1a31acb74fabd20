"""The slicer settings of the test bed: Cura's setting stack, PrusaSlicer's preset flattening, the fit."""

from __future__ import annotations

import json

import pytest

import slicing
from programs import unavailable
from cura_settings import CuraStack, expand_gcode_tokens, setting_values
from prusa_presets import flatten, preset_ini, read_bundle


def _write_json(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


@pytest.fixture
def cura_tree(tmp_path):
    """A tiny Cura resources folder: fdmprinter, a machine inheriting it, an extruder, a quality."""
    _write_json(tmp_path / "definitions/fdmprinter.def.json", {"settings": {"machine": {"type": "category", "children": {
        "line_width": {"type": "float", "default_value": 0.4, "value": "machine_nozzle_size"},
        "wall_thickness": {"type": "float", "default_value": 1.0, "value": "line_width * 3"},
        "wall_line_count": {"type": "int", "default_value": 9,
                            "value": "max(1, round(wall_thickness / resolveOrValue('line_width')))"},
        "layer_height": {"type": "float", "default_value": 0.1},
        "machine_start_gcode": {"type": "str", "default_value": "M104 S{temp}\nG28 {unknown}"},
        "temp": {"type": "float", "default_value": 200, "value": "max(extruderValues('base_temp')) + 5"},
        "base_temp": {"type": "float", "default_value": 190}}}}})
    _write_json(tmp_path / "definitions/fdmextruder.def.json", {"settings": {"extruder": {"type": "category", "children": {
        "machine_nozzle_size": {"type": "float", "default_value": 0.4}}}}})
    _write_json(tmp_path / "definitions/box.def.json", {"inherits": "fdmprinter",
                "metadata": {"machine_extruder_trains": {"0": "box_extruder_0"}},
                "overrides": {"wall_thickness": {"default_value": 5.0}, "layer_height": {"default_value": 0.3}}})
    _write_json(tmp_path / "extruders/box_extruder_0.def.json", {"inherits": "fdmextruder",
                "overrides": {"machine_nozzle_size": {"default_value": 0.6}}})
    (tmp_path / "quality").mkdir()
    (tmp_path / "quality/q.inst.cfg").write_text("[general]\nname = q\n[values]\nlayer_height = 0.2\n"
                                                "wall_thickness = =line_width * 2\n")
    return tmp_path


def test_cura_formulas_beat_defaults_and_the_stack_sets_precedence(cura_tree):
    bare = CuraStack(cura_tree, "box")
    # a child's default_value does not beat its parent's formula (as in Uranium)
    assert bare.value("line_width") == 0.6 and bare.value("wall_thickness") == pytest.approx(1.8)
    assert bare.value("wall_line_count") == 3 and bare.value("layer_height") == 0.3
    assert bare.value("temp") == 195
    quality = CuraStack(cura_tree, "box", quality=["q.inst.cfg"])
    assert quality.value("layer_height") == 0.2 and quality.value("wall_thickness") == pytest.approx(1.2)
    user = CuraStack(cura_tree, "box", quality=["q.inst.cfg"], user={"layer_height": "0.25", "base_temp": "=210"})
    assert user.value("layer_height") == 0.25 and user.value("temp") == 215


def test_cura_start_gcode_tokens_are_substituted(cura_tree):
    stack = CuraStack(cura_tree, "box")
    assert expand_gcode_tokens("M104 S{temp}\nG28 {unknown}", stack) == "M104 S195\nG28 {unknown}"
    assert setting_values(stack)["machine_start_gcode"] == "M104 S195\nG28 {unknown}"


def _cura_configs():
    return [c for c in slicing.load_matrix().configs.values() if c.slicer == "cura-engine"]


@pytest.mark.parametrize("config", _cura_configs(), ids=lambda c: c.name)
def test_committed_cura_settings_are_what_the_installed_definitions_give(config):
    if slicing.cura_resources() is None:
        unavailable("Cura's definitions are not unpacked (.ci/run: apt-get download cura && dpkg -x cura_*.deb .cache/cura)")
    committed = json.loads(slicing.cura_settings_file(config).read_text())
    evaluated = setting_values(slicing.cura_stack(config))
    changed = sorted(k for k in evaluated.keys() | committed.keys() if evaluated.get(k) != committed.get(k))
    assert not changed, f"regenerate with `python tests/slicers/slicing.py cura-settings --write`: {changed[:10]}"


def test_cura_settings_are_those_of_a_cura_user():
    by_name = {c.name: json.loads(slicing.cura_settings_file(c).read_text()) for c in _cura_configs()}
    ender = by_name["cura-ender3"]
    # Creality's standard quality: 0.2 mm layers and first layer; walls two lines (wall_thickness = line_width * 2)
    assert (ender["layer_height"], ender["layer_height_0"], ender["wall_line_count"]) == ("0.2", "0.2", "2")
    assert ender["machine_width"] == "235" and "Draw the first line" in ender["machine_start_gcode"]
    assert by_name["cura-ender3-adaptive"]["adaptive_layer_height_enabled"] == "True"
    um2 = by_name["cura-um2"]
    assert (um2["machine_gcode_flavor"], um2["material_diameter"], um2["layer_height"]) == ("UltiGCode", "2.85", "0.1")


def test_prusa_preset_inherits_later_parents_win_and_own_keys_win_over_all(tmp_path):
    bundle = tmp_path / "Vendor.ini"
    bundle.write_text("[vendor]\nname = V\n\n[print:*a*]\nperimeters = 2\ninfill = 10%\n\n[print:*b*]\nperimeters = 3\n\n"
                      "[print:fine]\ninherits = *a*; *b*\ninfill = 20%\nrenamed_from = old\n\n"
                      "[printer:*common*]\nbed_shape = 0x0,200x0,200x200,0x200\nnozzle_diameter = 0.4\n\n"
                      "[printer:P]\ninherits = *common*\ndefault_print_profile = fine\n"
                      "default_filament_profile = \"F\"\n\n[filament:F]\ntemperature = 215\n")
    assert flatten(read_bundle(bundle), "print", "fine") == {"perimeters": "3", "infill": "20%"}
    names = preset_ini(bundle, "P", tmp_path / "out.ini")
    assert names == {"printer": "P", "print": "fine", "filament": "F"}
    text = (tmp_path / "out.ini").read_text()
    assert "perimeters = 3\n" in text and "temperature = 215\n" in text and "print_settings_id = fine\n" in text
    assert "inherits" not in text and "renamed_from" not in text


def test_the_installed_mk3s_preset_flattens_to_the_mk3s():
    bundle = slicing.prusa_profiles() / "PrusaResearch.ini"
    if not bundle.is_file():
        unavailable(f"PrusaSlicer's bundle is not installed ({bundle}; Debian package prusa-slicer)")
    sections = read_bundle(bundle)
    printer = flatten(sections, "printer", "Original Prusa i3 MK3S & MK3S+")
    assert printer["printer_model"] == "MK3S" and printer["bed_shape"] == "0x0,250x0,250x210,0x210"
    assert "layer_height" in flatten(sections, "print", printer["default_print_profile"])


@pytest.mark.parametrize("extent,scale", [(2.0, 10.0), (20.0, 1.0), (64.0, 1.0), (100.0, 1.0), (494.6, 100 / 494.6)])
def test_fit_brings_the_largest_extent_into_range(extent, scale):
    assert slicing.fit_scale([1.0, extent, 0.5]) == pytest.approx(scale)
