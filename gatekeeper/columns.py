"""Per-column minima and maxima of a tall (n, k) array, one column at a time.

numpy reduces a C-ordered (n, 3) array along axis 0 row by row, with an inner loop of length
3: for the dragon's 437,645 vertices ``v.min(axis=0)`` takes 13 ms, a column at a time 0.7 ms
(docs/performance.md, start-up). The values are the same, NaN included (a column with a NaN
has NaN as its minimum either way), and an empty array raises the same ValueError.
"""

from __future__ import annotations

import numpy as np

__all__ = ["column_min", "column_max", "column_bounds"]


def column_min(a: np.ndarray) -> np.ndarray:
    """``a.min(axis=0)`` of a 2-D array, shape (k,), its dtype."""
    a = np.asarray(a)
    return np.array([a[:, k].min() for k in range(a.shape[1])], dtype=a.dtype)


def column_max(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=0)`` of a 2-D array, shape (k,), its dtype."""
    a = np.asarray(a)
    return np.array([a[:, k].max() for k in range(a.shape[1])], dtype=a.dtype)


def column_bounds(a: np.ndarray) -> np.ndarray:
    """``np.stack([a.min(axis=0), a.max(axis=0)])``, shape (2, k): [[mins], [maxes]]."""
    return np.stack([column_min(a), column_max(a)])
