"""Hotend and bed: M104 M109 M140 M190 M105 M155, heating on the accelerated clock."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from gatekeeper.printer import protocol as p
from gatekeeper.printer.sim.params import Params

if TYPE_CHECKING:
    from gatekeeper.printer.simulator import VirtualPrinter

__all__ = ["Heater", "Heaters"]

AMBIENT_C = 21.0
TEMP_WINDOW_C = 1.0        # Marlin TEMP_WINDOW: "reached" within this band
TEMP_RESIDENCY_S = 10.0    # Marlin TEMP_RESIDENCY_TIME: then held this long (simulated seconds)
BED_RESIDENCY_S = 10.0     # Marlin TEMP_BED_RESIDENCY_TIME
HOTEND_OVERSHOOT_C = 15.0  # Marlin refuses targets closer than this to the maximum


class Heater:
    """A heater that ramps linearly to its target at `heat_rate` and cools at `cool_rate`.

    Temperatures in degrees Celsius, rates in degrees per simulated second. The state is the
    last change (time, temperature, target), so a reading costs O(1) at any time.
    """

    def __init__(self, printer: "VirtualPrinter", heat_rate: float, cool_rate: float, max_c: float):
        self._clock = printer.clock
        self.heat_rate, self.cool_rate, self.max_c = heat_rate, cool_rate, max_c
        self._since = self._clock.now()
        self._start_c = AMBIENT_C
        self.target = 0.0

    def temperature(self) -> float:
        dt = self._clock.now() - self._since
        goal = self.target if self.target > 0 else AMBIENT_C
        if goal >= self._start_c:
            return min(goal, self._start_c + self.heat_rate * dt)
        return max(goal, self._start_c - self.cool_rate * dt)

    def set_target(self, target: float) -> None:
        self._start_c = self.temperature()
        self._since = self._clock.now()
        self.target = max(0.0, target)

    def power(self) -> int:
        """Marlin's @: value (0..127): full while climbing, a holding value at the target."""
        if self.target <= 0:
            return 0
        return 127 if self.temperature() < self.target - TEMP_WINDOW_C else 38


class Heaters:
    """The temperature part: registers M104 M109 M140 M190 M105 M155."""

    def __init__(self, printer: "VirtualPrinter"):
        self.printer = printer
        self.reset()
        for code in ("M104", "M109", "M140", "M190", "M105", "M155"):
            printer.register(code, getattr(self, f"cmd_{code}"))

    def reset(self) -> None:
        identity = self.printer.identity
        self.hotend = Heater(self.printer, heat_rate=2.5, cool_rate=0.6, max_c=identity.hotend_max_c)
        self.bed = Heater(self.printer, heat_rate=0.8, cool_rate=0.2, max_c=identity.bed_max_c)
        self.autoreport_s = 0.0
        self._next_report = 0.0

    # -- reports ----------------------------------------------------------------------------
    def report(self) -> str:
        """The temperature report as this firmware prints it (after ok, or alone)."""
        t, tt = self.hotend.temperature(), self.hotend.target
        b, bt = self.bed.temperature(), self.bed.target
        style = self.printer.identity
        if style.style == "klipper":
            return f"B:{b:.1f} /{bt:.1f} T0:{t:.1f} /{tt:.1f}"
        if style.family == "prusa":
            return (f"T:{t:.1f} /{tt:.1f} B:{b:.1f} /{bt:.1f} T0:{t:.1f} /{tt:.1f} "
                    f"@:{self.hotend.power()} B@:{self.bed.power()} P:{b:.1f} A:{AMBIENT_C + 4:.1f}")
        return f"T:{t:.2f} /{tt:.2f} B:{b:.2f} /{bt:.2f} @:{self.hotend.power()} B@:{self.bed.power()}"

    def _wait_report(self, residency_left: float | None, bed: bool) -> str:
        w = "?" if residency_left is None else str(int(residency_left + 0.999))
        identity = self.printer.identity
        if identity.style == "klipper":
            return self.report()
        if identity.family == "prusa":
            if bed:
                return f"T:{self.hotend.temperature():.1f} E:0 B:{self.bed.temperature():.1f}"
            return f"T:{self.hotend.temperature():.1f} E:0 W:{w}"
        return f" {self.report()} W:{w}"

    def idle(self) -> None:
        """M155 auto-report, every autoreport_s real seconds (a host-facing interval)."""
        if self.autoreport_s > 0 and time.monotonic() >= self._next_report:
            self._next_report = time.monotonic() + self.autoreport_s
            self.printer.send(self.report() if self.printer.identity.style == "klipper" else " " + self.report())

    # -- handlers ---------------------------------------------------------------------------
    def _target(self, params: Params, heater: Heater, overshoot: float) -> float | None:
        letter = "S" if params.has("S") else "R" if params.has("R") else None
        if letter is None:
            return None
        value = params.marlin_float(letter, 0.0)
        limit = heater.max_c - overshoot
        if value > limit:
            if self.printer.identity.style == "klipper":
                self.printer.error(p.KLIPPER_TEMPERATURE_RANGE.format(value=value, max_c=heater.max_c))
                return None
            value = limit  # Marlin clamps silently
        return value

    def cmd_M104(self, params: Params) -> None:
        target = self._target(params, self.hotend, HOTEND_OVERSHOOT_C)
        if target is not None:
            self.hotend.set_target(target)

    def cmd_M140(self, params: Params) -> None:
        target = self._target(params, self.bed, 0.0)
        if target is not None:
            self.bed.set_target(target)

    def _wait(self, heater: Heater, residency_s: float, wait_for_cooling: bool, bed: bool) -> None:
        if heater.target <= 0 and not wait_for_cooling:
            return
        if not wait_for_cooling and heater.temperature() > heater.target + TEMP_WINDOW_C:
            return  # S: "wait only when heating"
        clock = self.printer.clock
        settled_since: float | None = None
        next_report = 0.0
        while True:
            now = clock.now()
            close = abs(heater.temperature() - heater.target) <= TEMP_WINDOW_C
            settled_since = (settled_since or now) if close else None
            left = None if settled_since is None else residency_s - (now - settled_since)
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + 1.0  # Marlin prints the heater states each second
                self.printer.send(self._wait_report(left, bed))
            if left is not None and left <= 0:
                return
            self.printer.pause(0.01, busy=True)

    def cmd_M109(self, params: Params) -> None:
        target = self._target(params, self.hotend, HOTEND_OVERSHOOT_C)
        if target is None:
            return
        self.hotend.set_target(target)
        self._wait(self.hotend, TEMP_RESIDENCY_S, wait_for_cooling=params.has("R"), bed=False)

    def cmd_M190(self, params: Params) -> None:
        target = self._target(params, self.bed, 0.0)
        if target is None:
            return
        self.bed.set_target(target)
        self._wait(self.bed, BED_RESIDENCY_S, wait_for_cooling=params.has("R"), bed=True)

    def cmd_M105(self, params: Params) -> str:
        return self.report()

    def cmd_M155(self, params: Params) -> None:
        self.autoreport_s = float(params.int("S", 0) or 0)
        self._next_report = time.monotonic() + self.autoreport_s
