"""Making a printer safe after a stream stopped, and proving it: what a failed job leaves behind.

`make_safe` sends only what needs no homing: heaters and fan off, a relative Z lift, motors
off. `make_safe_and_confirm` is what the daemon and the CLI run whenever a stream stops early:
it first renumbers the lines (``M110 N0``: a fresh framing, whatever the stopped stream left in
the firmware's line counter), then makes safe, then reads ``M105`` and checks that every heater
target is 0. It never raises for a printer error: its `SafeState` says what was and was not
done, so the caller can say it loudly (docs/security.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from gatekeeper.errors import PrinterError
from gatekeeper.printer.protocol import Temperature, parse_reply

if TYPE_CHECKING:
    from gatekeeper.printer.link import PrinterLink

__all__ = ["SAFE_LIFT_MM", "SafeState", "make_safe", "make_safe_and_confirm", "heater_targets"]

SAFE_LIFT_MM = 10.0  # relative Z lift of make_safe: clears the part, small enough to stay inside most Z ranges


@dataclass(frozen=True)
class SafeState:
    """What a make-safe achieved.

    done: the commands the printer acknowledged; confirmed: an M105 report after them showed
    every heater target at 0; report: that reading ("hotend 208.3 °C target 0, bed 59.8 °C
    target 0"), or why there is none.
    """

    done: tuple[str, ...]
    confirmed: bool
    report: str

    @property
    def summary(self) -> str:
        """One sentence for a job's reason, a log line and a notification."""
        if self.confirmed:
            return f"printer made safe ({', '.join(self.done)}); M105 confirms {self.report}"
        return (f"THE PRINTER WAS NOT CONFIRMED SAFE: {self.report}; its heaters may still be on: "
                "check it now")


def make_safe(link: "PrinterLink", *, lift_mm: float = SAFE_LIFT_MM, extruders: int = 1) -> list[str]:
    """Heaters off, fan off, lift Z by `lift_mm` (relative, no homing needed), motors off.

    Each command is tried even when an earlier one failed (a reset printer may refuse the
    first line, then take the rest); returns the commands the printer acknowledged.

    Raises
    ------
    PrinterError
        When none was acknowledged (the last error).
    """
    from gatekeeper.printer.link import PrinterDisconnected, PrinterReset

    heaters = [f"M104 T{tool} S0" for tool in range(extruders)] if extruders > 1 else ["M104 S0"]
    commands = [*heaters, "M140 S0", "M107", "G91", f"G1 Z{lift_mm:g} F600", "G90", "M84"]
    done: list[str] = []
    last_error: PrinterError | None = None
    for command in commands:
        for _attempt in range(2):  # a reset is reported once; the link then resynchronises
            try:
                link.command(command)
                done.append(command)
                break
            except PrinterDisconnected:
                raise
            except PrinterReset as exc:
                last_error = exc
                continue
            except PrinterError as exc:
                last_error = exc
                break
    if not done and last_error is not None:
        raise last_error
    return done


def heater_targets(lines: list[str]) -> Temperature | None:
    """The first temperature report in reply lines (alone, or after ``ok`` as Klipper sends it)."""
    for line in lines:
        reply = parse_reply(line)
        found = reply if isinstance(reply, Temperature) else getattr(reply, "temperature", None)
        if found is not None:
            return found
    return None


def make_safe_and_confirm(link: "PrinterLink", *, lift_mm: float = SAFE_LIFT_MM, extruders: int = 1) -> SafeState:
    """After a stream stopped: renumber (M110 N0), `make_safe`, and confirm with M105.

    Never raises a PrinterError: a halted, disconnected or silent printer gives an unconfirmed
    SafeState naming the reason. Costs a few round trips (about 10 lines).
    """
    from gatekeeper.printer.link import PrinterHalted

    try:
        link.resync()
    except PrinterHalted as exc:
        return SafeState((), False, f"{exc}; its firmware switches the heaters off when it halts (Marlin kill(), "
                                    "Klipper's shutdown), but it answers nothing until it is reset, so nothing confirms it")
    except PrinterError as exc:
        return SafeState((), False, f"the line numbers could not be reset (M110): {exc}")
    try:
        done = tuple(make_safe(link, lift_mm=lift_mm, extruders=extruders))
    except PrinterError as exc:
        return SafeState((), False, f"no make-safe command was acknowledged: {exc}")
    try:
        report = heater_targets(link.command("M105"))
    except PrinterError as exc:
        return SafeState(done, False, f"the temperature report (M105) failed: {exc}")
    if report is None:
        return SafeState(done, False, "M105 gave no temperature report")
    heaters = {k: v for k, v in report.readings.items() if k[0] in "TB" and v[1] is not None}
    text = ", ".join(f"{'bed' if k == 'B' else 'hotend ' + k[1:] if len(k) > 1 else 'hotend'} {actual:.1f} °C "
                     f"target {target:g}" for k, (actual, target) in heaters.items())
    if not heaters:
        return SafeState(done, False, f"M105 shows no heater target ({report.text!r})")
    if any(target != 0 for _actual, target in heaters.values()):
        return SafeState(done, False, f"a heater is still set after make-safe: {text}")
    return SafeState(done, True, text)
