"""gatekeeper.columns: per-column minima and maxima equal numpy's axis-0 reductions, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from gatekeeper.columns import column_bounds, column_max, column_min


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.uint8])
def test_equal_to_the_axis_0_reductions(dtype):
    a = (np.random.default_rng(1).normal(0, 50, (1001, 3)) * 7).astype(dtype)
    assert column_min(a).dtype == a.min(axis=0).dtype
    assert column_min(a).tobytes() == a.min(axis=0).tobytes()
    assert column_max(a).tobytes() == a.max(axis=0).tobytes()
    assert column_bounds(a).tobytes() == np.stack([a.min(axis=0), a.max(axis=0)]).tobytes()


def test_nan_and_infinity_as_numpy_has_them():
    a = np.array([[0.0, 1.0, -np.inf], [np.nan, -2.0, 3.0], [5.0, np.inf, 4.0]])
    np.testing.assert_array_equal(column_min(a), a.min(axis=0))
    np.testing.assert_array_equal(column_max(a), a.max(axis=0))
    assert np.isnan(column_min(a)[0]) and np.isnan(column_max(a)[0])


def test_a_non_contiguous_view_and_other_widths():
    a = np.arange(60.0).reshape(10, 6)[::3, 1::2]  # (4, 3) strided view
    np.testing.assert_array_equal(column_bounds(a), np.stack([a.min(axis=0), a.max(axis=0)]))
    b = np.arange(10.0).reshape(5, 2)
    np.testing.assert_array_equal(column_min(b), b.min(axis=0))


def test_an_empty_array_raises_as_numpy_does():
    with pytest.raises(ValueError):
        np.zeros((0, 3)).min(axis=0)
    with pytest.raises(ValueError):
        column_min(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        column_max(np.zeros((0, 3)))
