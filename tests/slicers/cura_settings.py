"""The settings a Cura 4.13 user would send to CuraEngine, evaluated from Cura's own files.

CuraEngine's command line reads a machine definition (``-j``) but evaluates none of its
formulas (``"value": "line_width * 2"``) and no quality profile: it takes each setting's
``default_value``. Cura's front end evaluates the whole setting tree over a stack of
containers and sends every result with ``-s``. This module does the same for one extruder,
from the definitions, variants and quality profiles of Debian's ``cura`` package:

    user overrides > material-specific quality > global quality > nozzle variant
    > extruder definition > machine definition chain (leaf first) > fdmprinter / fdmextruder

A container's entry is a literal or a formula (``=expr`` in ``.inst.cfg``; the ``value``
property of a definition, which beats ``default_value`` all along the chain, as in
Uranium). Formulas are Python expressions over other settings' names, with Cura's helper
functions; with one extruder ``extruderValue(s)`` and ``resolveOrValue`` read the same
namespace and ``resolve`` aggregates are the value itself. Materials (``fdm_materials``,
not unpacked here) are not applied: they set temperatures, not geometry.
"""

from __future__ import annotations

import ast
import builtins
import configparser
import json
import math
from pathlib import Path

__all__ = ["CuraStack", "setting_values", "expand_gcode_tokens"]

_BUILTINS = {name: getattr(builtins, name) for name in ("abs", "all", "any", "bool", "float", "int", "len", "list", "map", "max", "min",
                          "round", "set", "sorted", "str", "sum", "tuple", "zip", "range", "filter")}


def _read_inst(path: Path) -> dict[str, str]:
    """The ``[values]`` of a Cura ``.inst.cfg`` (raw strings; ``=`` starts a formula)."""
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.optionxform = str
    cfg.read(path)
    return dict(cfg["values"]) if cfg.has_section("values") else {}


def _flatten(tree: dict, out: dict[str, dict]) -> None:
    for key, props in tree.items():
        if props.get("type") != "category":
            out.setdefault(key, {}).update({k: v for k, v in props.items() if k != "children"})
        _flatten(props.get("children", {}), out)


