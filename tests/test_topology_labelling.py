"""topology.labelling gives what scipy.ndimage and scipy.sparse.csgraph give, label for label.

scipy is the reference here (the tests may import it; the analysis does not). The images are
random at every fill, so a labeller that splits or merges a component, or numbers them out of
raster order, fails: cc3d's bool-only 2-D path did so from 3.27 on, on images as small as 44 x 61.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from gatekeeper.topology.labelling import bounding_boxes, dilate8, graph_components, label

STRUCTURES = {8: np.ones((3, 3), dtype=bool), 4: ndimage.generate_binary_structure(2, 1)}


def _images(seed: int, count: int, largest: int):
    rng = np.random.default_rng(seed)
    for shape in [(1, 1), (1, 9), (9, 1), (2, 2)]:
        yield rng.random(shape) < 0.5
    for _ in range(count):
        h, w = rng.integers(1, largest, 2)
        yield rng.random((h, w)) < rng.random()


@pytest.mark.parametrize("connectivity", [8, 4])
def test_label_is_ndimage_label(connectivity):
    for image in _images(1, 400, 70):
        expected, n_expected = ndimage.label(image, structure=STRUCTURES[connectivity])
        labels, n = label(image, connectivity)
        assert labels.dtype == np.int32
        assert n == n_expected
        np.testing.assert_array_equal(labels, expected)


@pytest.mark.parametrize("fill", [0.05, 0.3, 0.6])
def test_label_large_images(fill):
    """A 400 x 300 crop: thousands of components, many of them touching only at corners."""
    image = np.random.default_rng(7).random((400, 300)) < fill
    for connectivity in (8, 4):
        expected, n_expected = ndimage.label(image, structure=STRUCTURES[connectivity])
        labels, n = label(image, connectivity)
        assert n == n_expected > 50
        np.testing.assert_array_equal(labels, expected)


def test_label_of_views_and_empty_images():
    image = np.random.default_rng(3).random((40, 50)) < 0.4
    view = image[5:35:2, ::3]  # not contiguous
    np.testing.assert_array_equal(label(view)[0], ndimage.label(view, structure=STRUCTURES[8])[0])
    labels, n = label(np.zeros((0, 4), dtype=bool))
    assert n == 0 and labels.shape == (0, 4)
    assert label(np.zeros((3, 3), dtype=bool))[1] == 0
    with pytest.raises(ValueError):
        label(image, 6)


def test_bounding_boxes_are_find_objects():
    for image in _images(2, 150, 60):
        labels, n = ndimage.label(image, structure=STRUCTURES[8])
        assert bounding_boxes(labels, n) == ndimage.find_objects(labels, max_label=n)
    holes = np.array([[0, 3, 0], [0, 0, 0], [1, 0, 3]], dtype=np.int32)  # label 2 absent
    assert bounding_boxes(holes, 4) == ndimage.find_objects(holes, max_label=4)


def test_dilate8_is_binary_dilation():
    for image in _images(4, 150, 40):
        np.testing.assert_array_equal(dilate8(image), ndimage.binary_dilation(image, structure=STRUCTURES[8]))


def test_graph_components_is_csgraph():
    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(1, 150))
        e = int(rng.integers(0, 2 * n))
        src, dst = rng.integers(0, n, e), rng.integers(0, n, e)
        expected = connected_components(coo_matrix((np.ones(e, np.int8), (src, dst)), shape=(n, n)), directed=False)
        k, labels = graph_components(n, src, dst)
        assert k == expected[0]
        np.testing.assert_array_equal(labels, expected[1])


def test_graph_components_of_a_long_path_in_random_order():
    n = 20_000
    order = np.random.default_rng(6).permutation(n)
    k, labels = graph_components(n + 1, order[:-1], order[1:])  # node n stays alone
    assert k == 2 and labels[n] == 1 and not labels[:n].any()
