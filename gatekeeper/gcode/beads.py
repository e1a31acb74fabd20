"""Bead widths: each extrusion's real width, from `;WIDTH:` or from the volume it extrudes.

A bead of width w and height h laid over a length L holds w * h * L of plastic (the slicers'
rectangle model; PrusaSlicer's rounded ends add h^2 (1 - pi/4) / h, about 0.04 mm at 0.2 mm,
which this leaves out: a bead is never read wider than it is). The volume is E times the
filament's cross-section, or E itself when E is volumetric (M200 D>0, PrusaSlicer's
`use_volumetric_e`, Cura's UltiGCode flavour, where E is mm^3). See docs/gcode.md.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field

import numpy as np

from gatekeeper.gcode.layers import PrintedLayers
from gatekeeper.gcode.settings import GcodeSettings

__all__ = ["BeadWidths", "DEFAULT_FILAMENT_MM", "WIDTH_RANGE"]

DEFAULT_FILAMENT_MM = 1.75  # the common filament, when the file does not say
# widths outside (0.25, 3) x the analysis cell are read as these bounds: a coasting stub or a
# prime blob (a long E on a short move) is not a bead of that width
WIDTH_RANGE = (0.25, 3.0)
_CHUNK_ROWS = 1 << 20


@dataclass
class BeadWidths:
    """How a job's E turns into bead widths.

    Attributes
    ----------
    mm3_per_e : float
        Plastic volume per unit of E, mm^3 (1 when E is volumetric).
    cell_mm : float
        The analysis cell (bounds the widths, see WIDTH_RANGE).
    notes : list of str
        What was assumed, for the report (volumetric E, an assumed filament diameter).
    """

    mm3_per_e: float
    cell_mm: float
    notes: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, parser, settings: GcodeSettings, cell_mm: float,
           filament: tuple[float, str] | None = None) -> "BeadWidths":
        """Read volumetric E from the parsed file; the filament diameter is `filament`.

        `filament` is (mm, origin) as gatekeeper.profile.resolve_resolution resolved it (the
        file's header or footer, else the printer profile); None when nothing was resolved:
        then the file's own value, else DEFAULT_FILAMENT_MM with a note.
        """
        m200 = [c.param("D") for c in parser.commands if c.code == "M200"]
        if any(d and d > 0 for d in m200) or settings.raw.get("use_volumetric_e", "").strip() == "1" \
                or settings.ultigcode:
            return cls(1.0, cell_mm, ["E is volumetric (mm^3)"])
        if filament is None and settings.filament_diameter_mm:
            filament = (settings.filament_diameter_mm, "gcode")
        if filament is None:
            d, notes = DEFAULT_FILAMENT_MM, [f"filament diameter stated neither in the file nor in the printer "
                                             f"profile: {DEFAULT_FILAMENT_MM} mm assumed for bead widths"]
        else:
            d, origin = filament
            notes = [] if origin.startswith("gcode") else [f"filament diameter {d:g} mm from {origin}"]
        return cls(math.pi * d * d / 4, cell_mm, notes)

    def widths(self, rows: np.ndarray, layer: np.ndarray, layers: PrintedLayers) -> np.ndarray:
        """(m,) float32 width of each row: its `;WIDTH:` (column 5), else volume / (length x height)."""
        w = np.asarray(rows[:, 5], np.float64)
        missing = ~np.isfinite(w)
        if missing.any():
            lay = np.asarray(layer)[missing]
            h = np.maximum(layers.top_mm[lay] - layers.base_mm[lay], 1e-3)
            w = w.copy()
            w[missing] = np.asarray(rows[missing, 7], np.float64) * self.mm3_per_e / h
        lo, hi = WIDTH_RANGE
        return np.clip(w, lo * self.cell_mm, hi * self.cell_mm).astype(np.float32)

    def resolve(self, rows: np.ndarray, layer: np.ndarray, layers: PrintedLayers) -> np.ndarray:
        """`rows` with column 5 holding every row's width (a new spooled copy if any was missing)."""
        if not len(rows) or np.isfinite(np.asarray(rows[:, 5])).all():
            return rows
        fh = tempfile.TemporaryFile(prefix="gatekeeper-beads-")
        for i in range(0, len(rows), _CHUNK_ROWS):
            part = np.array(rows[i : i + _CHUNK_ROWS], dtype=np.float32)
            part[:, 5] = self.widths(part, layer[i : i + _CHUNK_ROWS], layers)
            part.tofile(fh)
        fh.flush()
        return np.memmap(fh, dtype=np.float32, mode="r", shape=rows.shape)
