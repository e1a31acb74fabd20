"""Cancelling objects: M486 as Marlin's CANCEL_OBJECTS and Prusa's Buddy firmware run it.

``M486 T<n>`` resets (nothing cancelled, no object active) and says how many objects there
are; ``S<n>`` starts object n (``S-1``: not an object); ``P<n>`` cancels object n, ``U<n>``
un-cancels it, ``C`` cancels the active one; ``A<name>`` names it (Prusa, RepRapFirmware; Marlin
ignores it). While the active object is cancelled the motion is skipped as Marlin's
``get_destination_from_command`` and planner do: X, Y and Z stay where they are and E's
position moves to its target without extruding (Motion reads `skipping`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from gatekeeper.printer.sim.params import Params, parse_command

if TYPE_CHECKING:
    from gatekeeper.printer.simulator import VirtualPrinter

__all__ = ["CancelObjects"]

MAX_OBJECTS = 32  # Marlin keeps the cancelled set in a uint32_t: objects 0..31
_NAME = re.compile(r"(?:^|\s)[AN](?![-\d])", re.IGNORECASE)  # A<name> / N<name>: the rest of the line


class CancelObjects:
    def __init__(self, printer: "VirtualPrinter"):
        self.printer = printer
        self.reset()
        printer.register("M486", self.cmd_M486)

    def reset(self) -> None:
        self.cancelled: set[int] = set()
        self.active = -1
        self.count = 0
        self.names: dict[int, str] = {}

    @property
    def skipping(self) -> bool:
        """True while the active object is a cancelled one: its moves are not made."""
        return self.active in self.cancelled

    def cmd_M486(self, params: Params) -> None:
        named = _NAME.search(params.text)
        if named is not None:  # the letters of a name ("copy 0") are no parameters
            params = parse_command("M486 " + params.text[:named.start()]) or params
        if params.has("T"):
            self.reset()
            self.count = max(0, params.int("T", 0))
        if params.has("S"):
            n = params.int("S", -1)
            self.active = n if 0 <= n < MAX_OBJECTS else -1
            self.count = max(self.count, self.active + 1)
        if params.has("C") and self.active >= 0:
            self.cancelled.add(self.active)
        if params.has("P") and 0 <= params.int("P", -1) < MAX_OBJECTS:
            self.cancelled.add(params.int("P"))
        if params.has("U"):
            self.cancelled.discard(params.int("U", -1))
        if named is not None and self.active >= 0:
            self.names[self.active] = params_name(named.string[named.end():])


def params_name(text: str) -> str:
    return text.strip().strip('"')
