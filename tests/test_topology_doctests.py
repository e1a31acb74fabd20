"""The examples in the topology modules' docstrings run and give what they show."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["topology.layers", "topology.homology", "topology.persistence", "topology.mapper",
           "topology.empty_space", "topology.pipeline", "topology.parallel", "models.mesh_parts", "record_table", "daemon.job_settings"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"gatekeeper.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
