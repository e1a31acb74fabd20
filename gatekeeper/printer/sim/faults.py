"""Seeded, reproducible fault injection for the simulated printer.

A plan is written as ``corrupt:0.02,drop_ok:0.01,reset_at:500,disconnect_at:800,fatal_at:300,slow:0.05``
(and ``garble_at:N``):

corrupt:R        R of the numbered lines received get exactly one corrupted byte (before the
                 firmware checks them, so it sees a bad checksum or line number)
drop_ok:R        R of the oks are lost on the way to the host (the line *was* executed)
reset_at:N       the board resets when line N arrives (not executed): a fresh ``start``
                 banner, every state forgotten, line numbers too
disconnect_at:N  the USB link goes away when line N arrives (not executed)
fatal_at:N       thermal runaway at line N (not executed): the firmware kills itself and
                 answers nothing more until it is reset
garble_at:N      the numbered line N arrives damaged every time it is sent (a line the
                 firmware always misreads), so its resend requests repeat until the host gives up
slow:S           every ok is sent S seconds late

On Klipper, which checks no line numbers (hosts send it plain lines), N of reset_at,
disconnect_at and fatal_at counts every non-empty line received since power-on; a Klipper
"reset" is its MCU connection lost: a shutdown, still answering.

Every random draw comes from its own seeded generator, one per kind of fault, in the order
lines arrive: the same seed and the same host traffic give the same faults.
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass, fields

from gatekeeper.errors import GatekeeperError

__all__ = ["FaultPlan", "FaultInjector", "FaultSpecError", "corrupt_one_byte"]

_RATES = ("corrupt", "drop_ok")
_LINES = ("reset_at", "disconnect_at", "fatal_at", "garble_at")
_SECONDS = ("slow",)
# A corrupted byte never becomes a line ending: that would split the line in two, a different
# fault (and one Marlin cannot always catch: the second half is an unnumbered, unchecked line).
_LINE_ENDINGS = (10, 13)
_NUMBERED = re.compile(rb" *N(\d+)")


class FaultSpecError(GatekeeperError):
    """A fault plan string cannot be read."""


@dataclass(frozen=True)
class FaultPlan:
    """What goes wrong, and when (see the module docstring for each field)."""

    corrupt: float = 0.0
    drop_ok: float = 0.0
    reset_at: int | None = None
    disconnect_at: int | None = None
    fatal_at: int | None = None
    garble_at: int | None = None
    slow: float = 0.0

    @classmethod
    def parse(cls, spec: str | None) -> "FaultPlan":
        """Read ``name:value,name:value``; "" or None is no fault. Raises FaultSpecError."""
        values: dict[str, float | int] = {}
        for item in (spec or "").split(","):
            item = item.strip()
            if not item:
                continue
            name, sep, raw = item.partition(":")
            name = name.strip()
            if not sep or name not in _RATES + _LINES + _SECONDS:
                known = ", ".join(f.name for f in fields(cls))
                raise FaultSpecError(f"fault {item!r}: expected name:value with name one of {known}")
            try:
                value: float | int = int(raw) if name in _LINES else float(raw)
            except ValueError:
                raise FaultSpecError(f"fault {item!r}: {raw!r} is not a number") from None
            if name in _RATES and not 0.0 <= value <= 1.0:
                raise FaultSpecError(f"fault {item!r}: a rate must be between 0 and 1")
            if value < 0:
                raise FaultSpecError(f"fault {item!r}: must not be negative")
            values[name] = value
        return cls(**values)

    def __str__(self) -> str:
        parts = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value not in (None, 0, 0.0):
                parts.append(f"{f.name}:{value}")
        return ",".join(parts)


def corrupt_one_byte(raw: bytes, rng: random.Random) -> bytes:
    """`raw` with exactly one byte replaced by a different one.

    The leading ``N`` and the line ending are spared: Marlin checks only lines that start with
    ``N``, so a changed first byte would turn the line into an unchecked command rather than
    into the bad checksum this fault stands for.
    """
    body_end = len(raw.rstrip(b"\r\n"))
    if body_end < 2:
        return raw
    position = rng.randrange(1, body_end)
    choices = [b for b in range(256) if b != raw[position] and b not in _LINE_ENDINGS]
    return raw[:position] + bytes([rng.choice(choices)]) + raw[position + 1:]


class FaultInjector:
    """A FaultPlan in action: the seeded draws and the one-shot faults already fired."""

    def __init__(self, plan: FaultPlan | None = None, seed: int = 0):
        self.plan = plan or FaultPlan()
        self.seed = seed
        self._corrupt_rng = random.Random(f"{seed}:corrupt")
        self._drop_rng = random.Random(f"{seed}:drop_ok")
        self._fired: set[str] = set()
        self.corrupted_lines = 0
        self.dropped_oks = 0

    def corrupt(self, raw: bytes) -> bytes:
        """The line as the firmware receives it (a numbered line is corrupted at the plan's rate)."""
        numbered = _NUMBERED.match(raw)
        if numbered and self.plan.garble_at is not None and int(numbered.group(1)) == self.plan.garble_at:
            self.corrupted_lines += 1
            return corrupt_one_byte(raw, self._corrupt_rng)
        if self.plan.corrupt <= 0 or not numbered:
            return raw
        if self._corrupt_rng.random() >= self.plan.corrupt:
            return raw
        self.corrupted_lines += 1
        return corrupt_one_byte(raw, self._corrupt_rng)

    def drop_ok(self) -> bool:
        """Whether this ok is lost on the wire."""
        if self.plan.drop_ok <= 0 or self._drop_rng.random() >= self.plan.drop_ok:
            return False
        self.dropped_oks += 1
        return True

    def fires(self, kind: str, line_no: int | None) -> bool:
        """Whether the one-shot fault `kind` ("reset_at", ...) fires at this line (number, or Klipper's count)."""
        at = getattr(self.plan, kind)
        if at is None or line_no is None or kind in self._fired or line_no < at:
            return False
        self._fired.add(kind)
        return True
