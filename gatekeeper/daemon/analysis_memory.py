"""How much memory a job's analysis may take, told before it starts, and how much the machine has.

`estimate_mb(request)` reads only what is cheap in the daemon's main process: the files' sizes
(a gzip file's own length field), the triangles of a binary STL and its bounding box (a strided
read of its vertices), and the resolution the daemon knows (config > printer > profile). The
analysis streams layer by layer, so its peak is the worker's imports, plus the mesh's own
arrays, plus one layer's grid. `Estimate` tells an upper bound of it from the file sizes alone
first and reads the files only when the bound does not settle whether a job fits. The terms and
how they were measured: docs/daemon.md.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from gatekeeper.models.units import UNITS_MM

__all__ = ["estimate_mb", "Estimate", "mem_available_mb", "proc_kb_field", "JobSize", "job_size", "peak_mb"]

# Fitted above the peak RSS of a fresh worker judging each corpus file and 15 real slicer
# G-code files with its reports, at 0.2/0.4 and 0.05/0.05 mm (docs/daemon.md, "How much memory").
BASE_MB = 95.0  # a worker process with the analysis imported, before its first job (measured 90-91)
BATCH_MB = 220.0  # per process of an analysis: the sampling batches and reports of a job (measured up to 221)
MB_PER_MILLION_FACES = 450.0  # the mesh as loaded, with its sorted copies (measured 430 at 100k faces)
MB_PER_MILLION_CELLS = 100.0  # per process: one layer's grids and the layer below (measured 60-70 since b78a3a2)
MB_PER_GCODE_MB = 6.0  # the parsed moves of a G-code file, per MB of file (measured 6.2 at 18 MB)
# Bytes of file per triangle, the corpus's smallest of each format rounded down (so triangles are over-counted)
BYTES_PER_FACE = {".stl": 160.0, ".obj": 35.0, ".off": 24.0, ".ply": 24.0, ".3mf": 8.0}
_BINARY_STL_BYTES_PER_FACE = 50.0  # a binary STL's record: the fewest bytes a triangle of an .stl takes
DEFAULT_FOOTPRINT_MM = (250.0, 210.0)  # no build volume known: a common bed
_FLOOR_AXES = {"z": (0, 1), "y": (0, 2), "x": (1, 2)}  # up axis -> the file's axes that lie on the bed
_CHUNK_FACES = 1 << 20  # a binary STL's corners are read this many triangles at a time
_WINDOWS, _WINDOW_BYTES = 64, 1 << 14  # a text mesh's vertex lines are read in 64 windows of 16 kB spread over it
_VERTEX_PREFIX = {".stl": b"vertex", ".obj": b"v"}  # the text formats whose vertex lines say what they are


class JobSize:
    """What the estimate is made of: triangles, xy cells of one layer, G-code MB."""

    def __init__(self, faces: float = 0.0, cells: float = 0.0, gcode_mb: float = 0.0):
        self.faces, self.cells, self.gcode_mb = faces, cells, gcode_mb


def peak_mb(size: JobSize, processes: int = 1) -> float:
    """The estimated peak resident memory (MB) of a worker analysing a job of `size` with
    `processes` processes (each forked part has its own batches and layer grid)."""
    per_process = BATCH_MB + MB_PER_MILLION_CELLS * size.cells / 1e6
    return BASE_MB + processes * per_process + MB_PER_MILLION_FACES * size.faces / 1e6 + MB_PER_GCODE_MB * size.gcode_mb


def estimate_mb(request, processes: int = 1, *, read: bool = True) -> float:
    """`peak_mb(job_size(request, read=read), processes)`; a file that cannot be read costs
    BASE_MB (it is held at once)."""
    try:
        return peak_mb(job_size(request, read=read), processes)
    except (OSError, ValueError):
        return BASE_MB


class Estimate:
    """A job's estimated peak (MB) with `processes` processes: `bound` from the file sizes alone
    (never below `read()`), `read()` from the files' contents, read once, when asked."""

    def __init__(self, request, processes: int = 1):
        self._request, self._processes = request, processes
        self.bound = estimate_mb(request, processes, read=False)
        self._read: float | None = None

    def read(self) -> float:
        if self._read is None:
            self._read = estimate_mb(self._request, self._processes)
        return self._read


def job_size(request, *, read: bool = True) -> JobSize:
    """The JobSize of a JudgeRequest (worker.py) from its files and the resolution the daemon knows.

    read=False: from the file sizes alone, at least the read size (each triangle counted as
    small as a binary STL's where the format may be one, the bed as the footprint).
    """
    xy_mm, footprint = _resolution(request)
    size = JobSize()
    if request.gcode_path:
        size.gcode_mb = _inflated_bytes(Path(request.gcode_path)) / 1e6
        size.cells = (footprint[0] / xy_mm) * (footprint[1] / xy_mm)
    if request.model_path:
        faces, box = _mesh_facts(Path(request.model_path), request.up, read=read)
        size.faces = faces
        scale = UNITS_MM.get(request.units, 1.0)
        x, y = (box[0] * scale, box[1] * scale) if box is not None else footprint
        size.cells = max(size.cells, (min(x, footprint[0]) / xy_mm + 2) * (min(y, footprint[1]) / xy_mm + 2))
    return size


