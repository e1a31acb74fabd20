"""A vendor preset of PrusaSlicer's bundle as one ``--load`` ini (the CLI cannot pick a preset).

The bundle (``.../PrusaSlicer/profiles/PrusaResearch.ini``) holds ``[print:NAME]``,
``[filament:NAME]`` and ``[printer:NAME]`` sections; each may say ``inherits = A; B``
(same kind; later parents win, the section's own keys win over all) and abstract parents
are named ``*like this*``. A printer's ``default_print_profile`` and
``default_filament_profile`` name what PrusaSlicer's wizard selects with it. The flattened
ini is generated at test time from the installed bundle: no vendor file is copied here.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["read_bundle", "flatten", "preset_ini"]

_NOT_OPTIONS = {"inherits", "renamed_from", "alias"}  # bundle bookkeeping, not config options


def read_bundle(path: Path) -> dict[str, dict[str, str]]:
    """Sections of a PrusaSlicer bundle ini: ``{"print:NAME": {key: raw value}}`` (values unparsed)."""
    sections: dict[str, dict[str, str]] = {}
    current: dict[str, str] | None = None
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if stripped.startswith("[") and stripped.endswith("]"):
            current = sections.setdefault(stripped[1:-1], {})
        elif current is not None and "=" in line:
            key, _, value = line.partition("=")
            current[key.strip()] = value.strip()
    return sections


def flatten(sections: dict[str, dict[str, str]], kind: str, name: str) -> dict[str, str]:
    """The preset `kind`:`name` with its ``inherits`` chain resolved (bookkeeping keys dropped)."""
    own = sections[f"{kind}:{name}"]
    merged: dict[str, str] = {}
    for parent in filter(None, (p.strip() for p in own.get("inherits", "").split(";"))):
        merged.update(flatten(sections, kind, parent))
    merged.update(own)
    return {k: v for k, v in merged.items() if k not in _NOT_OPTIONS}


def preset_ini(bundle: Path, printer: str, out: Path, *, print_preset: str | None = None,
               filament: str | None = None) -> dict[str, str]:
    """Write the printer preset, its default print and filament presets, flattened, to `out`.

    Returns
    -------
    dict
        ``{"printer": ..., "print": ..., "filament": ...}``: the preset names used.
    """
    sections = read_bundle(bundle)
    printer_cfg = flatten(sections, "printer", printer)
    names = {"printer": printer, "print": print_preset or printer_cfg["default_print_profile"],
             "filament": filament or printer_cfg["default_filament_profile"].split(";")[0].strip().strip('"')}
    config: dict[str, str] = {}
    for kind in ("print", "filament", "printer"):
        config.update(printer_cfg if kind == "printer" else flatten(sections, kind, names[kind]))
        config[f"{kind}_settings_id"] = names[kind]
    out.write_text("".join(f"{k} = {v}\n" for k, v in config.items()), encoding="utf-8")
    return names
