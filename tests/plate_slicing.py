"""Real two-object plates for the per-object tests (docs/plates.md): sliced, cached, and one object cut open.

A bracket (the code-made sample, genus 1) and a closed 20 x 20 x 10 mm box on one plate:
PrusaSlicer's CLI merges the two files (``--merge``) with ``--gcode-label-objects``; CuraEngine
loads both meshes (``-l`` twice) placed apart. The leaky plate is the same G-code with every
perimeter of the box's +x wall removed over three layers (tests/slicers/defects.py), so the
leak is in the box and nowhere else. Sliced files are cached beside the matrix's
(``$GATEKEEPER_SLICER_CACHE``), keyed by the slicer's version and the command.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "slicers"))

import defects  # noqa: E402
import slicing  # noqa: E402

PRUSA_ARGS = ["--layer-height", "0.2", "--nozzle-diameter", "0.4", "--gcode-label-objects"]
CUT_LAYERS = range(20, 23)  # the box's wall is opened on these marker layers (z 4.1-4.5 mm)


def _meshes(work: Path, apart_mm: float | None) -> list[Path]:
    """bracket.stl and box.stl in `work`; with `apart_mm`, placed that far apart in x around 0."""
    import trimesh

    from gatekeeper.samples import good_bracket

    paths = []
    for k, (name, mesh) in enumerate((("bracket.stl", good_bracket()),
                                      ("box.stl", trimesh.creation.box(extents=(20.0, 20.0, 10.0))))):
        if apart_mm is not None:
            lo, hi = mesh.bounds
            dx = (k - 0.5) * apart_mm
            mesh.apply_translation([dx - (lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        path = work / name
        mesh.export(path)
        paths.append(path)
    return paths


def _cached(slicer: str, spec: list, make) -> Path:
    key = hashlib.sha256(json.dumps([slicer, slicing.slicer_version(slicer), spec]).encode()).hexdigest()[:12]
    out = slicing.CACHE / "plates" / f"{slicer}-bracket-box-{key}.gcode"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="plate-", dir=out.parent) as work:
            tmp = make(Path(work))
            os.replace(tmp, out)
    return out


def prusa_plate() -> Path:
    """The bracket and the box on one PrusaSlicer plate (defaults, labelled objects)."""
    def make(work: Path) -> Path:
        out = work / "plate.gcode"
        cmd = [slicing.slicer_path("prusa-slicer"), "--export-gcode", "--merge", *PRUSA_ARGS,
               *map(str, _meshes(work, None)), "--output", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=slicing.SLICE_TIMEOUT_S)
        if done.returncode != 0 or not out.is_file():
            raise RuntimeError(f"prusa-slicer failed: {(done.stdout + done.stderr)[-800:]}")
        return out
    return _cached("prusa-slicer", PRUSA_ARGS, make)


def prusa_mk3s_plate() -> Path:
    """The same plate with the PrusaResearch MK3S preset as PrusaSlicer's wizard selects it (no option
    of ours: the vendor's print presets label objects)."""
    from prusa_presets import preset_ini

    bundle = slicing.prusa_profiles() / "PrusaResearch.ini"
    printer = "Original Prusa i3 MK3S & MK3S+"

    def make(work: Path) -> Path:
        out, ini = work / "plate.gcode", work / "preset.ini"
        preset_ini(bundle, printer, ini)
        cmd = [slicing.slicer_path("prusa-slicer"), "--export-gcode", "--merge", "--load", str(ini),
               *map(str, _meshes(work, None)), "--output", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=slicing.SLICE_TIMEOUT_S)
        if done.returncode != 0 or not out.is_file():
            raise RuntimeError(f"prusa-slicer failed: {(done.stdout + done.stderr)[-800:]}")
        return out
    return _cached("prusa-slicer", [printer, hashlib.sha256(bundle.read_bytes()).hexdigest()], make)


def cura_plate() -> Path:
    """The bracket and the box on one CuraEngine plate (the Ender-3 configuration), 50 mm apart."""
    config = slicing.load_matrix().configs["cura-ender3"]

    def make(work: Path) -> Path:
        out = work / "plate.gcode"
        bracket, box = _meshes(work, 50.0)
        cmd, env = slicing._command(config, bracket, out, work)
        at = cmd.index("-l")
        cmd[at + 2:at + 2] = ["-l", str(box)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=slicing.SLICE_TIMEOUT_S,
                              env={**os.environ, **env})
        if done.returncode != 0 or not out.is_file():
            raise RuntimeError(f"CuraEngine failed: {(done.stdout + done.stderr)[-800:]}")
        slicing._cura_header(out, done.stderr)
        return out
    return _cached("cura-engine", [config.name, slicing.cura_settings_file(config).read_text()], make)


def object_extent(text: str, labels, index: int) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the extruding moves inside object `index`'s blocks."""
    own = set()
    for start, end, i in labels.blocks:
        if i == index:
            own.update(range(start, end))
    xs, ys = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        if number in own and line.startswith("G1") and " E" in line:
            m = re.search(r"X(-?[\d.]+) Y(-?[\d.]+)", line)
            if m:
                xs.append(float(m.group(1)))
                ys.append(float(m.group(2)))
    return min(xs), min(ys), max(xs), max(ys)


def leaky(path: Path, out: Path, name: str = "box.stl") -> tuple[Path, tuple[float, float, float, float]]:
    """`path` with the +x wall of object `name` cut open on CUT_LAYERS; (the file, that object's extent)."""
    from gatekeeper.gcode.objects import find_objects, read_labels

    labels = read_labels(path)
    text = path.read_text()
    x0, y0, x1, y1 = object_extent(text, labels, find_objects(labels, [name])[0].index)
    yc = (y0 + y1) / 2
    out.write_text(defects.remove_walls(text, CUT_LAYERS, (x1 - 3.0, yc - 1.5, x1 + 1.0, yc + 1.5)))
    return out, (x0, y0, x1, y1)


def missing(slicer: str, bundle: str | None = None) -> str | None:
    """Why `slicer` (with PrusaSlicer's vendor `bundle`) cannot slice here, or None."""
    spec = {"machine": "creality_ender3"} if slicer == "cura-engine" else {"bundle": bundle} if bundle else {}
    return slicing.missing(slicing.Config("plates", slicer, spec))
