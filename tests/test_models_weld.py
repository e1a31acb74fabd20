"""weld_vertices: the same groups whichever way it finds the copies, and never a wrong merge.

Three paths order the copies: a mesh whose vertices rarely repeat (a PLY) sorts the hashes
alone and orders only the vertices holding a shared one; a soup whose corners all repeat (an
STL) orders every vertex; hashes that collide fall back to an exact sort of the cells. Each
is checked against numpy's own unique rows: the distinct positions, each the first copy in
the file, and every face pointing at the same place as before.
"""

from __future__ import annotations

import numpy as np
import pytest

import gatekeeper.models.load as load
from gatekeeper.models.load import weld_vertices


def _expected(vertices, faces):
    _, first = np.unique(vertices, axis=0, return_index=True)
    return vertices[np.sort(first)]


def _check(vertices, faces):
    welded, new_faces, merged = weld_vertices(vertices, faces)
    np.testing.assert_array_equal(welded, _expected(vertices, faces))
    assert merged == len(vertices) - len(welded)
    assert new_faces.dtype == np.int64 and new_faces.shape == faces.shape
    np.testing.assert_array_equal(welded[new_faces], vertices[faces])
    return merged


def _few_copies(rng, n=20_000, copies=40):
    """Distinct random positions with `copies` of them repeated: the sort-the-hashes path."""
    vertices = rng.normal(size=(n, 3)) * 50
    vertices[rng.choice(n, copies, replace=False)] = vertices[rng.choice(n, copies, replace=False)]
    return vertices, rng.integers(0, n, (2 * n, 3))


def _soup(rng, n=3000):
    """Every triangle's corners written out (an STL): each position repeated: the argsort path."""
    vertices = rng.integers(0, 20, (n, 3)).astype(np.float64)
    faces = rng.integers(0, n, (2 * n, 3))
    return vertices[faces.ravel()], np.arange(6 * n).reshape(-1, 3)


def test_few_copies_are_found_and_the_first_kept():
    rng = np.random.default_rng(11)
    vertices, faces = _few_copies(rng)
    assert 0 < _check(vertices, faces) <= 40


def test_no_copies_returns_the_input_itself():
    rng = np.random.default_rng(12)
    vertices = rng.normal(size=(5000, 3))
    faces = rng.integers(0, 5000, (8000, 3))
    welded, new_faces, merged = weld_vertices(vertices, faces)
    assert merged == 0 and welded is vertices and new_faces is faces


def test_a_soup_welds_to_its_distinct_corners():
    rng = np.random.default_rng(13)
    vertices, faces = _soup(rng)
    assert _check(vertices, faces) > len(vertices) // 2


def test_signed_zeros_and_noise_below_the_tolerance_merge():
    base = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]])
    signed = base.copy()
    signed[signed == 0] = -0.0
    noisy = np.vstack([base, signed, base + 1e-17])  # each corner again with -0.0, and with 1e-17 added
    welded, faces, merged = weld_vertices(noisy, np.arange(12).reshape(4, 3))
    assert merged == 8 and len(welded) == 4
    np.testing.assert_array_equal(welded, base)


@pytest.mark.parametrize("make", [_few_copies, _soup])
@pytest.mark.parametrize("hash_", [[0, 0, 0], [1, 0, 0]])
def test_colliding_hashes_never_merge_different_points(monkeypatch, make, hash_):
    # Every position given the same (or a one-coordinate) hash: copies are no longer
    # neighbours in hash order, and positions that only share a hash must stay apart.
    monkeypatch.setattr(load, "_HASH", np.array(hash_, dtype=np.uint64))
    rng = np.random.default_rng(14)
    vertices, faces = make(rng, 2000) if make is _soup else make(rng, 4000, 30)
    vertices = np.round(vertices)  # few distinct values per coordinate: many collisions
    assert _check(vertices, faces) > 0
