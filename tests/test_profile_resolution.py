"""Printer profiles: every shipped TOML loads; errors name the file and the key; precedence and origins."""

from __future__ import annotations

import pytest

from gatekeeper.errors import ProfileError, ResolutionError
from gatekeeper.profile import PROFILES_DIR, PrinterProfile, list_profiles, load_profile, resolve_resolution

SHIPPED = ["bambu-x1c", "creality-ender3", "creality-ender3-v2", "elegoo-mars3", "generic", "prusa-mk3s", "prusa-mk4", "ultimaker2", "voron-2.4-350"]


def test_every_shipped_profile_loads_and_cites_its_source():
    assert set(SHIPPED) <= set(list_profiles())
    for name in SHIPPED:
        profile = load_profile(name)
        assert profile.name == name
        assert all(v > 0 for v in profile.build_volume_mm)
        text = (PROFILES_DIR / f"{name}.toml").read_text()
        assert text.startswith("#") and ("Source" in text or name == "generic")


def test_shipped_figures():
    mars = load_profile("elegoo-mars3")
    assert (mars.technology, mars.xy_mm, mars.layer_height_mm, mars.nozzle_diameter_mm) == ("resin", 0.035, 0.05, None)
    mk4 = load_profile("prusa-mk4")
    assert (mk4.build_volume_mm, mk4.firmware, mk4.machine_type) == ([250, 210, 220], "prusa", "Prusa-MK4")
    assert load_profile("voron-2.4-350").firmware == "klipper"
    generic = load_profile("generic")
    assert (generic.layer_height_mm, generic.xy_mm, generic.build_volume_mm) == (0.2, 0.4, [200, 200, 200])


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ProfileError) as exc_info:
        load_profile("prusa-mk9")
    message = str(exc_info.value)
    assert "prusa-mk9" in message and "prusa-mk4" in message and "elegoo-mars3" in message


@pytest.mark.parametrize("body,key,line", [
    ('display_name = "x"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = 0.2\nxy_mm = 0.4\n'
     'build_volume_mm = [1, 2, 3]\nlayer_hieght_mm = 0.3\n', "layer_hieght_mm", 7),
    ('display_name = "x"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = -0.2\nxy_mm = 0.4\n'
     'build_volume_mm = [1, 2, 3]\n', "layer_height_mm", 4),
    ('display_name = "x"\ntechnology = "laser"\nfirmware = "marlin"\nlayer_height_mm = 0.2\nxy_mm = 0.4\n'
     'build_volume_mm = [1, 2, 3]\n', "technology", 2),
    ('display_name = "x"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = 0.2\nxy_mm = 0.4\n'
     'build_volume_mm = [1, 2]\n', "build_volume_mm", 6),
    ('display_name = "x"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = 0.2\n'
     'build_volume_mm = [1, 2, 3]\n', "xy_mm", None),  # missing: no line to name
])
def test_bad_profiles_name_the_file_the_line_and_the_key(tmp_path, body, key, line):
    path = tmp_path / "mine.toml"
    path.write_text(body)
    with pytest.raises(ProfileError) as exc_info:
        load_profile(path)
    message = str(exc_info.value)
    assert message.startswith(str(path)) and f"'{key}'" in message and "\n" not in message
    where = f"line {line}, key '{key}'" if line is not None else f": key '{key}'"
    assert where in message, message


def test_bad_toml_names_the_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('display_name = "x"\nlayer_height_mm = = 0.2\n')
    with pytest.raises(ProfileError, match=r"broken.toml: not valid TOML.*line 2"):
        load_profile(path)


def test_env_folder_is_searched_first(tmp_path, monkeypatch):
    (tmp_path / "prusa-mk4.toml").write_text(
        'display_name = "my MK4"\ntechnology = "fdm"\nfirmware = "prusa"\nlayer_height_mm = 0.15\n'
        'xy_mm = 0.4\nbuild_volume_mm = [250, 210, 220]\n')
    (tmp_path / "shop-printer.toml").write_text(
        'display_name = "shop"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = 0.3\n'
        'xy_mm = 0.6\nbuild_volume_mm = [300, 300, 300]\n')
    monkeypatch.setenv("GATEKEEPER_PROFILES", str(tmp_path))
    assert load_profile("prusa-mk4").layer_height_mm == 0.15
    assert "shop-printer" in list_profiles() and "voron-2.4-350" in list_profiles()


