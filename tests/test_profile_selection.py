"""`profile = "auto"`: the printer's M115 / M862 answers pick the shipped profile, or generic and why.

The answers come from the simulated printers over their sim:// URLs (the firmware's own reply
texts, gatekeeper.printer.sim.identities), read by the real query (gatekeeper.printer.query).
The daemon tests run the whole path: queue, worker, journal, `jobs show`.
"""

from __future__ import annotations

import pytest

from gatekeeper.cli import main
from gatekeeper.config import DaemonConfig
from gatekeeper.errors import ProfileError
from gatekeeper.printer.link import PrinterLink
from gatekeeper.printer.query import query_printer
from gatekeeper.profile import list_profiles, load_profile
from gatekeeper.profile_selection import AUTO, choose_profile, same_machine_name
from gatekeeper.samples import good_bracket
from test_daemon_helpers import drop, make_config, new_sim, run_once

EXPECTED = {  # simulated identity -> (profile, source)
    "ender3-v2": ("creality-ender3-v2", "auto: M115 MACHINE_TYPE 'Ender-3 V2'"),
    "mk3s": ("prusa-mk3s", "auto: M115 MACHINE_TYPE 'Prusa i3 MK3S'"),
    "mk4": ("prusa-mk4", "auto: M115 MACHINE_TYPE 'Prusa-MK4'"),
    "klipper": ("generic", "auto: Klipper's M115 names no machine type; its printer.cfg is not reported over serial"),
    "marlin-3d-printer": ("generic", "auto: no shipped profile matches machine type '3D Printer'"),
}


def _info(identity: str) -> dict:
    _printer, port = new_sim(identity=identity)
    with PrinterLink.open(port, timeout_s=5, boot_timeout_s=5) as link:
        return query_printer(link).model_dump()


@pytest.mark.parametrize("identity", list(EXPECTED))
def test_each_simulated_printer_picks_its_profile_or_says_why_not(identity):
    choice = choose_profile(AUTO, _info(identity))
    assert (choice.name, choice.source) == EXPECTED[identity]
    assert choice.matched == (choice.profile is not None) == (choice.name != "generic")


def test_the_printers_own_figures_are_what_the_simulators_say():
    mk3s, mk4, ender = _info("mk3s"), _info("mk4"), _info("ender3-v2")
    assert (mk3s["printer_model"], mk3s["printer_type"], mk3s["nozzle_diameter_mm"]) == ("MK3S", 302, 0.4)
    assert (mk4["firmware"], mk4["firmware_name"], mk4["firmware_version"]) == ("prusa", "Prusa-Firmware-Buddy", "6.1.3")
    assert (mk4["printer_model"], mk4["printer_type"], mk4["nozzle_diameter_mm"]) == ("MK4", 130, 0.4)
    assert ender["build_volume_mm"] == [220.0, 220.0, 250.0] and ender["sources"]["build_volume_mm"].startswith("M115")


def test_prusa_answers_alone_match_when_m115_names_nothing():
    """M862.3 (with the slicer's IS suffix) and M862.2 codes are enough on their own."""
    assert choose_profile(AUTO, {"firmware": "prusa", "printer_model": "MK4IS"}).profile.name == "prusa-mk4"
    by_type = choose_profile(AUTO, {"firmware": "prusa", "printer_type": 302})
    assert (by_type.profile.name, by_type.source) == ("prusa-mk3s", "auto: M862.2 Q printer type '302'")


@pytest.mark.parametrize("spelling,profile", [("ENDER-3 V2", "creality-ender3-v2"), ("Ender3V2", "creality-ender3-v2"),
                                              ("ender 3 v2", "creality-ender3-v2"), ("Ender-3", "creality-ender3"),
                                              ("Prusa i3 MK3S+", "prusa-mk3s"), ("prusa-mk4", "prusa-mk4")])
def test_vendor_spellings_and_aliases_match_case_insensitively(spelling, profile):
    assert choose_profile(AUTO, {"firmware": "marlin", "machine_type": spelling}).profile.name == profile


def test_no_two_shipped_profiles_claim_the_same_machine_name():
    claims = {}
    for name in list_profiles():
        p = load_profile(name)
        for machine in filter(None, [p.machine_type, *p.machine_aliases]):
            clash = [other for other, names in claims.items() if any(same_machine_name(machine, n) for n in names)]
            assert not clash, (name, machine, clash)
        claims[name] = [p.machine_type, *p.machine_aliases]
    assert not same_machine_name("Ender-3", "Ender-3 V2")


