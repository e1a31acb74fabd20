"""One printer, one owner: a second opener is refused; a missing or silent port is a clear error."""

import os
import subprocess
import sys
import textwrap

import pytest
import serial

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.printer.link import PrinterLink, PrinterNoAnswer, PrinterPortBusy, PrinterUnavailable
from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, run_pty


@pytest.fixture(autouse=True)
def _private_locks(tmp_path, monkeypatch):
    monkeypatch.setenv("GATEKEEPER_LOCK_DIR", str(tmp_path / "locks"))


@pytest.fixture
def pty_printer():
    printer = VirtualPrinter("marlin", clock_speed=1e6)
    path = run_pty(printer)
    yield printer, path
    printer.pty_server.stop()
    printer.close()


def test_a_second_opener_of_a_sim_url_is_refused_until_the_first_closes(tmp_path):
    url = "sim://lock-test-a?identity=prusa"
    try:
        first = PrinterLink.open(url, quiet_s=0.2)
        with pytest.raises(PrinterPortBusy, match=r"already in use .*two programs must never share a printer"):
            PrinterLink.open("sim://lock-test-a", quiet_s=0.2)  # the same printer, options or not
        assert first.command("M105")[-1].startswith("ok")  # the owner is undisturbed
        first.close()
        with PrinterLink.open(url, quiet_s=0.2) as again:
            assert again.firmware == "prusa"
        assert not list((tmp_path / "locks").iterdir())  # released locks leave no files behind
    finally:
        forget_printer("lock-test-a")


def test_a_second_process_cannot_open_a_device_the_link_holds(pty_printer, tmp_path):
    printer, path = pty_printer
    child = textwrap.dedent(f"""
        import sys, serial
        from gatekeeper.printer.link import PrinterLink, PrinterPortBusy
        try:
            PrinterLink.open({path!r}, quiet_s=0.2, boot_timeout_s=2)
        except PrinterPortBusy as exc:
            print("refused:", exc)
        else:
            print("opened")
        try:  # any other program that asks pyserial for the port exclusively is refused by the tty's flock
            serial.Serial({path!r}, exclusive=True)
        except serial.SerialException as exc:
            print("pyserial refused")
    """)
    env = dict(os.environ, GATEKEEPER_LOCK_DIR=str(tmp_path / "locks"))
    with PrinterLink.open(path, quiet_s=0.3) as link:
        resets = printer.resets
        out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=60, env=env)
        assert "refused:" in out.stdout and path in out.stdout, out.stdout + out.stderr
        assert "pyserial refused" in out.stdout
        assert printer.resets == resets  # the refused opener never reached (and reset) the board
        assert link.command("M105")[-1].startswith("ok")


def test_a_missing_device_names_the_stable_by_id_names(tmp_path):
    with pytest.raises(PrinterUnavailable, match=r"/dev/ttyUSB97: no such serial device; prefer a /dev/serial/by-id/"):
        PrinterLink.open("/dev/ttyUSB97")
    assert not list((tmp_path / "locks").iterdir())


def test_a_port_where_nothing_answers_fails_within_its_timeout():
    master, slave = os.openpty()  # a device with nobody on the other end
    try:
        path = os.ttyname(slave)
        with pytest.raises(PrinterNoAnswer, match="nothing answered to M110"):
            PrinterLink.open(path, boot_timeout_s=1.0, quiet_s=0.2)
        serial.Serial(path, exclusive=True).close()  # and the lock was released
    finally:
        os.close(slave)
        os.close(master)


def test_a_malformed_sim_url_is_a_clear_error():
    with pytest.raises(PrinterUnavailable, match="unknown option 'colour'"):
        PrinterLink.open("sim://lock-test-b?colour=red")


def test_the_lock_file_is_never_held_twice_while_holders_come_and_go(tmp_path):
    import threading
    import time

    from gatekeeper.printer.port import PortLock

    holders, most, taken = [0], [0], [0]
    guard = threading.Lock()

    def contend():
        for _ in range(300):
            try:
                lock = PortLock("socket://printer.local:23")
            except PrinterPortBusy:
                continue
            with guard:
                holders[0] += 1
                most[0] = max(most[0], holders[0])
                taken[0] += 1
            time.sleep(0.0005)  # hold it a moment: a second holder would show here
            with guard:
                holders[0] -= 1
            lock.release()  # removes the file while still holding it

    threads = [threading.Thread(target=contend) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert most[0] == 1 and taken[0] > 10
    assert not list((tmp_path / "locks").iterdir())
