"""printer/safety.py on the simulated printer over a real pty: after a stream broke its framing the
make-safe goes out renumbered and is confirmed by M105; a halted board is reported, not trusted."""

from __future__ import annotations

import pytest

from gatekeeper.printer.link import PrinterLink, PrinterLinkError
from gatekeeper.printer.safety import heater_targets, make_safe_and_confirm
from simfixtures import _private_locks, sim_pty  # noqa: F401 - fixtures


def test_a_stream_stopped_by_a_star_line_is_made_safe_on_a_fresh_framing(sim_pty):
    """The issue's case on ccead3a: ``M117 a*b`` stopped the stream with the line numbered but
    never sent, every make-safe line was answered with a resend of it, and a board that does not
    reset on open kept 210 °C / 60 °C."""
    printer, path = sim_pty("marlin", reset_on_open=False)
    with PrinterLink.open(path, timeout_s=2.0, quiet_s=0.3) as link:
        with pytest.raises(PrinterLinkError, match="may not hold a newline or '\\*'"):
            link.stream(["M104 S210", "M140 S60", "G28", "M117 a*b", "G1 X10"])
        assert printer.heaters.hotend.target == 210 and printer.heaters.bed.target == 60
        broke_at = len(printer.transcript)
        state = make_safe_and_confirm(link)
    assert state.confirmed, state.summary
    assert state.done == ("M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "M84")
    assert printer.transcript[broke_at] == "N0 M110 N0*125"
    assert printer.heaters.hotend.target == 0 and printer.heaters.bed.target == 0
    assert "target 0" in state.report and state.summary.startswith("printer made safe (M104 S0")


def test_a_halted_board_is_reported_unconfirmed_without_raising(sim_pty):
    printer, path = sim_pty("marlin", reset_on_open=False, faults="fatal_at:4")
    with PrinterLink.open(path, timeout_s=1.0, quiet_s=0.3) as link:
        with pytest.raises(PrinterLinkError, match="halted"):
            link.stream(["M104 S210", "M140 S60", "G28", "G1 X10", "G1 X20"])
        sent_before = len(printer.transcript)
        state = make_safe_and_confirm(link)
    assert not state.confirmed and "halted" in state.report
    assert state.summary.startswith("THE PRINTER WAS NOT CONFIRMED SAFE")
    assert len(printer.transcript) == sent_before  # nothing is sent to a board that answers nothing


def test_heater_targets_reads_marlin_and_klipper_reports():
    marlin = heater_targets(["T:205.3 /0.00 B:58.1 /0.00 @:0 B@:0", "ok"])
    assert marlin.hotend == (205.3, 0.0) and marlin.bed == (58.1, 0.0)
    klipper = heater_targets(["ok T:20.0 /0.0 B:21.0 /60.0"])
    assert klipper.bed == (21.0, 60.0)
    assert heater_targets(["ok"]) is None


def test_klipper_after_a_refused_line_is_made_safe_and_confirmed(sim_pty):
    printer, path = sim_pty("klipper")  # Klipper's pty: no reset on open, plain lines
    with PrinterLink.open(path, timeout_s=2.0, quiet_s=0.3) as link:
        link.command("M104 S210")
        link.command("M140 S60")
        with pytest.raises(PrinterLinkError, match="refused"):
            link.stream(["G1 X10 F3000"])  # not homed: "!! Must home axis first"
        state = make_safe_and_confirm(link)
    assert state.confirmed, state.summary
    assert "M104 S0" in state.done and "M140 S0" in state.done
    assert printer.heaters.hotend.target == 0 and printer.heaters.bed.target == 0
