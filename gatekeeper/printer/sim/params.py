"""G-code arguments as Marlin's parser reads them: a command code and letter-value parameters."""

from __future__ import annotations

import re
from dataclasses import dataclass

from gatekeeper.gcode.words import read_word

__all__ = ["Params", "parse_command"]

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")
_WORD = re.compile(r"([A-Za-z])([^A-Za-z\s]*)")


@dataclass
class Params:
    """One command split into its code ("G1", "M862.1", "T0") and parameters.

    text is everything after the code (M117's message, M23's file name); values holds the
    letter parameters (upper case) as the raw strings that follow each letter.
    """

    code: str
    text: str
    values: dict[str, str]
    command: str

    def has(self, letter: str) -> bool:
        return letter in self.values

    def float(self, letter: str, default: float | None = None) -> float | None:
        """The value after `letter` as Klipper reads it: all of it must be a number, else ValueError."""
        if letter not in self.values:
            return default
        value = self.values[letter]
        if not _NUMBER.fullmatch(value):
            raise ValueError(f"unable to parse {letter}{value} in {self.command!r}")
        return float(value)

    def marlin_float(self, letter: str, default: float | None = None) -> float | None:
        """The value after `letter` as Marlin reads it (strtod): the leading number, 0 when none."""
        if letter not in self.values:
            return default
        found = _NUMBER.match(self.values[letter])
        return float(found.group()) if found else 0.0

    def int(self, letter: str, default: int | None = None) -> int | None:
        value = self.marlin_float(letter, None)
        return default if value is None else int(value)


def parse_command(command: str) -> Params | None:
    """Split a command as Marlin reads it (gcode/words.read_word: ``M0104`` is M104); None when
    it does not start with a letter and a number (not G-code)."""
    word = read_word(command)
    if word is None:
        return None
    code, text = word.code, word.args
    values: dict[str, str] = {}
    for letter, value in _WORD.findall(text):
        values.setdefault(letter.upper(), value)
    return Params(code=code, text=text, values=values, command=command)
