"""A list of pydantic records kept as columns: what a big report's per-component lists are.

The raw dragon at resin resolution has 538,157 layer components and 351,000 islands. As
pydantic objects (a dict, a fields-set, a list of four floats each) they took 1.25 GB, most of
that job's peak memory, for data the topology already holds as numpy columns. A RecordTable
holds those columns and reads as the list of records it stands for: `len`, indexing, slices
and iteration give the record models (made on demand, so a rule or report walking them holds
one at a time), and pydantic validates and serialises a field of this type exactly as it
would `list[Record]` (a list of dicts or models in, a list of dicts out; the JSON schema is
the list's). Field names, values and order are those of the record model.

`write_json` writes a model holding tables as the JSON `model_dump_json` gives, a few thousand
records at a time: the raw resin dragon's report is 410 MB of indented JSON, which as one string
(and the list of dicts behind it) took that job's peak from 250 MB to 1.19 GB.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import Sequence
from contextvars import ContextVar
from typing import Any, BinaryIO, ClassVar

import numpy as np
from pydantic import BaseModel, TypeAdapter
from pydantic_core import core_schema, to_json

__all__ = ["RecordTable", "write_json"]

_STREAMED: ContextVar["_Streamed | None"] = ContextVar("record_tables_streamed", default=None)
_CHUNK_ROWS = 4096  # records serialised at once by write_json
# write_json dumps this many rows of small tables with the model, at to_json's speed: the dragon's
# vertices at 0.2 / 0.4 mm have 121k rows (tables of both views), the raw resin dragon 1.78 M. Each
# inline row costs ~0.6 kB of peak (the text thrice: pydantic's, Python's, encoded): 2^18 rows
# took that job's peak from 279 to 430 MiB.
_INLINE_ROWS = 1 << 17


class RecordTable(Sequence):
    """Records of one pydantic model as columns; subclasses set `record`.

    Parameters
    ----------
    columns : dict
        Field name -> an array of n rows (numpy: (n,) or (n, k), read back with tolist), a list
        of n Python values, or None (the field's default in every row). Every field of
        `record` must be given.

    Examples
    --------
    >>> from pydantic import BaseModel
    >>> class Point(BaseModel):
    ...     x: int
    ...     tag: str | None = None
    >>> class Points(RecordTable):
    ...     record = Point
    >>> t = Points({"x": np.array([3, 4]), "tag": None})
    >>> (len(t), t[1], t.to_list())
    (2, Point(x=4, tag=None), [{'x': 3, 'tag': None}, {'x': 4, 'tag': None}])
    >>> t == [Point(x=3), Point(x=4)]
    True
    """

    record: ClassVar[type[BaseModel]]
    __slots__ = ("_columns", "_n")

    def __init__(self, columns: dict[str, Any]):
        names = tuple(self.record.model_fields)
        if set(columns) != set(names):
            raise ValueError(f"{type(self).__name__} needs the columns {names}, got {tuple(columns)}")
        lengths = {len(c) for c in columns.values() if c is not None}
        if len(lengths) > 1:
            raise ValueError(f"{type(self).__name__} columns differ in length: {sorted(lengths)}")
        self._columns = {name: columns[name] for name in names}
        self._n = lengths.pop() if lengths else 0

    # -- the list of records ---------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    def _values(self, start: int, stop: int) -> dict[str, list]:
        """Python values of rows start..stop-1, per field."""
        out = {}
        for name, column in self._columns.items():
            if column is None:
                out[name] = [self.record.model_fields[name].get_default(call_default_factory=True)] * (stop - start)
            elif isinstance(column, np.ndarray):
                out[name] = column[start:stop].tolist()
            else:
                out[name] = list(column[start:stop])
        return out

    def _records(self, start: int, stop: int) -> list[BaseModel]:
        values = self._values(start, stop)
        names = list(values)
        # model_construct: the values are the table's own, checked when it was made.
        return [self.record.model_construct(**dict(zip(names, row))) for row in zip(*values.values())]

    def __getitem__(self, index):
        if isinstance(index, slice):
            start, stop, step = index.indices(self._n)
            if step != 1:
                return self._records(0, self._n)[index]
            return self._records(start, max(start, stop))
        i = int(index)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(f"record {index} of {self._n}")
        return self._records(i, i + 1)[0]

    def __iter__(self):
        step = 4096  # a batch of records at a time: a walk over a big table holds one batch
        for start in range(0, self._n, step):
            yield from self._records(start, min(start + step, self._n))

    def to_list(self) -> list[dict]:
        """The records as plain dicts (nested models dumped too), what model_dump gives for a list."""
        return self._rows(0, self._n)

    def _rows(self, start: int, stop: int) -> list[dict]:
        values = self._values(start, stop)
        names = list(values)
        rows = [dict(zip(names, row)) for row in zip(*values.values())]
        nested = [name for name in names if self._columns[name] is not None and not isinstance(self._columns[name], np.ndarray)]
        for row in rows:
            for name in nested:
                row[name] = _plain(row[name])
        return rows

    def sorted_by(self, *names: str) -> "RecordTable":
        """The table with its rows in the order of `sorted(self, key=(row.name, ...))` (stable),
        from the columns, without making a record per row."""
        keys = [np.asarray(self._columns[n]) if isinstance(self._columns[n], np.ndarray) else
                np.array(self._columns[n], dtype=object) for n in names if self._columns[n] is not None]
        if not keys:
            return self
        order = np.lexsort(keys[::-1]) if all(k.dtype != object for k in keys) else \
            np.array(sorted(range(self._n), key=lambda r: tuple(k[r] for k in keys)), dtype=np.int64)
        return type(self)({name: None if c is None else c[order] if isinstance(c, np.ndarray) else [c[r] for r in order]
                           for name, c in self._columns.items()})

    def __eq__(self, other) -> bool:
        if isinstance(other, RecordTable):
            return type(other) is type(self) and self.to_list() == other.to_list()
        if isinstance(other, list):
            return self.to_list() == [_plain(o) for o in other]
        return NotImplemented

    __hash__ = None  # a mutable-looking sequence, like the list it stands for

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._n} x {self.record.__name__})"

    def __reduce__(self):
        return type(self), (self._columns,)

    # -- pydantic -------------------------------------------------------------------------
    @classmethod
    def from_records(cls, records) -> "RecordTable":
        """A table of records given as models or dicts, validated as `list[record]`."""
        models = TypeAdapter(list[cls.record]).validate_python(list(records))
        names = tuple(cls.record.model_fields)
        return cls({name: [getattr(m, name) for m in models] for name in names})

    @classmethod
    def _validate(cls, value):
        return value if isinstance(value, cls) else cls.from_records(value)

    @classmethod
    def _serialise(cls, value) -> list | str:
        streamed = _STREAMED.get()
        if streamed is not None and isinstance(value, RecordTable) and len(value) > streamed.inline:
            streamed.tables.append(value)  # write_json: a marker now, the rows later
            return f"{streamed.nonce}:{len(streamed.tables) - 1}"
        if streamed is not None:
            streamed.inline -= len(value)
        return value.to_list() if isinstance(value, RecordTable) else [_plain(v) for v in value]

    @classmethod
    def __get_pydantic_core_schema__(cls, source, handler) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            cls._validate, serialization=core_schema.plain_serializer_function_ser_schema(cls._serialise))

    @classmethod
    def __get_pydantic_json_schema__(cls, schema, handler):
        return handler(TypeAdapter(list[cls.record]).core_schema)


def write_json(model: BaseModel, out: BinaryIO, *, indent: int | None = None, by_alias: bool = False) -> None:
    """Write `model.model_dump_json(indent=, by_alias=)` to `out` (UTF-8), tables a chunk at a time.

    The model is dumped with its tables inline until they hold _INLINE_ROWS rows, and each
    table after that as a marker string; the text between markers is written as it is, and each
    marked table as its rows, _CHUNK_ROWS at a time, serialised the way pydantic serialises the
    plain serializer's list (inferred types, NaN and inf as null) and indented to the marker's
    depth. Memory: the model's JSON with _INLINE_ROWS rows, plus one chunk.
    """
    streamed = _Streamed(secrets.token_hex(16), _INLINE_ROWS)
    token = _STREAMED.set(streamed)
    try:
        text = model.model_dump_json(indent=indent, by_alias=by_alias)
    finally:
        _STREAMED.reset(token)
    inf_nan = model.model_config.get("ser_json_inf_nan", "null")
    tables, at = streamed.tables, 0
    if not tables:  # all inline: the text is to_json's
        out.write(text.encode())
        return
    for marker in re.finditer(f'"{streamed.nonce}:(\\d+)"', text):
        out.write(text[at:marker.start()].encode())
        at = marker.end()
        line = text[text.rfind("\n", 0, marker.start()) + 1:marker.start()]  # '    "key": '
        pad = b" " * (len(line) - len(line.lstrip(" ")))
        _write_rows(tables[int(marker.group(1))], out, indent, pad, inf_nan)
    out.write(text[at:].encode())


class _Streamed:
    """What one write_json call has set aside: its marker's nonce, the rows it may still dump inline, the tables."""

    def __init__(self, nonce: str, inline: int):
        self.nonce, self.inline, self.tables = nonce, inline, []


def _write_rows(table: RecordTable, out: BinaryIO, indent: int | None, pad: bytes, inf_nan: str) -> None:
    """A table as the JSON array pydantic writes for it, its first bracket where the marker was."""
    if len(table) == 0:
        out.write(b"[]")
        return
    out.write(b"[" if indent is None else b"[\n")
    for start in range(0, len(table), _CHUNK_ROWS):
        body = to_json(table._rows(start, min(start + _CHUNK_ROWS, len(table))), indent=indent, inf_nan_mode=inf_nan)
        if start:
            out.write(b"," if indent is None else b",\n")
        if indent is None:
            out.write(body[1:-1])
        else:  # "[\n" rows "\n]", each line one level deep: shifted to the marker's line
            out.write(pad + body[2:-2].replace(b"\n", b"\n" + pad))
    out.write(b"]" if indent is None else b"\n" + pad + b"]")


def _plain(value):
    """Models inside a value as dicts (model_dump), recursively through lists."""
    if isinstance(value, BaseModel):
        return value.model_dump()
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value
