"""What a G-code file says about how it was sliced, as one typed object (from `parse.read_settings`).

Only what the file states is set; everything else is None. ``sources`` names the header line
each value came from (``{"layer_height_mm": "; layer_height = 0.2"}``), ``raw`` keeps every
key/value found, as strings. May import: the standard library and pydantic only.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["GcodeSettings"]


class GcodeSettings(BaseModel):
    """The slicer settings of one G-code file (mm, degC); see the module docstring.

    ``settings["layer_height_mm"]`` and ``settings.get(...)`` read like the dict of earlier
    versions; the attributes are the way to read them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    slicer: str | None = None  # "prusaslicer", "superslicer", "cura"
    layer_height_mm: float | None = None
    first_layer_height_mm: float | None = None
    nozzle_diameter_mm: float | None = None
    filament_diameter_mm: float | None = None  # the first extruder's (PrusaSlicer, Slic3r: `; filament_diameter`)
    extrusion_width_mm: float | None = None  # the perimeter width when known
    external_perimeter_width_mm: float | None = None
    printer_model: str | None = None  # PrusaSlicer's printer_model ("MK4IS")
    flavor: str | None = None  # Cura's FLAVOR or PrusaSlicer's gcode_flavor
    machine_name: str | None = None
    bed_temperature_c: float | None = None
    first_layer_bed_temperature_c: float | None = None
    temperature_c: float | None = None
    first_layer_temperature_c: float | None = None
    bed_shape: list[list[float]] | None = None  # [[x, y], ...] mm
    max_print_height_mm: float | None = None
    support_material: bool | None = None
    raw: dict[str, str] = Field(default_factory=dict)
    sources: dict[str, str] = Field(default_factory=dict)

    @property
    def ultigcode(self) -> bool:
        """Cura's UltiGCode flavour: E is volumetric (mm^3) and the printer ends the print itself."""
        return (self.flavor or "").strip().lower() == "ultigcode"

    def get(self, key: str, default: Any = None) -> Any:
        value = self[key] if key in type(self).model_fields or key == "settings_source" else None
        return default if value is None else value

    def __getitem__(self, key: str) -> Any:
        if key == "settings_source":  # the dict's name for `sources`
            return self.sources
        if key not in type(self).model_fields:
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key: str) -> bool:
        return self.get(key) is not None
