"""The link streams every line exactly once, in order, through corruption and lost oks.

Against the simulated printer on a real pseudo-terminal (pyserial opens a /dev/pts device),
with its clock accelerated so moves take no time; the simulator checks line numbers and
checksums with the same code as Marlin 2 (protocol.parse_host_line). `executed` is what the
firmware ran, so comparing it with the file proves exactly-once, in order.
"""

import pytest

from gatekeeper.printer.link import PrinterLink
from gatekeeper.printer.protocol import frame, parse_host_line
from gatekeeper.printer.query import query_printer
from simfixtures import _private_locks, sim_pty  # noqa: F401  (fixtures)

PROBE = frame(0, "M105").decode().strip()  # the link's lost-ok probe, as the printer receives it


def _program(n: int) -> list[str]:
    # Every line distinct (its E value), so a skipped, repeated or swapped line shows.
    lines = ["G28", "G92 E0", "M83"]
    lines += [f"G1 X{(i * 7) % 200 + 10} Y{(i * 13) % 200 + 10} E{0.001 * (i + 1):.3f} F6000" for i in range(n - 3)]
    return lines


def test_10k_lines_with_corrupted_bytes_and_lost_oks_are_executed_exactly_once(sim_pty):
    printer, path = sim_pty("marlin", faults="corrupt:0.02,drop_ok:0.01", seed=7)
    lines = _program(10_000)
    acked = []
    with PrinterLink.open(path, timeout_s=0.05, quiet_s=0.3) as link:
        result = link.stream(lines, total=len(lines), progress=lambda a, t, r: acked.append(a))
    print(f"\n10,000 lines, 2% corrupted, 1% oks dropped: {printer.faults.corrupted_lines} corrupted, "
          f"{printer.faults.dropped_oks} oks dropped -> {result.resends} resends, {result.recoveries} recoveries, "
          f"{result.seconds:.1f} s")
    # The handshake's M110 and the identifying M115, then the file: every line once, in order.
    assert printer.executed == ["M105", "M110 N0", "M115", *lines]
    assert result.lines_acked == len(lines) and not result.cancelled
    assert printer.faults.corrupted_lines > 100 and printer.faults.dropped_oks > 50  # the faults really happened
    assert result.resends >= printer.faults.corrupted_lines * 0.9
    assert result.recoveries >= printer.faults.dropped_oks
    assert acked == sorted(acked) and acked[-1] == len(lines)
    assert link.ok_after_resend is False  # this simulator mode sends no ok after a resend request


@pytest.mark.parametrize("ok_after_resend, advanced_ok", [(True, False), (True, True), (False, True)])
def test_marlin2_ok_after_resend_is_never_counted_as_a_free_slot(sim_pty, ok_after_resend, advanced_ok):
    printer, path = sim_pty("marlin", faults="corrupt:0.03,drop_ok:0.01", seed=11, ok_after_resend=ok_after_resend,
                            advanced_ok=advanced_ok)
    lines = _program(1_500)
    with PrinterLink.open(path, timeout_s=0.05, quiet_s=0.3) as link:
        result = link.stream(lines, total=len(lines))
        assert link.ok_after_resend is ok_after_resend  # learnt from the firmware's own replies
    assert printer.executed == ["M105", "M110 N0", "M115", *lines]
    assert result.resends >= printer.faults.corrupted_lines * 0.9
    # One line in flight: after a line is written the next goes out only after its ok, so the
    # received transcript never shows a line number ahead of an unacknowledged one by two.
    received = [parse_host_line(t.encode("latin-1")) for t in printer.transcript]
    numbers = [line.line_no for line in received if line.valid and line.line_no is not None]  # uncorrupted
    running_max = 0
    for number in numbers:
        if number == 0:
            continue  # the probe and the handshake
        assert number <= running_max + 1
        running_max = max(running_max, number)


def test_every_ok_lost_each_line_recovered_by_asking_the_firmware(sim_pty):
    printer, path = sim_pty("marlin", seed=3)
    lines = _program(40)
    with PrinterLink.open(path, timeout_s=0.05, quiet_s=0.3, busy_extend_s=0.2) as link:
        from gatekeeper.printer.sim.faults import FaultInjector, FaultPlan

        printer.faults = FaultInjector(FaultPlan(drop_ok=1.0), seed=3)  # from now on no ok arrives at all
        result = link.stream(lines, total=len(lines))
    assert printer.executed == ["M105", "M110 N0", "M115", *lines]
    assert result.recoveries >= len(lines) and result.resends == 0  # nothing was replayed blindly
    assert PROBE in printer.transcript  # the always-rejected probe


def test_busy_keepalive_extends_the_timeout(sim_pty):
    printer, path = sim_pty("marlin", seed=1)
    printer.clock.speed = 1.0  # real time: a 3 s dwell sends busy: processing every 2 s
    # The first keep-alive comes as the dwell starts, the next 2 s later: each holds the wait 3 s
    # more, so the 1 s timeout never fires during a 3 s dwell.
    with PrinterLink.open(path, timeout_s=1.0, quiet_s=0.3, busy_extend_s=3.0) as link:
        replies = link.command("G4 S3", timeout_s=1.0)
    assert replies[-1] == "ok"
    assert PROBE not in printer.transcript  # no recovery probe: busy kept the wait alive
    assert printer.executed[-1] == "G4 S3"


@pytest.mark.parametrize("identity", ["marlin", "prusa", "klipper"])
def test_the_same_link_code_works_with_every_identity(sim_pty, identity):
    faults = None if identity == "klipper" else "corrupt:0.02,drop_ok:0.01"
    printer, path = sim_pty(identity, faults=faults, seed=5)
    lines = _program(500)
    # a short timeout makes the lost oks of the faulty lines cheap to recover; Klipper has no fault
    # here and a timeout is fatal there (no resend), so a loaded machine gets time (CI ran at load 12)
    timeout_s = 5.0 if identity == "klipper" else 0.05
    with PrinterLink.open(path, timeout_s=timeout_s, quiet_s=0.3, busy_extend_s=0.3) as link:
        info = query_printer(link)
        result = link.stream(lines, total=len(lines))
    assert link.firmware == info.firmware == identity
    assert result.lines_acked == len(lines)
    assert printer.executed[-len(lines):] == lines
    assert printer.executed.count(lines[-1]) == 1
    if identity == "klipper":
        # Klipper ignores numbers: the link sends plain lines and never resends or probes.
        streamed = printer.transcript[-len(lines):]
        assert streamed == lines and result.resends == 0 and result.recoveries == 0
    else:
        assert printer.faults.corrupted_lines > 0 and result.resends > 0
