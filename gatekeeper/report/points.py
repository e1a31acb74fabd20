"""A bounded sample of the model's points for the report's 3D view, tagged with their graph node.

A mesh is sampled on its surface (area-weighted, as the densified source covers every
triangle); anything else (a point cloud, toolpaths) is read from the point source in a few
slabs and subsampled uniformly. Each point carries its layer and, where the
layer's view is at hand, its component in the filled and the solid view, so selecting a
node highlights exactly its points.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["sample_points", "tag_points", "quantise"]

_SLABS = 24  # slabs read from a point source when there is no mesh or cloud to sample


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` points uniformly on a triangle mesh's surface, shape (count, 3) mm. O(f + count)."""
    tri = vertices[faces]  # (f, 3, 3)
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)  # (f,)
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        return vertices[rng.choice(len(vertices), size=min(count, len(vertices)), replace=False)]
    picked = rng.choice(len(faces), size=count, p=areas / total)  # (count,) face index
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0  # fold the unit square onto the triangle
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[picked]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def sample_points(model, source, budget: int, *, seed: int = 0) -> np.ndarray:
    """At most `budget` points of the model, shape (k, 3) float64 mm (bed frame).

    Parameters
    ----------
    model : LoadedModel or None
        Placed on the bed. A mesh is sampled on its surface (area-weighted).
    source : PointSource or None
        What the layers were rasterised from; read slab by slab for anything but a mesh
        (a point cloud, G-code toolpaths), so the 3D view shows the points that were analysed.
    budget : int
    seed : int
        Fixed, so the same model gives the same report.

    Notes
    -----
    O(f + budget) for a mesh; O(n) for a source of n points, holding at most `budget`
    points per slab before one uniform subsample of the whole.
    """
    rng = np.random.default_rng(seed)
    vertices = None if model is None else np.asarray(model.vertices, dtype=np.float64).reshape(-1, 3)
    if vertices is not None and len(vertices) and model.faces is not None and len(model.faces):
        finite = np.isfinite(vertices).all(axis=1)
        faces = np.asarray(model.faces, dtype=np.int64)
        faces = faces[(faces >= 0).all(axis=1) & (faces < len(vertices)).all(axis=1)]
        faces = faces[finite[faces].all(axis=1)]
        if len(faces):
            return _surface_samples(vertices, faces, budget, rng)
    if source is None:
        if vertices is None:
            return np.zeros((0, 3))
        return _subsample(vertices[np.isfinite(vertices).all(axis=1)], budget, rng)
    if hasattr(source, "view_points"):  # a source that can sample itself for a view (toolpaths)
        return np.asarray(source.view_points(budget, rng), dtype=np.float64).reshape(-1, 3)
    lo, hi = float(source.bounds_mm[0, 2]), float(source.bounds_mm[1, 2])
    edges = np.linspace(lo, hi + 1e-6, _SLABS + 1)
    parts, held = [], []
    for z_lo, z_hi in zip(edges[:-1], edges[1:]):
        slab = np.asarray(source.points_in(z_lo, z_hi), dtype=np.float64).reshape(-1, 3)
        held.append(len(slab))
        parts.append(_subsample(slab, budget, rng))
    points = np.concatenate(parts)  # (<= _SLABS * budget, 3)
    if len(points) <= budget:
        return points
    # each slab kept at most `budget` points: weight them by held / kept, so the final
    # subsample is uniform over all the source's points
    kept = np.array([len(p) for p in parts], dtype=np.float64)
    ratio = np.divide(np.asarray(held, dtype=np.float64), kept, out=np.zeros_like(kept), where=kept > 0)
    weight = np.repeat(ratio, kept.astype(np.int64))
    picked = rng.choice(len(points), size=budget, replace=False, p=weight / weight.sum())
    return points[np.sort(picked)]


def _subsample(points: np.ndarray, budget: int, rng: np.random.Generator) -> np.ndarray:
    """At most `budget` of `points`, uniformly at random, in their original order."""
    if len(points) <= budget:
        return points
    return points[np.sort(rng.choice(len(points), size=budget, replace=False))]


def tag_points(points: np.ndarray, grid, views: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Layer and component (filled view, solid view) of each point.

    Parameters
    ----------
    points : ndarray, shape (k, 3), mm
    grid : LayerGrid
    views : dict int -> LayerView
        The layers whose label images are at hand; other layers get component -1.

    Returns
    -------
    layer, filled, solid : ndarray, shape (k,) int32
        Layer index (clipped to the grid); component index in the layer, -1 where unknown or
        where the point's cell is empty in that view. O(k).
    """
    k = len(points)
    layer = np.clip(np.floor((points[:, 2] - grid.z0) / grid.layer_height_mm), 0, grid.n_layers - 1).astype(np.int32)
    filled = np.full(k, -1, dtype=np.int32)
    solid = np.full(k, -1, dtype=np.int32)
    for index, view in views.items():
        mine = np.flatnonzero(layer == index)
        if not len(mine):
            continue
        labels_f = np.asarray(view.filled_labels)
        labels_s = np.asarray(view.solid_labels)
        ny, nx = labels_f.shape
        col = np.floor((points[mine, 0] - view.x0) / view.xy_mm).astype(np.int64)
        row = np.floor((points[mine, 1] - view.y0) / view.xy_mm).astype(np.int64)
        inside = (col >= 0) & (col < nx) & (row >= 0) & (row < ny)
        hit = mine[inside]
        filled[hit] = labels_f[row[inside], col[inside]] - 1
        solid[hit] = labels_s[row[inside], col[inside]] - 1
    return layer, filled, solid


def quantise(points: np.ndarray, bounds: np.ndarray, levels: int = 4095) -> list[int]:
    """Points as integers 0..levels per axis relative to `bounds` (2, 3), flat [x0, y0, z0, x1...].

    About 0.1 % of the extent per step: finer than a screen pixel, and a third of the JSON.
    """
    if not len(points):
        return []
    extent = np.maximum(bounds[1] - bounds[0], 1e-9)
    q = np.rint((points - bounds[0]) / extent * levels)
    return np.clip(q, 0, levels).astype(np.int64).ravel().tolist()
