"""Planned faults on a Klipper stream: the link sends Klipper plain lines, so the simulator counts
every received line, and the link must stop at once naming the last acknowledged line."""

import pytest

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.printer.link import PrinterDisconnected, PrinterHalted, PrinterLink
from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, register_printer

LINES = ["G28", *(f"G1 X{i % 40} Y{i % 30} F6000" for i in range(59))]  # Klipper refuses moves before homing
AT = 25  # the fault's line, counted from the printer's power-on (the handshake's lines included)


@pytest.fixture(autouse=True)
def _private_locks(tmp_path, monkeypatch):
    monkeypatch.setenv("GATEKEEPER_LOCK_DIR", str(tmp_path / "locks"))


@pytest.mark.parametrize("fault, error, says", [
    # Klipper's "reset" (its MCU is gone) and a heater fault both shut klippy down, and the first
    # line it sends says so: "// Klipper state: Shutdown" (klippy/gcode.py _respond_state); the
    # reason only follows, in the refusal of the next line.
    ("reset_at", PrinterHalted, "Klipper state: Shutdown"),
    ("fatal_at", PrinterHalted, "Klipper state: Shutdown"),
    ("disconnect_at", PrinterDisconnected, "disconnected"),
])
def test_a_klipper_fault_at_line_n_stops_the_stream_at_once(request, fault, error, says):
    name = f"klipfault-{fault}-{request.node.name}"[:60]
    printer = register_printer(name, VirtualPrinter("klipper", faults=f"{fault}:{AT}", clock_speed=1e6))
    try:
        link = PrinterLink.open(f"sim://{name}", timeout_s=2.0, quiet_s=0.2)
        try:
            assert link.firmware == "klipper"
            before = printer.klipper_lines  # the handshake's lines (M29, M110, M115)
            executed_before = len(printer.executed)
            assert 0 < before < AT
            with pytest.raises(error, match=says) as caught:
                link.stream(LINES, total=len(LINES))
        finally:
            link.close()
        expected_acked = AT - before - 1  # line AT arrived and was not run
        assert caught.value.last_acked == expected_acked
        assert f"after line {expected_acked} of {len(LINES)} was acknowledged" in str(caught.value)
        assert printer.executed[executed_before:] == LINES[:expected_acked]
        assert printer.klipper_lines == AT  # nothing was sent after the faulty line
    finally:
        forget_printer(name)