def _resolution(request) -> tuple[float, tuple[float, float]]:
    """(xy mm, (x, y) mm of the bed) from the job's profile, the config and the printer, as the worker merges them."""
    from gatekeeper.profile import resolve_resolution
    from gatekeeper.profile_selection import choose_profile

    try:
        profile = choose_profile(request.profile, request.printer_info).profile
        res = resolve_resolution(profile=profile, cli=request.cli_resolution, printer=request.printer_hints)
    except Exception:  # noqa: BLE001 - the worker reports a bad profile; the estimate only needs a number
        from gatekeeper.profile import resolve_resolution as again

        res = again(cli=request.cli_resolution, printer=request.printer_hints)
    bed = res.build_volume_mm or DEFAULT_FOOTPRINT_MM
    return res.xy_mm, (float(bed[0]), float(bed[1]))


def _inflated_bytes(path: Path) -> int:
    """The file's size, or for gzip its trailer's length of the data (mod 4 GiB, as gzip writes it)."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        if f.read(2) != b"\x1f\x8b" or size < 18:
            return size
        f.seek(-4, os.SEEK_END)
        return max(size, struct.unpack("<I", f.read(4))[0])


def _mesh_facts(path: Path, up: str, *, read: bool = True) -> tuple[float, tuple[float, float] | None]:
    """(triangles, extent on the bed in file units, or None) of a model file, reading little of
    it (read=False: its size alone, the triangles over-counted, no extent)."""
    name = path.name.lower()
    suffix = Path(name.removesuffix(".gz")).suffix
    size = _inflated_bytes(path)
    if not read:
        return size / (_BINARY_STL_BYTES_PER_FACE if suffix == ".stl" else BYTES_PER_FACE.get(suffix, 50.0)), None
    if size == 0:  # held at once as empty
        return 0.0, (0.0, 0.0)
    if name.endswith(".gz"):
        return size / BYTES_PER_FACE.get(suffix, 50.0), None
    binary = _binary_stl(path, size) if suffix == ".stl" else None
    if binary is not None:
        faces, extent = binary
    else:
        faces = size / BYTES_PER_FACE.get(suffix, 50.0)
        extent = _text_extent(path, size, _VERTEX_PREFIX[suffix]) if suffix in _VERTEX_PREFIX else None
    if extent is None:
        return faces, None
    a, b = _FLOOR_AXES.get(up, (0, 1))
    return faces, (extent[a], extent[b])


def _text_extent(path: Path, size: int, prefix: bytes) -> list[float] | None:
    """x, y, z extent of the `prefix x y z` lines in windows spread over a text mesh (all of a
    file under 1 MB; a sample of a bigger one, which may miss an extreme vertex), or None."""
    import re

    import numpy as np

    line = re.compile(rb"^[ \t]*" + prefix + rb"[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.M)
    step = max(_WINDOW_BYTES, size // _WINDOWS)
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    with open(path, "rb") as f:
        for start in range(0, size, step):
            f.seek(start)
            window = f.read(_WINDOW_BYTES)
            first = 0 if start == 0 else window.find(b"\n") + 1  # whole lines only: a cut number is another number
            found = line.findall(window, first, window.rfind(b"\n") + 1 if len(window) == _WINDOW_BYTES else len(window))
            try:
                xyz = np.array(found, dtype=np.bytes_).astype(np.float64).reshape(-1, 3)
            except ValueError:  # a word that is no number: this window tells nothing
                continue
            if len(xyz):
                low, high = np.fmin(low, np.nanmin(xyz, axis=0)), np.fmax(high, np.nanmax(xyz, axis=0))
    if not low[0] <= high[0]:
        return None
    return [float(h - lo) for lo, h in zip(low, high)]


def _binary_stl(path: Path, size: int) -> tuple[float, list[float]] | None:
    """A binary STL's triangle count and x, y, z extent (its corners read in chunks), or None when it is not one."""
    import numpy as np

    with open(path, "rb") as f:
        head = f.read(84)
    if len(head) < 84 or 84 + 50 * struct.unpack("<I", head[80:84])[0] != size:
        return None
    faces = (size - 84) // 50
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    mesh = np.memmap(path, dtype=record, mode="r", offset=84, shape=(faces,)) if faces else np.zeros(0, record)
    for start in range(0, faces, _CHUNK_FACES):
        corners = mesh["corners"][start:start + _CHUNK_FACES].reshape(-1, 3)
        low, high = np.fmin(low, np.nanmin(corners, axis=0)), np.fmax(high, np.nanmax(corners, axis=0))
    del mesh
    extent = [float(h - lo) if h >= lo else 0.0 for lo, h in zip(low, high)]
    return float(faces), extent


def mem_available_mb(meminfo: str = "/proc/meminfo") -> float | None:
    """The kernel's MemAvailable (MB): memory a new process can take without swapping; None where unknown."""
    return proc_kb_field(meminfo, "MemAvailable")


def proc_kb_field(path: str, key: str) -> float | None:
    """The `key:` line of a /proc file that counts in kB (meminfo, a process's status), in MB; None where unknown."""
    try:
        with open(path, encoding="ascii") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError):
        pass
    return None
