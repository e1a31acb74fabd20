"""Per-component lists kept as columns read, validate and serialise as the lists of records they stand for."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from pydantic import ValidationError

from gatekeeper.results import (ComponentInfo, ComponentTable, GraphSummary, HoleInfo, IslandInfo, IslandTable,
                                LayerInfo)


def _table(n=5, sizes=None):
    return ComponentTable({"id": np.arange(n), "cells": np.arange(n) * 3 + 1,
                           "bbox_mm": np.arange(4 * n, dtype=float).reshape(n, 4), "holes": np.arange(n) % 2,
                           "hole_sizes": sizes})


def _records(n=5):
    return [ComponentInfo(id=k, cells=3 * k + 1, bbox_mm=[4.0 * k + j for j in range(4)], holes=k % 2)
            for k in range(n)]


def test_a_table_reads_as_its_list_of_records():
    table, records = _table(), _records()
    assert len(table) == 5 and list(table) == records
    assert table[0] == records[0] and table[-1] == records[-1] and table[1:3] == records[1:3]
    assert table[::2] == records[::2] and table[7:] == []
    assert next(c for c in table if c.id == 3).cells == 10
    assert sum(c.holes for c in table) == 2
    with pytest.raises(IndexError):
        table[5]
    assert table == records and table != records[:4] and table == _table()
    assert table.to_list() == [r.model_dump() for r in records]


def test_it_validates_and_serialises_as_the_list_would():
    layer = LayerInfo(index=2, z_mm=0.4, components=_table())
    as_list = LayerInfo(index=2, z_mm=0.4, components=[r.model_dump() for r in _records()])
    assert layer == as_list and isinstance(as_list.components, ComponentTable)
    assert layer.model_dump() == {"index": 2, "z_mm": 0.4, "components": [r.model_dump() for r in _records()]}
    assert json.loads(layer.model_dump_json()) == json.loads(as_list.model_dump_json())
    assert LayerInfo.model_validate_json(layer.model_dump_json()) == layer
    with pytest.raises(ValidationError):  # a record missing a field, as list[ComponentInfo] would refuse it
        LayerInfo(index=0, z_mm=0.0, components=[{"id": 0, "cells": 1, "holes": 0}])
    with pytest.raises(ValidationError):
        LayerInfo(index=0, z_mm=0.0, components=[{"id": 0, "cells": "many", "bbox_mm": [0, 0, 1, 1], "holes": 0}])
    schema = LayerInfo.model_json_schema()
    assert schema["properties"]["components"]["type"] == "array"


def test_nested_records_and_defaults_survive_the_round_trips():
    sizes = [[HoleInfo(area_mm2=0.16, cells=1, centroid_mm=[1.0, 2.0])], [], None]
    table = _table(3, sizes)
    assert table[0].hole_sizes[0].cells == 1 and table[2].hole_sizes is None
    assert table.to_list()[0]["hole_sizes"] == [{"area_mm2": 0.16, "cells": 1, "centroid_mm": [1.0, 2.0],
                                                 "birth": None, "death": None}]
    assert pickle.loads(pickle.dumps(table)) == table
    islands = IslandTable({"layer": np.array([1, 4]), "component": np.array([0, 2]), "z_mm": np.array([0.2, 0.8]),
                           "x_mm": np.array([1.5, 2.5]), "y_mm": np.array([3.0, 4.0]), "supported": None})
    assert islands[1] == IslandInfo(layer=4, component=2, z_mm=0.8, x_mm=2.5, y_mm=4.0)
    assert islands[0].supported is None and len(IslandTable.empty()) == 0
    with pytest.raises(ValueError):
        IslandTable({"layer": np.array([1])})  # every field must be given
    with pytest.raises(ValueError):
        ComponentTable({"id": np.arange(2), "cells": np.arange(3), "bbox_mm": None, "holes": None, "hole_sizes": None})


def test_a_summary_copied_with_a_plain_list_of_islands_still_dumps():
    summary = GraphSummary(nodes=2, edges=1, bodies=1, cycles=0, holes=0, islands=1, max_components_per_layer=1,
                           island_nodes=[IslandInfo(layer=1, component=0, z_mm=0.2, x_mm=1.0, y_mm=1.0)])
    assert isinstance(summary.island_nodes, IslandTable)
    marked = summary.model_copy(update={"island_nodes": [summary.island_nodes[0].model_copy(update={"supported": True})]})
    assert json.loads(marked.model_dump_json())["island_nodes"][0]["supported"] is True


def _islands(n, start=0):
    rng = np.random.default_rng(n)
    return IslandTable({"layer": np.arange(start, start + n), "component": rng.integers(0, 9, n),
                        "z_mm": rng.random(n) * 100, "x_mm": rng.random(n) * 1e-7, "y_mm": rng.random(n) * 1e17,
                        "supported": None})


def _summary_with_tables(big=9):
    """A summary whose tables are bigger and smaller than one chunk, with nested records and a NaN."""
    sizes = [[HoleInfo(area_mm2=float("nan"), cells=1, centroid_mm=[1.0, 2.0])], [], None]
    layers = [LayerInfo(index=0, z_mm=0.0, components=_table(3, sizes)), LayerInfo(index=1, z_mm=0.2, components=_table(0)),
              LayerInfo(index=2, z_mm=0.4, components=_table(big))]
    return GraphSummary(nodes=big + 3, edges=1, bodies=1, cycles=0, holes=2, islands=big, island_nodes=_islands(big),
                        max_components_per_layer=big, layers=layers)


@pytest.mark.parametrize("indent", [None, 2, 4])
@pytest.mark.parametrize("inline", [0, 5, 10_000])
def test_written_json_is_the_dumped_json_byte_for_byte(monkeypatch, indent, inline):
    import io

    from gatekeeper import record_table

    monkeypatch.setattr(record_table, "_CHUNK_ROWS", 4)  # tables of 3, 9 and 0 rows: one chunk, several, none
    monkeypatch.setattr(record_table, "_INLINE_ROWS", inline)  # all streamed, some inline, all inline
    summary = _summary_with_tables()
    out = io.BytesIO()
    record_table.write_json(summary, out, indent=indent)
    assert out.getvalue() == summary.model_dump_json(indent=indent).encode()
    assert len(json.loads(out.getvalue())["island_nodes"]) == 9


def test_a_big_table_is_written_in_chunks_not_as_one_string(monkeypatch):
    """The raw resin dragon's tables hold 1.78 M rows, 14x the rows write_json dumps inline; here
    35,000 islands against constants cut to scale (8x the inline rows, 85 chunks), written under
    tracemalloc: it holds a chunk at a time, not the whole text (which dumping it at once must hold)."""
    import io
    import tracemalloc

    from gatekeeper import record_table

    monkeypatch.setattr(record_table, "_INLINE_ROWS", 4096)
    monkeypatch.setattr(record_table, "_CHUNK_ROWS", 410)
    summary = GraphSummary(nodes=0, edges=0, bodies=0, cycles=0, holes=0, islands=35_000,
                           island_nodes=_islands(35_000), max_components_per_layer=0)
    size = len(summary.model_dump_json(indent=2))
    sink = type("Sink", (io.RawIOBase,), {"written": 0, "writable": lambda self: True,
                                           "write": lambda self, b: setattr(self, "written", self.written + len(b)) or len(b)})()
    tracemalloc.start()
    try:
        record_table.write_json(summary, sink, indent=2)
        streamed_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        summary.model_dump_json(indent=2)
        whole_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert sink.written == size
    assert whole_peak > size  # the check can fail: the string at once is traced
    assert streamed_peak < size / 10, (streamed_peak, size)


def test_sorted_by_orders_rows_as_sorting_the_records_would():
    islands = IslandTable({"layer": np.array([3, 1, 3, 1, 2]), "component": np.array([0, 5, 0, 2, 7]),
                           "z_mm": np.arange(5.0), "x_mm": np.arange(5.0), "y_mm": np.arange(5.0), "supported": None})
    key = lambda i: (i.layer, i.component)  # noqa: E731
    assert list(islands.sorted_by("layer", "component")) == sorted(islands, key=key)  # stable: z 0 before z 2
    as_lists = IslandTable({name: (None if c is None else c.tolist()) for name, c in islands._columns.items()})
    assert list(as_lists.sorted_by("layer", "component")) == sorted(islands, key=key)
    assert len(IslandTable.empty().sorted_by("layer")) == 0
