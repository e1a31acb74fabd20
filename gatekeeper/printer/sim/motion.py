"""Motion: G0 G1 G4 G28 G90 G91 G92 M82 M83 M114 M400 M84 M18 M92 M211 M106 M107, with a planner queue."""

from __future__ import annotations

import math
from array import array
from collections import deque
from typing import TYPE_CHECKING

from gatekeeper.printer import protocol as p
from gatekeeper.printer.sim.params import Params

if TYPE_CHECKING:
    from gatekeeper.printer.simulator import VirtualPrinter

__all__ = ["Motion"]

BLOCK_BUFFER_SIZE = 16    # Marlin's planner: a move waits for a free block when 16 are queued
HOMING_S = 8.0            # simulated seconds a G28 of all axes takes
DEFAULT_FEEDRATE_MM_MIN = 1500.0
AXES = ("X", "Y", "Z")


class Motion:
    """Position, modes, homing, soft endstops and the planner's queue of move end times."""

    def __init__(self, printer: "VirtualPrinter"):
        self.printer = printer
        self.steps_per_mm = dict(printer.identity.steps_per_mm)
        self.reset()
        for code in ("G0", "G1", "G4", "G28", "G90", "G91", "G92", "M82", "M83", "M114", "M400",
                     "M84", "M18", "M92", "M211", "M106", "M107"):
            printer.register(code, getattr(self, f"cmd_{code}"))

    def reset(self) -> None:
        self.position = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}
        self.absolute = True
        self.e_absolute = True
        self.homed: set[str] = set()
        self.feedrate_mm_min = DEFAULT_FEEDRATE_MM_MIN
        self.soft_endstops = True
        self.fan_speed = 0
        self.steps_per_mm = dict(self.printer.identity.steps_per_mm)
        self._moves: deque[float] = deque()  # simulated end times of queued moves
        self.moves_done = 0
        self.extruded_xy = array("f")  # x, y of the end of every extruding move, in order (what was laid)

    # -- planner ----------------------------------------------------------------------------
    def _queue_move(self, duration_s: float) -> None:
        clock = self.printer.clock
        while self._moves and self._moves[0] <= clock.now():
            self._moves.popleft()
        while len(self._moves) >= BLOCK_BUFFER_SIZE:  # the ok waits for a free planner block
            self.printer.pause(clock.real_seconds(self._moves[0] - clock.now()) + 1e-4, busy=False)
            while self._moves and self._moves[0] <= clock.now():
                self._moves.popleft()
        start = max(clock.now(), self._moves[-1] if self._moves else 0.0)
        self._moves.append(start + duration_s)
        self.moves_done += 1

    def planner_free(self) -> int:
        """Free planner blocks now (ADVANCED_OK's P: BLOCK_BUFFER_SIZE - moves planned - 1)."""
        now = self.printer.clock.now()
        while self._moves and self._moves[0] <= now:
            self._moves.popleft()
        return max(0, BLOCK_BUFFER_SIZE - len(self._moves) - 1)

    def finish_moves(self) -> None:
        """Block (busy) until every queued move has run."""
        clock = self.printer.clock
        if self._moves:
            self.printer.pause(max(0.0, clock.real_seconds(self._moves[-1] - clock.now())), busy=True)
            self._moves.clear()

    # -- handlers ---------------------------------------------------------------------------
    def _number(self, params: Params, letter: str) -> float | None:
        if self.printer.identity.style == "klipper":
            return params.float(letter)  # ValueError -> "!! Unable to parse move"
        return params.marlin_float(letter)

    def cmd_G1(self, params: Params) -> None:
        try:
            values = {axis: self._number(params, axis) for axis in ("X", "Y", "Z", "E", "F")}
        except ValueError:
            self.printer.error(p.KLIPPER_UNABLE_TO_PARSE_MOVE.format(command=params.command))
            return
        target = dict(self.position)
        for axis in ("X", "Y", "Z"):
            if values[axis] is not None:
                target[axis] = values[axis] if self.absolute else self.position[axis] + values[axis]
        if values["E"] is not None:
            target["E"] = values["E"] if (self.absolute and self.e_absolute) else self.position["E"] + values["E"]
        if values["F"] is not None and values["F"] > 0:
            self.feedrate_mm_min = values["F"]
        if self.printer.objects.skipping:  # a cancelled object: no motion, E's position taken as reached
            self.position["E"] = target["E"]
            return
        moving = [a for a in AXES if target[a] != self.position[a]]
        if self.printer.identity.style == "klipper" and any(a not in self.homed for a in moving):
            self.printer.error(p.KLIPPER_MUST_HOME.format(x=target["X"], y=target["Y"], z=target["Z"], e=target["E"]))
            return
        if self.soft_endstops and self.printer.identity.style != "klipper":
            for axis, size in zip(AXES, self.printer.identity.build_volume_mm):
                if axis in self.homed:
                    target[axis] = min(max(target[axis], 0.0), size)  # Marlin clamps to soft limits
        distance = math.sqrt(sum((target[a] - self.position[a]) ** 2 for a in AXES)) or abs(
            target["E"] - self.position["E"])
        if target["E"] > self.position["E"] and (target["X"], target["Y"]) != (self.position["X"], self.position["Y"]):
            self.extruded_xy.extend((target["X"], target["Y"]))
        self.position = target
        if distance > 0:
            self._queue_move(distance / (self.feedrate_mm_min / 60.0))

    cmd_G0 = cmd_G1

    def cmd_G4(self, params: Params) -> None:
        seconds = (params.marlin_float("P", 0.0) or 0.0) / 1000.0 + (params.marlin_float("S", 0.0) or 0.0)
        self.finish_moves()
        self.printer.pause(self.printer.clock.real_seconds(seconds), busy=True)

    def cmd_G28(self, params: Params) -> None:
        axes = [a for a in AXES if params.has(a)] or list(AXES)
        self.finish_moves()
        self.printer.pause(self.printer.clock.real_seconds(HOMING_S * len(axes) / 3), busy=True)
        for axis in axes:
            self.position[axis] = 0.0
            self.homed.add(axis)

    def cmd_G90(self, params: Params) -> None:
        self.absolute = True
        self.e_absolute = True

    def cmd_G91(self, params: Params) -> None:
        self.absolute = False

    def cmd_M82(self, params: Params) -> None:
        self.e_absolute = True

    def cmd_M83(self, params: Params) -> None:
        self.e_absolute = False

    def cmd_G92(self, params: Params) -> None:
        letters = [a for a in ("X", "Y", "Z", "E") if params.has(a)] or ["X", "Y", "Z", "E"]
        for axis in letters:
            self.position[axis] = params.marlin_float(axis, 0.0) or 0.0

    def cmd_M114(self, params: Params) -> None:
        p = self.position
        if self.printer.identity.style == "klipper":
            self.printer.send(f"X:{p['X']:.6f} Y:{p['Y']:.6f} Z:{p['Z']:.6f} E:{p['E']:.6f}")
            return
        counts = " ".join(f"{a}:{round(p[a] * self.steps_per_mm[a])}" for a in AXES)
        self.printer.send(f"X:{p['X']:.2f} Y:{p['Y']:.2f} Z:{p['Z']:.2f} E:{p['E']:.2f} Count {counts}")

    def cmd_M400(self, params: Params) -> None:
        self.finish_moves()

    def cmd_M84(self, params: Params) -> None:
        self.homed.clear()  # motors off: the position can no longer be trusted

    cmd_M18 = cmd_M84

    def cmd_M92(self, params: Params) -> None:
        for axis in ("X", "Y", "Z", "E"):
            if params.has(axis):
                self.steps_per_mm[axis] = params.marlin_float(axis, self.steps_per_mm[axis])

    def cmd_M211(self, params: Params) -> None:
        if params.has("S"):
            self.soft_endstops = bool(params.int("S", 1))
            return  # M211 S<n> sets, only M211 alone reports (M211.cpp)
        x, y, z = self.printer.identity.build_volume_mm
        self.printer.send(p.SOFT_ENDSTOPS_STATE.format(digit=int(self.soft_endstops),
                                                       state="ON" if self.soft_endstops else "OFF"))
        self.printer.send(p.SOFT_ENDSTOPS_LIMITS.format(min_x=0.0, min_y=0.0, min_z=0.0, max_x=x, max_y=y, max_z=z))

    def cmd_M106(self, params: Params) -> None:
        self.fan_speed = max(0, min(255, params.int("S", 255)))

    def cmd_M107(self, params: Params) -> None:
        self.fan_speed = 0

    def settings_lines(self) -> list[str]:
        """The M92 line of M503, as Marlin prints it."""
        s = self.steps_per_mm
        return [f"M92 X{s['X']:.2f} Y{s['Y']:.2f} Z{s['Z']:.2f} E{s['E']:.2f}"]
