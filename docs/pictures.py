"""Make the README's pictures: the PNG reports gatekeeper writes for two of the demo's parts.

    python docs/pictures.py        # writes docs/report-held.png and docs/report-released.png

Each is exactly what `gatekeeper analyze MODEL --png OUT.png` writes (and the daemon puts in
queue/reports/): the leaky box of `gatekeeper demo`, held, and its bracket, released.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from gatekeeper.cli import main
from gatekeeper.samples import good_bracket, leaky_box

DOCS = Path(__file__).resolve().parent


def picture(mesh, name: str, out: Path) -> int:
    """Write `mesh` as NAME.stl in a temporary folder and its PNG report to `out`; the CLI's exit code."""
    with tempfile.TemporaryDirectory() as tmp:
        stl = Path(tmp) / f"{name}.stl"
        mesh.export(stl)
        return main(["analyze", str(stl), "--png", str(out), "--quiet"])


if __name__ == "__main__":
    held = picture(leaky_box(), "leaky-box", DOCS / "report-held.png")
    released = picture(good_bracket(), "bracket", DOCS / "report-released.png")
    # the verdicts are part of the picture: a changed one is a change to look at, not to commit
    sys.exit(0 if (held, released) == (1, 0) else 1)