def test_a_configured_profile_wins_and_auto_is_the_default():
    assert DaemonConfig().profile == AUTO
    configured = choose_profile("prusa-mk4", {"firmware": "marlin", "machine_type": "Ender-3 V2"})
    assert (configured.profile.name, configured.source) == ("prusa-mk4", "configured")
    with pytest.raises(ProfileError, match="unknown printer profile 'no-such'"):
        choose_profile("no-such", None)
    assert choose_profile(AUTO, None).source == "auto: the printer has not answered M115 yet"


@pytest.mark.parametrize("identity", ["ender3-v2", "mk3s", "marlin-3d-printer"])
def test_jobs_show_reports_the_profile_and_where_it_came_from(tmp_path, capsys, identity):
    _printer, port = new_sim(identity=identity)
    root = tmp_path / "queue"
    drop(root, "bracket.stl", good_bracket().export(file_type="stl"))
    (job,) = run_once(make_config(root, port))
    profile, source = EXPECTED[identity]
    assert (job.resolution["profile"] or "generic") == profile and job.resolution["sources"]["profile"] == source
    capsys.readouterr()
    assert main(["jobs", "show", str(job.id), "--queue", str(root)]) == 0
    assert f"  profile:  {profile} ({source})" in capsys.readouterr().out.splitlines()


def test_gatekeeper_printer_info_names_the_matched_profile(capsys):
    _printer, port = new_sim(identity="mk4")
    assert main(["printer", "info", "--port", port]) == 0
    assert "profile        prusa-mk4  (auto: M115 MACHINE_TYPE 'Prusa-MK4')" in capsys.readouterr().out


# ---------------------------------------------------------------------------- precedence, one source missing at a time


def _resolution(tmp_path, identity, *, cli=None, gcode=False):
    """The Resolution the daemon's judge gives a bracket on this simulated printer."""
    from gatekeeper.daemon.worker import JudgeRequest, judge
    from gatekeeper.samples import bracket_gcode

    tmp_path.mkdir(parents=True, exist_ok=True)
    model = tmp_path / "bracket.stl"
    model.write_bytes(good_bracket().export(file_type="stl"))
    sliced = None
    if gcode:
        sliced = tmp_path / "bracket.gcode"
        sliced.write_text("\n".join(bracket_gcode()) + "\n")
    info = _info(identity)
    from gatekeeper.printer.query import PrinterInfo

    hints = PrinterInfo.model_validate(info).resolution_hints()
    request = JudgeRequest(job_id=1, name="bracket", model_path=str(model), gcode_path=str(sliced) if sliced else None,
                           reports_prefix=str(tmp_path / "r"), reports=[], cli_resolution=cli or {},
                           printer_hints=hints, printer_info=info, workers=1)
    result = judge(request)
    assert result.decision in ("release", "hold"), result.reasons
    return result.resolution


def test_layer_height_gcode_then_config_then_matched_profile_then_generic(tmp_path):
    steps = [(dict(identity="mk3s", cli={"layer_height_mm": 0.3}, gcode=True), "gcode"),
             (dict(identity="mk3s", cli={"layer_height_mm": 0.3}), "cli"),
             (dict(identity="mk3s"), "profile prusa-mk3s"),
             (dict(identity="marlin-3d-printer"), "default")]
    for i, (kwargs, origin) in enumerate(steps):
        got = _resolution(tmp_path / str(i), **kwargs)
        assert got["sources"]["layer_height_mm"].startswith(origin), (kwargs, got["sources"])
    assert got["profile"] is None  # nothing matched: the generic figures are only the defaults


def test_nozzle_printer_then_matched_profile_then_generic(tmp_path):
    steps = [(dict(identity="mk3s"), "printer", 0.4),  # M862.1 Q
             (dict(identity="ender3-v2"), "profile creality-ender3-v2", 0.4),  # Marlin has no M862.1
             (dict(identity="klipper"), "default", 0.4)]
    for i, (kwargs, origin, value) in enumerate(steps):
        got = _resolution(tmp_path / str(i), **kwargs)
        assert got["sources"]["nozzle_diameter_mm"].startswith(origin), (kwargs, got["sources"])
        assert got["nozzle_diameter_mm"] == value


def test_build_volume_config_then_printer_area_then_matched_profile_then_generic(tmp_path):
    steps = [(dict(identity="ender3-v2", cli={"build_volume_mm": [100, 100, 100]}, gcode=True), "cli", [100, 100, 100]),
             (dict(identity="marlin-3d-printer"), "printer", [220, 220, 250]),  # M115 area:, no profile
             (dict(identity="mk4"), "profile prusa-mk4", [250, 210, 220]),  # Buddy reports no area:
             (dict(identity="klipper"), "default", [200, 200, 200])]
    for i, (kwargs, origin, value) in enumerate(steps):
        got = _resolution(tmp_path / str(i), **kwargs)
        assert got["sources"]["build_volume_mm"].startswith(origin), (kwargs, got["sources"])
        assert got["build_volume_mm"] == value