def test_a_profile_file_changed_on_disk_is_read_again(tmp_path):
    """load_profile remembers a file it read (the daemon asks with every job) until the file changes."""
    path = tmp_path / "mine.toml"
    body = ('display_name = "mine"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = {}\nxy_mm = 0.4\n'
            'build_volume_mm = [250, 210, 220]\n')
    path.write_text(body.format("0.2"))
    for _ in range(2):  # read, then remembered: what one caller does to its copy reaches no other
        load_profile(path).build_volume_mm[0] = 1.0
    assert load_profile(path).build_volume_mm == [250, 210, 220]
    path.write_text(body.format("0.3"))  # the same size: its mtime and ctime (ns) tell the change
    assert load_profile(path).layer_height_mm == 0.3
    path.unlink()
    with pytest.raises(ProfileError, match="no such profile file"):
        load_profile(path)


def test_defaults_are_the_generic_profile():
    r = resolve_resolution()
    assert (r.layer_height_mm, r.xy_mm, r.overlap_mm, r.build_volume_mm) == (0.2, 0.4, 0.1, [200, 200, 200])
    assert set(r.sources.values()) == {"default"} and r.source == "default" and r.profile is None


def test_precedence_gcode_over_cli_over_printer_over_profile():
    mk4 = load_profile("prusa-mk4")
    r = resolve_resolution(profile=mk4, printer={"layer_height_mm": 0.3, "xy_mm": 0.5},
                           cli={"layer_height_mm": 0.25, "xy_mm": None},
                           gcode={"layer_height_mm": 0.15, "sources": {"layer_height_mm": "; layer_height = 0.15"}})
    assert r.layer_height_mm == 0.15 and r.sources["layer_height_mm"] == "gcode (; layer_height = 0.15)"
    assert r.xy_mm == 0.5 and r.sources["xy_mm"] == "printer"  # cli gave None: not a value
    assert r.overlap_mm == pytest.approx(0.075) and r.sources["overlap_mm"] == "default"
    assert r.profile == "prusa-mk4" and r.sources["build_volume_mm"] == "profile prusa-mk4"
    only_profile = resolve_resolution(profile=mk4)
    assert only_profile.sources["layer_height_mm"] == "profile prusa-mk4" and only_profile.source == "profile prusa-mk4 (default overlap)"


def test_a_detail_that_already_names_its_level_is_not_wrapped_twice():
    r = resolve_resolution(gcode={"layer_height_mm": 0.3, "sources": {"layer_height_mm": "gcode (; layer_height = 0.3)"}})
    assert r.sources["layer_height_mm"] == "gcode (; layer_height = 0.3)"


def test_xy_falls_back_to_the_levels_nozzle():
    r = resolve_resolution(profile=load_profile("prusa-mk4"), gcode={"nozzle_diameter_mm": 0.6})
    assert r.xy_mm == 0.6 and r.sources["xy_mm"] == "gcode nozzle diameter" and r.nozzle_diameter_mm == 0.6


def test_build_volume_the_smaller_of_printer_and_profile_wins():
    mk4 = load_profile("prusa-mk4")  # 250 x 210 x 220
    r = resolve_resolution(profile=mk4, printer={"build_volume_mm": [240, 300, 220]})
    assert r.build_volume_mm == [240, 210, 220]
    assert "printer" in r.sources["build_volume_mm"] and "profile prusa-mk4" in r.sources["build_volume_mm"]
    smaller = resolve_resolution(profile=mk4, printer={"build_volume_mm": [200, 200, 200]})
    assert smaller.build_volume_mm == [200, 200, 200] and smaller.sources["build_volume_mm"].startswith("printer")
    cli = resolve_resolution(profile=mk4, printer={"build_volume_mm": [100, 100, 100]}, cli={"build_volume_mm": [400, 400, 400]})
    assert cli.build_volume_mm == [400, 400, 400] and cli.sources["build_volume_mm"] == "cli"


