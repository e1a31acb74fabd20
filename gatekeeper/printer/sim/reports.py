"""Identity and messages: M115 M503 M117 M118 M110 M112 and Prusa's M862 checks."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gatekeeper.printer import protocol as p
from gatekeeper.printer.sim.params import Params

if TYPE_CHECKING:
    from gatekeeper.printer.simulator import VirtualPrinter

__all__ = ["Reports", "QUIET_CODES"]

# Commands a slicer's start G-code holds that a Marlin build accepts with a bare ok here
# (acceleration and jerk limits, linear advance, progress, flow/speed factors, units, beeps,
# mesh leveling); the simulation keeps no state for them.
QUIET_CODES = ("G21", "G29", "G80", "M17", "M73", "M75", "M76", "M77", "M149", "M201", "M203", "M204",
               "M205", "M220", "M221", "M300", "M302", "M413", "M500", "M501", "M502", "M900",
               "M907", "T0")


class Reports:
    def __init__(self, printer: "VirtualPrinter"):
        self.printer = printer
        for code in ("M0", "M1", "M115", "M503", "M117", "M118", "M110", "M112", "M862.1", "M862.2", "M862.3"):
            printer.register(code, getattr(self, "cmd_" + code.replace(".", "_")))
        for code in QUIET_CODES:
            printer.register(code, lambda params: None)

    def cmd_M0(self, params: Params) -> None:
        """Pause for the user: S<seconds> or P<ms> wait with ``busy: paused for user``.

        Without a time a real printer waits for a click on its LCD; the simulation has no user,
        so it goes on at once, as if the click came straight away.
        """
        seconds = (params.marlin_float("S", 0.0) or 0.0) + (params.marlin_float("P", 0.0) or 0.0) / 1000.0
        self.printer.motion.finish_moves()
        self.printer.pause(self.printer.clock.real_seconds(seconds), busy=True, reason=p.BUSY_PAUSED_FOR_USER)

    cmd_M1 = cmd_M0

    def cmd_M115(self, params: Params) -> str | None:
        identity = self.printer.identity
        lines = identity.m115_lines()
        if identity.style == "klipper":
            return lines[0]
        if params.has("U"):  # Prusa: "M115 U3.13.3" checks the version, prints nothing when newer
            return None
        for line in lines:
            self.printer.send(line)
        return None

    def cmd_M503(self, params: Params) -> None:
        m92 = self.printer.motion.settings_lines()[0]
        for line in self.printer.identity.settings_report:
            self.printer.send(line.replace("{M92}", m92))

    def cmd_M117(self, params: Params) -> None:
        self.printer.lcd_text = params.text
        self.printer.lcd_messages.append(params.text)

    def cmd_M118(self, params: Params) -> None:
        text = params.text
        prefix = ""
        while text[:2].upper() in ("E1", "A1", "P0", "P1", "P2") and (len(text) == 2 or text[2] == " "):
            prefix = {"E1": "echo:", "A1": "//"}.get(text[:2].upper(), prefix)
            text = text[2:].lstrip()
        if self.printer.identity.style == "klipper":
            prefix = "echo: "
        self.printer.send(prefix + text)

    def cmd_M110(self, params: Params) -> None:
        """Set the last line number; an unnumbered ``M110 N5`` too (a numbered one was set already)."""
        if params.has("N"):
            self.printer.last_line_no = params.int("N", 0)

    def cmd_M112(self, params: Params) -> None:
        self.printer.halt("Shutdown due to M112 command")

    # Prusa's print checks: Q asks, P compares (a mismatch only warns on the LCD).
    # MK3S answers bare (Marlin_main.cpp case 862); Buddy as "echo:  M862.x ..." (M862_1.cpp, M862_2_3.cpp).
    def cmd_M862_1(self, params: Params) -> None:
        if params.has("Q"):
            self._m862(f"{self.printer.identity.nozzle_diameter_mm:.2f}", "M862.1 T0 P")

    def cmd_M862_2(self, params: Params) -> None:
        if params.has("Q"):
            self._m862(str(self.printer.identity.printer_type), "M862.2 P")

    def cmd_M862_3(self, params: Params) -> None:
        if params.has("Q"):
            self._m862(str(self.printer.identity.printer_model), "M862.3 P ", quoted=True)

    def _m862(self, value: str, echo_code: str, *, quoted: bool = False) -> None:
        if not self.printer.identity.m862_echo:
            self.printer.send(value)
            return
        shown = f'"{value}"' if quoted else value
        self.printer.send(f"{p.ECHO_PREFIX}  {echo_code}{shown}")
