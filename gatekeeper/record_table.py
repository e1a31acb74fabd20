"""A list of pydantic records kept as columns: what a big report's per-component lists are.

The raw dragon at resin resolution has 538,157 layer components and 351,000 islands. As
pydantic objects (a dict, a fields-set, a list of four floats each) they took 1.25 GB, most of
that job's peak memory, for data the topology already holds as numpy columns. A RecordTable
holds those columns and reads as the list of records it stands for: `len`, indexing, slices
and iteration give the record models (made on demand, so a rule or report walking them holds
one at a time), and pydantic validates and serialises a field of this type exactly as it
would `list[Record]` (a list of dicts or models in, a list of dicts out; the JSON schema is
the list's). Field names, values and order are those of the record model.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, TypeAdapter
from pydantic_core import core_schema

__all__ = ["RecordTable"]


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
        values = self._values(0, self._n)
        names = list(values)
        rows = [dict(zip(names, row)) for row in zip(*values.values())]
        nested = [name for name in names if self._columns[name] is not None and not isinstance(self._columns[name], np.ndarray)]
        for row in rows:
            for name in nested:
                row[name] = _plain(row[name])
        return rows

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
    def _serialise(cls, value) -> list:
        return value.to_list() if isinstance(value, RecordTable) else [_plain(v) for v in value]

    @classmethod
    def __get_pydantic_core_schema__(cls, source, handler) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            cls._validate, serialization=core_schema.plain_serializer_function_ser_schema(cls._serialise))

    @classmethod
    def __get_pydantic_json_schema__(cls, schema, handler):
        return handler(TypeAdapter(list[cls.record]).core_schema)


def _plain(value):
    """Models inside a value as dicts (model_dump), recursively through lists."""
    if isinstance(value, BaseModel):
        return value.model_dump()
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value