def test_resin_profile_has_no_nozzle():
    r = resolve_resolution(profile=load_profile("elegoo-mars3"))
    assert (r.xy_mm, r.layer_height_mm, r.overlap_mm, r.nozzle_diameter_mm) == (0.035, 0.05, 0.025, None)


@pytest.mark.parametrize("cli,match", [
    ({"overlap_mm": 0.2}, "less than the layer height 0.2 mm"),
    ({"overlap_mm": 0.0}, "greater than 0"),
    ({"layer_height_mm": 0.1, "overlap_mm": 0.1}, "less than the layer height"),
    ({"layer_height_mm": -1}, "positive"),
    ({"xy_mm": "fine"}, "not a number"),
    ({"build_volume_mm": [1, 2]}, "three positive"),
])
def test_inconsistent_values_raise_resolution_errors(cli, match):
    with pytest.raises(ResolutionError, match=match):
        resolve_resolution(cli=cli)


def test_model_forbids_extra_keys():
    with pytest.raises(Exception):
        PrinterProfile(name="x", display_name="x", technology="fdm", firmware="marlin", layer_height_mm=0.2,
                       xy_mm=0.4, build_volume_mm=[1, 1, 1], colour="red")


def test_each_level_in_its_place_and_the_gcode_never_sets_a_machine_limit():
    from gatekeeper.gcode.settings import GcodeSettings
    from gatekeeper.profile import gcode_level

    mk4 = load_profile("prusa-mk4")
    printer = {"nozzle_diameter_mm": 0.6, "build_volume_mm": [240, 200, 210], "layer_height_mm": 0.15}
    header = gcode_level(GcodeSettings(layer_height_mm=0.3, nozzle_diameter_mm=0.6,
                                       sources={"layer_height_mm": "; layer_height = 0.3"}))
    header["build_volume_mm"] = [500, 500, 500]  # a level that tried to widen the machine
    r = resolve_resolution(profile=mk4, cli={"overlap_mm": 0.1}, printer=printer, gcode=header)
    assert r.layer_height_mm == 0.3 and r.sources["layer_height_mm"] == "gcode (; layer_height = 0.3)"
    assert r.overlap_mm == 0.1 and r.sources["overlap_mm"] == "cli"
    assert r.xy_mm == 0.6 and r.sources["xy_mm"].startswith("gcode")
    assert r.build_volume_mm == [240, 200, 210] and r.sources["build_volume_mm"].startswith("printer")
    without = resolve_resolution(profile=mk4, printer={"layer_height_mm": 0.15})
    assert without.layer_height_mm == 0.15 and without.sources["layer_height_mm"] == "printer"


def test_a_resolution_checks_its_own_overlap():
    from pydantic import ValidationError

    from gatekeeper.results import Resolution

    assert Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.1).overlap_mm == 0.1
    for overlap in (0.2, 0.3, 0.0, float("nan")):
        with pytest.raises(ValidationError, match="overlap"):
            Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=overlap)


def test_filament_diameter_comes_from_the_gcode_else_the_profile_else_nowhere():
    um2 = load_profile("ultimaker2")
    r = resolve_resolution(profile=um2)
    assert (r.filament_diameter_mm, r.sources["filament_diameter_mm"]) == (2.85, "profile ultimaker2")
    r = resolve_resolution(profile=um2, gcode={"filament_diameter_mm": 1.75,
                                               "sources": {"filament_diameter_mm": "; filament_diameter = 1.75"}})
    assert (r.filament_diameter_mm, r.sources["filament_diameter_mm"]) == (1.75, "gcode (; filament_diameter = 1.75)")
    assert resolve_resolution().filament_diameter_mm is None  # the generic printer: not known (1.75 with a note)
    shipped = {name: load_profile(name).filament_diameter_mm for name in SHIPPED}
    assert shipped["ultimaker2"] == 2.85 and shipped["prusa-mk3s"] == shipped["creality-ender3"] == 1.75
    assert shipped["elegoo-mars3"] is None  # resin