class CuraStack:
    """One extruder's setting stack, from a Cura ``resources`` folder.

    Parameters
    ----------
    resources : Path
        ``.../share/cura/resources`` (holds definitions/, extruders/, variants/, quality/).
    machine : str
        Definition id, e.g. ``creality_ender3`` or ``ultimaker2``.
    quality : list of str
        ``.inst.cfg`` paths relative to ``resources/quality``, lowest priority first
        (the global quality, then the material-specific one).
    variant : str or None
        ``.inst.cfg`` path relative to ``resources/variants`` (the nozzle).
    user : dict
        The user's own changes (strings, as in a profile; ``=`` starts a formula).
    """

    def __init__(self, resources: Path, machine: str, *, quality: list[str] = (), variant: str | None = None,
                 user: dict[str, str] | None = None):
        self.resources = Path(resources)
        self.props: dict[str, dict] = {}
        chain = self._chain("definitions", machine)
        extruder_id = self._load("definitions", machine, merged=True).get("metadata", {}) \
            .get("machine_extruder_trains", {}).get("0")
        if extruder_id:
            chain += self._chain("extruders", extruder_id)
        for doc in chain:  # root first: fdmprinter, ..., machine, fdmextruder, ..., the extruder
            _flatten(doc.get("settings", {}), self.props)
            for key, override in doc.get("overrides", {}).items():
                self.props.setdefault(key, {}).update(override)
        self.layers: list[dict[str, object]] = [dict(user or {})]
        for rel in reversed(list(quality)):
            self.layers.append(_read_inst(self.resources / "quality" / rel))
        if variant:
            self.layers.append(_read_inst(self.resources / "variants" / variant))
        self._cache: dict[str, object] = {}
        self._busy: set[str] = set()

    def _load(self, folder: str, ident: str, merged: bool = False) -> dict:
        path = self.resources / folder / f"{ident}.def.json"
        if not path.is_file():
            path = self.resources / "definitions" / f"{ident}.def.json"
        doc = json.loads(path.read_text())
        if merged and doc.get("inherits"):
            parent = self._load(folder, doc["inherits"], merged=True)
            doc["metadata"] = {**parent.get("metadata", {}), **doc.get("metadata", {})}
        return doc

    def _chain(self, folder: str, ident: str) -> list[dict]:
        doc = self._load(folder, ident)
        return (self._chain(folder, doc["inherits"]) if doc.get("inherits") else []) + [doc]

    def keys(self) -> list[str]:
        """Every setting the definitions know (categories excluded), in definition order."""
        return list(self.props)

    def value(self, key: str):
        """The evaluated value of `key` (float/int/bool/str/list), as Cura would send it."""
        if key in self._cache:
            return self._cache[key]
        if key in self._busy:
            raise RecursionError(f"setting {key!r} refers to itself")
        self._busy.add(key)
        try:
            result = self._evaluate(key)
        finally:
            self._busy.discard(key)
        self._cache[key] = result
        return result

    def _evaluate(self, key: str):
        props = self.props.get(key, {})
        for layer in self.layers:
            if key in layer:
                raw = layer[key]
                if isinstance(raw, str) and raw.startswith("="):
                    return self._formula(raw[1:])
                return self._typed(raw, props)
        if "value" in props:
            raw = props["value"]
            return self._formula(raw) if isinstance(raw, str) else raw
        return props.get("default_value")

    def _typed(self, raw, props: dict):
        if not isinstance(raw, str):
            return raw
        kind = props.get("type")
        if kind == "float":
            return float(raw)
        if kind == "int":
            return int(float(raw))
        if kind == "bool":
            return raw.strip().lower() in ("true", "1", "yes", "on")
        if kind in ("[int]", "polygon", "polygons", "vec3"):
            return ast.literal_eval(raw) if raw.strip() else []
        return raw

    def _formula(self, expr: str):
        # the result is not coerced to the setting's type: Uranium sends it as computed (200, not 200.0)
        return eval(compile(expr.strip(), "<cura setting>", "eval"), {"__builtins__": {}}, _Names(self))  # noqa: S307


class _Names(dict):
    """The names a formula sees: Cura's helper functions, then other settings' values."""

    def __init__(self, stack: CuraStack):
        super().__init__()
        self.stack = stack
        self.update(_BUILTINS)
        self.update(math=math, extruderValue=lambda _nr, key: stack.value(key),
                    extruderValues=lambda key: [stack.value(key)], resolveOrValue=stack.value,
                    defaultExtruderPosition=lambda: "0", anyExtruderWithMaterial=lambda _key: "0",
                    anyExtruderNrWithOrDefault=lambda _key: "0", valueFromContainer=lambda _i: None,
                    extruderValueFromContainer=lambda _nr, key, _i: stack.value(key))

    def __missing__(self, key: str):
        if key in self.stack.props:
            return self.stack.value(key)
        raise NameError(f"unknown Cura setting {key!r}")


def _as_text(value) -> str:
    return str(value)


def expand_gcode_tokens(gcode: str, stack: CuraStack) -> str:
    """Cura's start/end G-code substitution: ``{setting}`` and ``{setting, extruder_nr}`` -> value."""
    out, i = [], 0
    while i < len(gcode):
        j = gcode.find("{", i)
        k = gcode.find("}", j + 1) if j >= 0 else -1
        if j < 0 or k < 0:
            out.append(gcode[i:])
            break
        name = gcode[j + 1:k].split(",")[0].strip()
        out.append(gcode[i:j])
        out.append(_as_text(stack.value(name)) if name in stack.props else gcode[j:k + 1])
        i = k + 1
    return "".join(out)


def setting_values(stack: CuraStack) -> dict[str, str]:
    """Every setting as the text CuraEngine's ``-s key=text`` gets, start/end G-code expanded, by key."""
    out = {}
    for key in sorted(stack.keys()):
        value = stack.value(key)
        if key in ("machine_start_gcode", "machine_end_gcode"):
            value = expand_gcode_tokens(str(value), stack)
        out[key] = _as_text(value)
    return out
