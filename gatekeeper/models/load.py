"""Model files -> LoadedModel: read (bounded), parse, check, weld, convert to mm, orient z up.

Formats: STL (binary, ASCII), PLY (ASCII, binary LE/BE; with faces or a point cloud), OBJ,
OFF, 3MF, and point files (.xyz, .pts, .csv); any of them gzip-compressed (.ply.gz). Every
failure is a one-line ModelError naming the file; nothing a file says is trusted before it
is checked against the bytes that are really there, and no read is larger than the memory
limit.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np
from isal import isal_zlib  # zlib's inflate API, ~2x its speed (ISA-L): docs/performance.md, "Loading ASCII"

from gatekeeper.columns import column_max, column_min
from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh
from gatekeeper.models.model import LoadedModel
from gatekeeper.models.units import UNITS_MM

__all__ = ["load_model", "weld_vertices", "MAX_MODEL_BYTES", "UNITS_MM", "FORMAT_SUFFIXES"]

# The largest model, decompressed, that is read at all. Parsing needs a few times the file's
# size (text -> float64 arrays -> welded copies), so 512 MiB keeps a job well under a few GiB.
MAX_MODEL_BYTES = int(float(os.environ.get("GATEKEEPER_MAX_MODEL_MB", "512")) * 2**20)

# Inflating stops at this many times the compressed size. Honest model files compress far
# less: the corpus' most compressible file, an ASCII STL, gzips 18.8 times (docs/security.md);
# zeros, a bomb's usual payload, gzip about 1000 times.
GZIP_HONEST_RATIO = 100
_INFLATE_CHUNK = 16 << 20  # bytes inflated per step, so a bomb is stopped within 16 MiB of the bound

FORMAT_SUFFIXES = {
    ".stl": "stl", ".ply": "ply", ".obj": "obj", ".off": "off", ".3mf": "3mf",
    ".xyz": "points", ".pts": "points", ".csv": "points", ".txt": "points", ".asc": "points",
}
_UP = ("x", "y", "z")


def load_model(
    path: str | os.PathLike,
    *,
    units: str = "mm",
    up: str = "z",
    scale_to_height_mm: float | None = None,
    points_only: bool = False,
    max_bytes: int | None = None,
) -> LoadedModel:
    """Read a model file into welded vertices (+ triangles) in mm, z up.

    Parameters
    ----------
    path : str or path
        The model file; ``.gz`` (or gzip magic) is decompressed first.
    units : {"mm", "cm", "m", "inch"}
        What one unit of the file is. A 3MF file declares its own unit, which wins.
    up : {"x", "y", "z"}
        The file's up axis, rotated onto +z by a proper rotation (face orientation is kept).
        Scans such as the Stanford dragon are y-up.
    scale_to_height_mm : float or None
        Scale uniformly so the z extent (after orientation) is this height.
    points_only : bool
        Keep the vertices alone (faces None), as the paper analysed the raw dragon. A
        gzipped ASCII PLY is then inflated only as far as its vertex rows (the faces that
        follow are neither read nor checked; the dragon's are 60 % of it).
    max_bytes : int or None
        Memory limit: the largest file (decompressed) that is read; default MAX_MODEL_BYTES.

    Returns
    -------
    LoadedModel
        vertices (v, 3) float64 mm, faces (f, 3) int64 or None. Not yet placed on the bed.

    Raises
    ------
    ModelError
        One line naming the file: missing, empty, too big, truncated, a header that lies,
        random bytes, NaN/inf coordinates, no triangles, a zip bomb, ...

    Notes
    -----
    O(file size) for every format; the welding is one sort of the vertices, O(v log v).
    """
    path = Path(path)
    if units not in UNITS_MM:
        raise ModelError(f"unknown units '{units}' (use one of {', '.join(UNITS_MM)})", path)
    if up not in _UP:
        raise ModelError(f"unknown up axis '{up}' (use x, y or z)", path)
    if scale_to_height_mm is not None and not (np.isfinite(scale_to_height_mm) and scale_to_height_mm > 0):
        raise ModelError(f"scale-to-height must be a positive number of mm, got {scale_to_height_mm}", path)
    limit = MAX_MODEL_BYTES if max_bytes is None else int(max_bytes)
    try:
        raw = _parse(path, limit, points_only)
        return _finish(path, raw, units, up, scale_to_height_mm, points_only)
    except ModelError as exc:
        raise ModelError(exc.problem, path) from None
    except MemoryError:
        raise ModelError("out of memory while reading the model (lower the model size or raise the limit)", path) from None
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, EOFError, UnicodeError, OSError) as exc:
        # A parser missed a case: still one line naming the file, never a traceback.
        detail = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise ModelError(f"cannot read the model: {detail}", path) from None


def _read(path: Path, limit: int, enough: Callable[[bytes], bool] | None = None) -> tuple[bytes, bool]:
    """The file's bytes, gunzipped when compressed, never more than `limit` bytes.

    `enough(chunk)`, when given, is told each inflated chunk in turn and may stop the
    inflating early: True when the chunks so far hold all the caller needs.
    """
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise ModelError("no such file") from None
    except OSError as exc:
        raise ModelError(f"cannot open: {exc.strerror}") from None
    if not path.is_file():
        raise ModelError("not a regular file")
    if size > limit:
        raise ModelError(f"file is {size / 2**20:.1f} MiB, over the {limit / 2**20:.0f} MiB model size limit")
    with open(path, "rb") as fh:
        data = fh.read()
    if not data.startswith(b"\x1f\x8b"):
        if path.suffix.lower() == ".gz":
            raise ModelError("named .gz but not gzip-compressed")
        return data, False
    return _gunzip(data, limit, enough), True


def _gunzip(data: bytes, limit: int, enough: Callable[[bytes], bool] | None = None) -> bytes:
    """Inflate every gzip member of `data`, 16 MiB at a time, stopping at the bound (docs/security.md).

    The bound is the smaller of `limit` and GZIP_HONEST_RATIO times the compressed size (at
    least 1 MiB): honest model files compress far less than a gzip bomb does, so a bomb is
    refused when it has inflated to that, never to the memory limit. With `enough`, inflating
    stops (unchecked to the end) after the first step whose output makes it True.
    """
    compressed = len(data)
    bound = min(limit, max(GZIP_HONEST_RATIO * compressed, 1 << 20))
    out: list[bytes] = []
    total = 0
    while data.startswith(b"\x1f\x8b"):  # gzip may hold several members back to back
        inflater = isal_zlib.decompressobj(16 + isal_zlib.MAX_WBITS)
        pending = data
        while not inflater.eof:
            try:
                chunk = inflater.decompress(pending, min(_INFLATE_CHUNK, bound - total + 1))
            except isal_zlib.error as exc:
                raise ModelError(f"corrupt gzip data: {exc}") from None
            total += len(chunk)
            out.append(chunk)
            if total > bound:
                raise ModelError(_bomb_message(total, compressed, bound, limit))
            pending = inflater.unconsumed_tail
            if enough is not None and chunk and enough(chunk):
                return b"".join(out)
            if not chunk and not pending:
                break  # all input read, nothing more comes out: truncated
        if not inflater.eof:
            raise ModelError("truncated gzip data")
        data = inflater.unused_data
    return b"".join(out)


def _bomb_message(total: int, compressed: int, bound: int, limit: int) -> str:
    if bound < limit:
        return (f"decompresses to more than {GZIP_HONEST_RATIO} times its {compressed / 2**20:.2f} MiB "
                f"(stopped at {total / 2**20:.0f} MiB): a gzip bomb, not a model (honest model files compress "
                f"at most about 20 times)")
    return f"decompresses to more than the {limit / 2**20:.0f} MiB model size limit"


def _suffix_kind(path: Path) -> str | None:
    name = path.name.lower()
    stem = name[:-3] if name.endswith(".gz") else name
    return FORMAT_SUFFIXES.get(Path(stem).suffix)


def _kind(path: Path, data: bytes) -> str:
    kind = _suffix_kind(path)
    if kind is not None:
        return kind
    name = path.name.lower()
    stem = name[:-3] if name.endswith(".gz") else name
    head = data[:256].lstrip()
    if head.startswith(b"ply"):
        return "ply"
    if head.startswith(b"PK\x03\x04"):
        return "3mf"
    if head[:4] in (b"OFF\n", b"OFF\r", b"OFF ") or head.startswith((b"COFF", b"NOFF")):
        return "off"
    if head.lower().startswith(b"solid"):
        return "stl"
    if len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little"):
        return "stl"  # a binary STL's size is fixed by its facet count
    raise ModelError(f"unknown model format '{Path(stem).suffix or name}'")


def _parse(path: Path, limit: int, points_only: bool) -> RawMesh:
    enough = None
    if points_only and _suffix_kind(path) == "ply":
        from gatekeeper.models.formats.ply import VertexRows

        enough = VertexRows()
    data, _compressed = _read(path, limit, enough)
    if not data:
        raise ModelError("empty file")
    kind = _kind(path, data)
    if kind == "stl":
        from gatekeeper.models.formats.stl import parse_stl
        return parse_stl(data)
    if kind == "ply":
        from gatekeeper.models.formats.ply import parse_ply
        return parse_ply(data, points_only=points_only)
    if kind == "obj":
        from gatekeeper.models.formats.obj import parse_obj
        return parse_obj(data, points_only=points_only)
    if kind == "off":
        from gatekeeper.models.formats.off import parse_off
        return parse_off(data, points_only=points_only)
    if kind == "3mf":
        from gatekeeper.models.formats.threemf import parse_3mf
        return parse_3mf(data, limit=limit, points_only=points_only)
    from gatekeeper.models.formats.points import parse_points
    return parse_points(data)


def _finish(path: Path, raw: RawMesh, units: str, up: str, height: float | None, points_only: bool) -> LoadedModel:
    notes = list(raw.notes)
    vertices = np.asarray(raw.vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices) == 0:
        raise ModelError("no vertices")
    finite = np.isfinite(vertices)
    if not finite.all():  # the per-row test only then: all(axis=1) of (v, 3) costs 20x the flat all()
        bad = ~finite.all(axis=1)
        first = int(np.flatnonzero(bad)[0])
        raise ModelError(f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {first})")
    faces = raw.faces
    if points_only:
        if faces is not None and len(faces):
            notes.append(f"points only: {len(faces)} faces ignored")
            if raw.format.startswith("stl"):
                # STL repeats every corner per facet: the point cloud is the distinct corners.
                vertices, _, merged = weld_vertices(vertices, np.zeros((0, 3), dtype=np.int64))
                if merged:
                    notes.append(f"welded {merged} duplicate vertices")
        faces = None
    elif faces is not None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        # Two reductions say whether any index is out of range; the per-row mask (an axis=1
        # reduction, 8x slower) only then.
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            out_of_range = ((faces < 0) | (faces >= len(vertices))).any(axis=1)
            faces = faces[~out_of_range]
            notes.append(f"dropped {int(out_of_range.sum())} triangles with vertex indices out of range")
        if len(faces) == 0:
            raise ModelError("no valid triangles (every face indexes a vertex that does not exist)")
        used = np.zeros(len(vertices), dtype=bool)
        used[faces.ravel()] = True
        if not used.all():
            # A vertex no triangle uses would rasterise as a stray filled cell: a false island.
            renumber = np.cumsum(used) - 1
            vertices, faces = vertices[used], renumber[faces]
            notes.append(f"removed {int((~used).sum())} vertices no triangle uses")
        vertices, faces, merged = weld_vertices(vertices, faces)
        if merged:
            notes.append(f"welded {merged} duplicate vertices")

    unit = raw.units or units
    if raw.units is not None and units != "mm" and units != raw.units:
        notes.append(f"the file declares its unit ({raw.units}); --units {units} ignored")
    scale = UNITS_MM[unit]
    if scale != 1.0:
        vertices = vertices * scale
        notes.append(f"converted from {unit} to mm")
    vertices = _rotate_up(vertices, up)
    if height is not None:
        extent = float(vertices[:, 2].max() - vertices[:, 2].min())
        if extent <= 0:
            raise ModelError("cannot scale to a height: the model is flat in z")
        vertices = vertices * (height / extent)
        notes.append(f"scaled by {height / extent:.6g} to {height:g} mm high")
    return LoadedModel(path=str(path), format=raw.format, vertices=vertices, faces=faces,
                       units=unit, up=up, notes=notes)


def _rotate_up(vertices: np.ndarray, up: str) -> np.ndarray:
    """Rotate the `up` axis onto +z with a proper rotation (det +1, so normals keep pointing out)."""
    if up == "z":
        return vertices
    x, y, z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if up == "y":  # +90 deg about x: y -> z, z -> -y
        return np.stack([x, -z, y], axis=1)
    return np.stack([-z, y, x], axis=1)  # up == "x": -90 deg about y: x -> z, z -> -x


WELD_TOLERANCE = 1e-9  # relative to the bounding-box diagonal
_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def weld_vertices(vertices: np.ndarray, faces: np.ndarray, *, tolerance: float = WELD_TOLERANCE) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices at the same position (within `tolerance` of the model's size); renumber faces.

    Parameters
    ----------
    vertices : ndarray, shape (v, 3) float64
    faces : ndarray, shape (f, 3) int64
    tolerance : float
        Positions are compared on a grid of tolerance * (bounding-box diagonal): 1e-9 merges
        the 1e-17 noise CAD exporters leave around 0 and nothing a printer could resolve.

    Returns
    -------
    vertices : ndarray, shape (u, 3)
        The distinct positions (each the first copy in the file), in file order.
    faces : ndarray, shape (f, 3) int64
    merged : int
        v - u.

    Notes
    -----
    O(v log v): one sort of a 64-bit hash of each quantised position. The vertices whose hash
    another shares (the copies, and any collision) are compared exactly, so a collision never
    merges two points. Like every grid weld, two copies on either side of a grid boundary
    stay apart; at 1e-9 of the model's size that is noise.
    """
    if len(vertices) < 2:
        return vertices, faces, 0
    low, high = column_min(vertices), column_max(vertices)
    quantum = max(float(np.linalg.norm(high - low)) * tolerance, np.finfo(np.float64).tiny)
    bits = np.round((vertices - low) / quantum).astype(np.int64).view(np.uint64)  # (v, 3) grid cell
    with np.errstate(over="ignore"):  # column by column: numpy's axis=1 reductions are slow
        key = bits[:, 0] * _HASH[0] + bits[:, 1] * _HASH[1] + bits[:, 2] * _HASH[2]  # (v,) wrapping hash
    members = _copies_by_hash(key)  # vertices that may have a copy, equal hashes together
    if members is None:  # equal positions have equal hashes: nothing to merge
        return vertices, faces, 0
    starts = np.ones(len(members), dtype=bool)  # True where a new distinct position starts
    starts[1:] = _rows_differ(bits[members])
    if np.any(starts[1:] & (key[members[1:]] == key[members[:-1]])):
        # Different positions share a hash (astronomically rare), so one position's copies
        # may not be neighbours: order them by their exact cells instead.
        members = np.sort(members)
        members = members[np.lexsort(bits[members].T[::-1])]
        starts[1:] = _rows_differ(bits[members])
    earliest = np.minimum.reduceat(members, np.flatnonzero(starts))  # (groups,) each position's first copy
    representative = np.arange(len(vertices))
    representative[members] = earliest[np.cumsum(starts) - 1]  # (v,) the earliest copy of each vertex
    keep = representative == np.arange(len(vertices))  # (v,) the copies that stay, in file order
    merged = int(len(vertices) - np.count_nonzero(keep))
    if not merged:  # only hash collisions
        return vertices, faces, 0
    new_index = np.cumsum(keep) - 1  # (v,) new number of each kept vertex
    return vertices[keep], np.take(new_index[representative], faces), merged


def _copies_by_hash(key: np.ndarray) -> np.ndarray | None:
    """Indices of every vertex whose hash another shares, ordered by hash; None when none is.

    An STL's corners, each repeated per facet, are all copies: one argsort orders them. A PLY's
    or OBJ's vertices rarely repeat (the dragon: 2,100 of 437,645): sorting the keys alone
    finds the shared ones, a bit table of their low bits and a binary search picks out the
    vertices holding one (the dragon: 3,790), and only those are ordered (45 ms -> 20 ms).
    Every 64th key, sorted, tells the two apart; both give the same groups.
    """
    sample = np.sort(key[::64])
    if 100 * np.count_nonzero(sample[1:] == sample[:-1]) > len(sample):
        return np.argsort(key)
    sorted_key = np.sort(key)
    repeated = sorted_key[1:] == sorted_key[:-1]
    if not repeated.any():
        return None
    shared = sorted_key[1:][repeated]
    shared = shared[np.flatnonzero(np.diff(shared, prepend=~shared[:1]))]  # (s,) each shared hash once
    bits = int(min(max(16, np.ceil(np.log2(64 * len(shared)))), 24))
    low = np.uint64((1 << bits) - 1)
    table = np.zeros(1 << bits, dtype=bool)
    table[(shared & low).astype(np.intp)] = True
    maybe = np.flatnonzero(table[(key & low).astype(np.intp)])
    at = np.minimum(np.searchsorted(shared, key[maybe]), len(shared) - 1)
    holding = maybe[shared[at] == key[maybe]]
    return holding[np.argsort(key[holding])]


def _rows_differ(rows: np.ndarray) -> np.ndarray:
    """(n - 1,) bool: row i + 1 differs from row i in any of its 3 columns."""
    return (rows[1:, 0] != rows[:-1, 0]) | (rows[1:, 1] != rows[:-1, 1]) | (rows[1:, 2] != rows[:-1, 2])
