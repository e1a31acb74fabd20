"""A host that dies inside an SD upload (M28 ... without M29) on a board that does not reset on
open leaves Marlin in saving mode: every later line is written into the file, not run. The next
PrinterLink.open must bring it out of that before anything else, or nothing can make it safe."""

import threading

import pytest

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.errors import PrinterError
from gatekeeper.printer.jobs import list_sd, release_sd
from gatekeeper.printer.safety import make_safe
from gatekeeper.printer.link import PrinterLink
from gatekeeper.printer.protocol import SD_DONE_SAVING
from gatekeeper.printer.query import query_printer
from gatekeeper.printer.simulator import forget_printer, get_printer

UPLOAD = [f"G1 X{i % 50} Y{i % 37} F3000" for i in range(400)]


@pytest.fixture(autouse=True)
def _private_locks(tmp_path, monkeypatch):
    monkeypatch.setenv("GATEKEEPER_LOCK_DIR", str(tmp_path / "locks"))


@pytest.fixture
def board(tmp_path, request):
    name = f"sdleft-{request.node.name}"[:60]
    card = tmp_path / "sd"
    card.mkdir()
    yield f"sim://{name}?identity=marlin&reset_on_open=0&clock=1000000&sd={card}", name, card
    forget_printer(name)


def _die_mid_upload(url: str, sd_name: str) -> None:
    """Start an upload through the link and drop the link after some lines, with no M29."""
    link = PrinterLink.open(url, timeout_s=2.0, quiet_s=0.2)
    assert any("Writing to file" in line for line in link.command(f"M28 {sd_name}"))
    stop = threading.Event()

    def progress(acked, total, resends):
        if acked >= 40:
            stop.set()

    result = link.stream(UPLOAD, total=len(UPLOAD), progress=progress, cancel=stop)
    assert result.cancelled and 40 <= result.lines_acked < len(UPLOAD)
    link.close()  # the daemon died: no M29


def test_reopen_ends_the_open_sd_write_and_make_safe_runs(board):
    url, name, card = board
    _die_mid_upload(url, "JOB.GCO")
    printer = get_printer(name)
    assert printer.sd.saving  # the board was left writing the file
    executed_before = len(printer.executed)

    with PrinterLink.open(url, timeout_s=2.0, quiet_s=0.2) as link:
        assert not printer.sd.saving
        info = query_printer(link)
        assert info.firmware_name and info.firmware_name.startswith("Marlin")
        done = make_safe(link)
    assert SD_DONE_SAVING in printer.sent
    run_now = printer.executed[executed_before:]
    assert run_now[0] == "M29"  # before M110, M115 or anything else
    for command in done:
        assert command in run_now  # executed, not written into the file
    assert "M115" in run_now and "M104 S0" in run_now and "M84" in run_now
    written = (card / "JOB.GCO").read_text()
    for command in ("M110", "M115", "M104", "M84", "M29"):
        assert command not in written
    assert written.count("\n") < len(UPLOAD)  # half a file


def test_the_stale_half_file_is_neither_verified_nor_started(board, tmp_path):
    url, name, card = board
    _die_mid_upload(url, "JOB.GCO")
    printer = get_printer(name)
    job = tmp_path / "job.gcode"
    job.write_text("".join(line + "\n" for line in UPLOAD))

    with PrinterLink.open(url, timeout_s=2.0, quiet_s=0.2) as link:
        assert "JOB.GCO" in list_sd(link)
        executed_before = len(printer.executed)
        with pytest.raises(PrinterError, match="already exists"):
            release_sd(link, job, "JOB.GCO")
        started = printer.executed[executed_before:]
    assert not any(c.startswith(("M23", "M24", "M28")) for c in started), started
    assert not printer.sd.printing and printer.sd.selected is None
    assert printer.sd.executed == []


def test_a_board_not_saving_gets_no_m29_from_the_handshake(board):
    url, name, _card = board
    with PrinterLink.open(url, timeout_s=2.0, quiet_s=0.2) as link:
        assert link.command("M105")[-1].startswith("ok")
    printer = get_printer(name)
    assert printer.executed[:2] == ["M105", "M110 N0"]  # the plain probe was run, so not saving
    assert "M29" not in printer.executed and SD_DONE_SAVING not in printer.sent


def test_klipper_opens_with_the_same_probe(tmp_path, request):
    name = f"sdleft-k-{request.node.name}"[:60]
    try:
        with PrinterLink.open(f"sim://{name}?identity=klipper", timeout_s=2.0, quiet_s=0.2) as link:
            assert link.firmware == "klipper"
            assert query_printer(link).firmware_name == "Klipper"
        printer = get_printer(name)
        assert printer.executed[:2] == ["M105", "M110 N0"] and "M29" not in printer.executed
    finally:
        forget_printer(name)


@pytest.mark.parametrize("identity, answer", [
    ("marlin", ["ok"]),  # Marlin 2's M29 outside saving mode only clears the flag
    ("prusa", ["ok"]),
    ("klipper", ["!! SD write not supported", "ok"]),  # klippy/extras/virtual_sdcard.py: M28-M30 are cmd_error
])
def test_the_simulator_answers_m29_outside_saving_as_the_firmware_does(request, identity, answer):
    import serial

    from gatekeeper.printer.sim.testhost import SimpleHost

    name = f"sdleft-m29-{identity}-{request.node.name}"[:60]
    try:
        with serial.serial_for_url(f"sim://{name}?identity={identity}", timeout=1) as port:
            host = SimpleHost(port)
            host.read_lines(quiet_s=0.1)
            host.reset_lines()
            assert host.command("M29") == answer
    finally:
        forget_printer(name)
