"""The stream reads the job's file as it goes, never holding it (issue 12, item 9).

Measured on the daemon (docs/security.md and the queue notes): streaming a 45.7 MB job, the
main process stayed at 52-54 MiB where ccead3a grew to 249 MiB. This test proves the mechanism on
the simulated printer: when the 50th line is acknowledged, the file has been read only a little
way past it, and a file that fails the whole-file check sends nothing.
"""

from __future__ import annotations

import threading

import pytest

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.errors import GcodeError
from gatekeeper.printer.jobs import release_stream
from gatekeeper.printer.link import PrinterLink
from gatekeeper.printer.simulator import forget_printer, get_printer

LINES = 20_000


@pytest.fixture(autouse=True)
def _private_locks(tmp_path, monkeypatch):
    monkeypatch.setenv("GATEKEEPER_LOCK_DIR", str(tmp_path / "locks"))


@pytest.fixture
def sim(request):
    name = f"disk-{request.node.name}"[:60]
    link = PrinterLink.open(f"sim://{name}?identity=marlin&clock=1000000", timeout_s=2.0, quiet_s=0.2)
    yield link, get_printer(name)
    link.close()
    forget_printer(name)


def test_the_stream_reads_the_file_a_line_at_a_time(tmp_path, sim):
    link, printer = sim
    path = tmp_path / "long.gcode"
    path.write_text("".join(f"G1 X{i % 100} Y{(i // 100) % 100} F3000\n" for i in range(LINES)))
    size = path.stat().st_size
    cancel, seen = threading.Event(), {}
    with open(path, "rb") as fh:
        def progress(acked, _total, _resends):
            if acked >= 50 and not seen:
                seen["at"] = fh.tell()
                cancel.set()

        result = release_stream(link, fh, progress=progress, cancel=cancel, name="long.gcode")
    assert result.cancelled and result.total == LINES + 1
    assert seen["at"] < size / 20, f"{seen['at']} of {size} bytes read when line 50 was acknowledged"
    assert [c for c in printer.executed if c.startswith("G1 ")][:50] == [
        f"G1 X{i % 100} Y{(i // 100) % 100} F3000" for i in range(50)]


def test_a_bad_line_at_the_end_sends_nothing(tmp_path, sim):
    link, printer = sim
    path = tmp_path / "bad_end.gcode"
    path.write_text("G1 X1 Y1\n" * 1000 + "M117 caf\u00e9\n")
    before = len(printer.executed)
    with open(path, "rb") as fh, pytest.raises(GcodeError, match="line 1001"):
        release_stream(link, fh, name="bad_end.gcode")
    assert printer.executed[before:] == []
