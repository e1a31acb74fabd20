"""Line numbers of the keys of a TOML text: tomllib reports positions only for syntax errors.

The rule files, the daemon config and the printer profiles all name the line of a bad key
("line 7, key 'at_most': ..."), found by scanning the text with these.
"""

from __future__ import annotations

import re

__all__ = ["key_lines", "line_of"]

_HEADER_AOT = re.compile(r"^\s*\[\[\s*([A-Za-z0-9_\-\"'. ]+?)\s*\]\]")
_HEADER_TABLE = re.compile(r"^\s*\[\s*([A-Za-z0-9_\-\"'. ]+?)\s*\]")
_KEY = re.compile(r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)\s*=")
_KEY_PART = re.compile(r"\"[^\"]*\"|'[^']*'|[A-Za-z0-9_\-]+")


def _key_parts(dotted: str) -> tuple:
    """``a . "b.c"`` -> ``("a", "b.c")``: the parts of a dotted TOML key, quotes removed."""
    return tuple(part.strip("\"'") for part in _KEY_PART.findall(dotted))


def key_lines(text: str) -> dict[tuple, int]:
    """Line numbers (1-based) of the tables and keys of a TOML text.

    tomllib reports no positions for valid documents, so this scans the text: table headers,
    array-of-table headers (counted, so the third ``[[rule]]`` is ``("rule", 2)``; the first
    is also ``("rule",)``) and keys at the start of a line; a dotted key or header
    (``printer.port = 1``, ``[a.b]``) stands under each of its prefixes. Multi-line strings
    are skipped. O(lines).

    Returns
    -------
    dict
        ``("ruleset",) -> 3``, ``("ruleset", "models") -> 4``, ``("rule", 0) -> 7``,
        ``("rule", 0, "at_most") -> 10``, ``("foo",) -> 1`` for a top-level key.

    Examples
    --------
    >>> key_lines('[[rule]]\\nname = "a"\\n[[rule]]\\nat_most = 0\\n')[("rule", 1, "at_most")]
    4
    """
    lines: dict[tuple, int] = {}
    counts: dict[tuple, int] = {}  # array-of-tables headers seen so far, by name
    table: tuple = ()
    in_multiline: str | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        if in_multiline:
            if in_multiline in line:
                in_multiline = None
            continue
        match = _HEADER_AOT.match(line)
        if match:
            name = _key_parts(match.group(1))
            index = counts.get(name, 0)
            counts[name] = index + 1
            for end in range(1, len(name) + 1):
                lines.setdefault(name[:end], number)
            table = name + (index,)
            lines.setdefault(table, number)
            continue
        match = _HEADER_TABLE.match(line)
        if match:
            table = _key_parts(match.group(1))
            for end in range(1, len(table) + 1):
                lines.setdefault(table[:end], number)
            continue
        match = _KEY.match(line)
        if match:
            key = _key_parts(match.group(1))
            for end in range(1, len(key) + 1):
                lines.setdefault(table + key[:end], number)
            rest = line[match.end():]
            for quote in ('"""', "'''"):
                if rest.count(quote) % 2 == 1:  # a multi-line string starts here
                    in_multiline = quote
    return lines


def line_of(lines: dict[tuple, int], loc: tuple) -> int | None:
    """The line of the deepest known prefix of a key path."""
    for end in range(len(loc), 0, -1):
        if loc[:end] in lines:
            return lines[loc[:end]]
    return None
