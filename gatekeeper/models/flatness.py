"""Does a model hold anything to print? Points all in one plane, or a closed mesh around no volume.

Checked before any grid exists: a lone triangle, a sheet, or a box squashed flat would
otherwise be rasterised into one layer of cells and judged "sealed" — with no inside at all.
"""

from __future__ import annotations

import numpy as np

from gatekeeper.columns import column_max, column_min

__all__ = ["FLAT_REASON", "flat_problem"]

FLAT_REASON = "the model is flat: nothing to print"
# Relative to the model's size: 1e-9 is far below anything a printer resolves and far above
# float64 rounding (2e-16) of the sums below.
_RELATIVE_TOLERANCE = 1e-9


def flat_problem(vertices: np.ndarray, faces: np.ndarray | None) -> str | None:
    """Why the model has nothing to print, as one sentence, or None when it has a volume.

    Parameters
    ----------
    vertices : ndarray, shape (v, 3) float64
        mm.
    faces : ndarray, shape (f, 3) int, or None
        Triangles; None for a point cloud (only the plane test applies).

    Returns
    -------
    str or None
        FLAT_REASON plus what was found: every point in one plane, or a closed, consistently
        oriented mesh whose bodies' signed volumes are 0 within rounding (two sheets back to
        back, a box pressed flat). An open or inconsistently wound mesh is left to the analysis:
        its signed volume means nothing.

    Notes
    -----
    O(v) for the plane test (a 3x3 scatter matrix); O(f) for the volume; the O(f log f) edge
    and body checks run only when the volume is already 0.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    centred = vertices - (column_min(vertices) + column_max(vertices)) / 2  # (v, 3): less rounding
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred), 0))  # (3,) ascending
    if spread[0] <= _RELATIVE_TOLERANCE * spread[2]:
        return f"{FLAT_REASON} (every point lies in one plane)"
    if faces is None or len(faces) == 0:
        return None
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    det = _signed_volumes(centred, faces)  # (f,) mm^3
    scale = float(np.abs(det).sum())
    if abs(float(det.sum())) > _RELATIVE_TOLERANCE * scale or not _closed_and_oriented(faces):
        return None
    bodies = _bodies(faces, len(vertices))
    volumes = np.bincount(bodies, weights=det)  # (bodies,) one inverted body must not cancel another
    if float(np.abs(volumes).sum()) > _RELATIVE_TOLERANCE * scale:
        return None
    return f"{FLAT_REASON} (the mesh is closed but encloses a volume of 0 mm^3)"


_CHUNK_FACES = 1 << 15  # faces per step of _signed_volumes: its temporaries stay in cache


def _signed_volumes(centred: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) signed volume of each face's tetrahedron with the origin, a . (b x c) / 6, mm^3.

    One gather per coordinate column (f, 3) and the products column by column: 5x faster
    than gathering (f, 3) corner rows for np.cross and np.einsum, and the same numbers (the
    dot product summed x, z, y, as einsum sums three terms). In chunks of _CHUNK_FACES: the
    dragon's temporaries at once were ~100 MB of fresh pages (45 -> 18 ms in chunks).
    """
    columns = [np.ascontiguousarray(centred[:, k]) for k in range(3)]
    det = np.empty(len(faces))
    for start in range(0, len(faces), _CHUNK_FACES):
        stop = start + _CHUNK_FACES
        x, y, z = (np.take(c, faces[start:stop]) for c in columns)  # (chunk, 3) each
        cross_x = y[:, 1] * z[:, 2] - z[:, 1] * y[:, 2]
        cross_y = z[:, 1] * x[:, 2] - x[:, 1] * z[:, 2]
        cross_z = x[:, 1] * y[:, 2] - y[:, 1] * x[:, 2]
        det[start:stop] = ((x[:, 0] * cross_x + z[:, 0] * cross_z) + y[:, 0] * cross_y) / 6
    return det


def _closed_and_oriented(faces: np.ndarray) -> bool:
    """Each edge as often in one direction as in the other: closed with one winding, so the
    signed volume does not depend on the origin (two sheets back to back count as closed)."""
    n = int(faces.max()) + 1
    tails = faces.ravel()
    heads = faces[:, [1, 2, 0]].ravel()
    return bool(np.array_equal(np.sort(tails * n + heads), np.sort(heads * n + tails)))


def _bodies(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(f,) body number of each face: faces sharing a vertex belong to one body."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = faces[:, [0, 1, 2]].ravel()
    cols = faces[:, [1, 2, 0]].ravel()
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    return labels[faces[:, 0]]
