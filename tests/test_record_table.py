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
