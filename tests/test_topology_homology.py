"""Holes and components: Euler bit-quads == Ripser == a plain 4-connected background count.

The reference counts here are written independently of the kernels: a Python flood fill for
8-connected components, and for each component alone the bounded 4-connected regions of its
complement (no owner rule, no Euler number).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gatekeeper.topology.homology import background_holes, euler_holes, hole_regions, label_components
from gatekeeper.topology.persistence import ripser_betti, ripser_holes

N8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
N4 = [(-1, 0), (1, 0), (0, -1), (0, 1)]


def flood(mask: np.ndarray, steps) -> list[set]:
    """Connected sets of True cells, by breadth-first search (the slow, obvious way)."""
    seen = np.zeros_like(mask, dtype=bool)
    out = []
    h, w = mask.shape
    for r0, c0 in zip(*np.nonzero(mask)):
        if seen[r0, c0]:
            continue
        part, queue = set(), deque([(r0, c0)])
        seen[r0, c0] = True
        while queue:
            r, c = queue.popleft()
            part.add((r, c))
            for dr, dc in steps:
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and mask[rr, cc] and not seen[rr, cc]:
                    seen[rr, cc] = True
                    queue.append((rr, cc))
        out.append(part)
    return out


def naive_components_and_holes(image: np.ndarray) -> list[tuple[frozenset, int]]:
    """(cells, holes) per 8-connected component; holes = bounded 4-regions of the complement of
    the component alone, in the image padded by one empty cell."""
    padded = np.pad(np.asarray(image, dtype=bool), 1)
    result = []
    for comp in flood(padded, N8):
        alone = np.zeros_like(padded)
        rr, cc = zip(*comp)
        alone[list(rr), list(cc)] = True
        background = flood(~alone, N4)
        result.append((frozenset((r - 1, c - 1) for r, c in comp), len(background) - 1))
    return result


def kernel_components_and_holes(image, holes_of=euler_holes):
    labels, n = label_components(image)
    holes = holes_of(labels, n)
    return {frozenset(zip(*np.nonzero(labels == k + 1))): int(holes[k]) for k in range(n)}


images = arrays(np.bool_, st.tuples(st.integers(1, 14), st.integers(1, 14)),
                elements=st.booleans())


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(images)
def test_euler_equals_ripser_equals_background_count(image):
    expected = dict(naive_components_and_holes(image))
    assert kernel_components_and_holes(image) == expected
    assert kernel_components_and_holes(image, background_holes) == expected
    labels, n = label_components(image)
    h0, h1 = ripser_holes(labels, n)
    assert (h0 == 1).all()  # every 8-connected component is one Rips class at eps 1.5
    assert {k: int(h1[i]) for i, k in enumerate(kernel_components_and_holes(image))} == expected
    # The whole image at once: H0 = components, H1 = all holes.
    cells = np.argwhere(image)
    assert ripser_betti(cells) == (len(expected), sum(expected.values()))


@settings(max_examples=200, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(8, 40), st.integers(8, 40)),
              elements=st.sampled_from([True, True, True, False])))
def test_dense_images_agree(image):
    # Mostly filled: many small holes, the regime of real layer images.
    labels, n = label_components(image)
    assert euler_holes(labels, n).tolist() == background_holes(labels, n).tolist()
    assert ripser_holes(labels, n)[1].tolist() == euler_holes(labels, n).tolist()


def test_every_4x4_image_euler_equals_background_count():
    # All 65,536 images at once: each in its own 5x5 tile of a mosaic, with one empty row and
    # column between tiles, so no component or hole crosses a tile and each tile behaves as the
    # image padded by empty cells.
    codes = np.arange(1 << 16, dtype=np.uint32)
    bits = ((codes[:, None] >> np.arange(16, dtype=np.uint32)) & 1).astype(bool).reshape(-1, 4, 4)
    tiles = np.zeros((256, 256, 5, 5), dtype=bool)
    tiles[:, :, :4, :4] = bits.reshape(256, 256, 4, 4)
    mosaic = np.pad(tiles.transpose(0, 2, 1, 3).reshape(1280, 1280), ((1, 0), (1, 0)))
    labels, n = label_components(mosaic)
    euler = euler_holes(labels, n)
    plain = background_holes(labels, n)
    assert n > 100_000 and np.array_equal(euler, plain)
    # Per image, totals against the independent flood fill on a spread of codes.
    per_tile = np.zeros(1 << 16, dtype=np.int64)
    first = np.unique(labels[labels > 0], return_index=True)[1]
    r, c = np.divmod(np.flatnonzero(labels > 0)[first], mosaic.shape[1])
    np.add.at(per_tile, ((r - 1) // 5) * 256 + (c - 1) // 5, euler)
    for code in range(0, 1 << 16, 97):
        assert per_tile[code] == sum(h for _, h in naive_components_and_holes(bits[code])), code


def pic(text: str) -> np.ndarray:
    return np.array([[ch == "#" for ch in row] for row in text.strip().split("/")])


STRUCTURED = {
    ".#/#.": [(2, 0)],  # one component through a corner, no hole
    ".#./#.#/.#.": [(4, 1)],  # the diamond: its hole dies at exactly eps 2 in Rips
    "###/#.#/###": [(8, 1)],  # one-pixel hole
    "#####/#...#/#.#.#/#...#/#####": [(16, 1), (1, 0)],  # a dot inside a ring
    "#######/#.....#/#.###.#/#.#.#.#/#.###.#/#.....#/#######": [(24, 1), (8, 1)],  # nested rings
    "###/#.#/#.#": [(7, 0)],  # the background reaches the border: not a hole
    "#.#/#.#/###": [(7, 0)],
    "##.##/#...#/##.##": [(5, 0), (5, 0)],  # open top and bottom: two C shapes
    "####/#..#/####/#..#/####": [(16, 2)],  # two holes in one component
    "#.#.#/.#.#./#.#.#": [(8, 1)],  # checkerboard: one component; only the middle gap is enclosed
    "###.###/#.#.#.#/###.###": [(8, 1), (8, 1)],  # two rings
    ".###./#...#/#...#/.###.": [(10, 1)],  # a rounded ring closes through its corners
}


def test_structured_pitfalls():
    for text, expected in STRUCTURED.items():
        image = pic(text)
        got = sorted(((len(k), v) for k, v in kernel_components_and_holes(image).items()), reverse=True)
        assert got == sorted(expected, reverse=True), text
        assert sorted(((len(k), v) for k, v in naive_components_and_holes(image)), reverse=True) == got, text
        labels, n = label_components(image)
        h0, h1 = ripser_holes(labels, n)
        assert sorted(zip(np.bincount(labels.ravel())[1:].tolist(), h1.tolist()), reverse=True) == got, text
        assert (h0 == 1).all(), text


def test_hole_regions_name_their_owner_around_nested_parts():
    image = pic("#######/#.....#/#.###.#/#.#.#.#/#.###.#/#.....#/#######")
    labels, n = label_components(image)
    holes, n_holes, owner = hole_regions(labels)
    outer = labels[0, 0] - 1
    inner = labels[2, 2] - 1
    assert n_holes == 2
    assert owner[holes[1, 1] - 1] == outer and owner[holes[3, 3] - 1] == inner
    assert int((holes == holes[1, 1]).sum()) == 16 and int((holes == holes[3, 3]).sum()) == 1


def test_ripser_counts_at_scale_1_5_not_sqrt2():
    # With eps = sqrt(2) in float32 some diagonal edges would fall just outside the filtration.
    diag = np.array([[0, 0], [1, 1], [2, 2], [3, 3]])
    assert ripser_betti(diag) == (1, 0)
    diamond = np.argwhere(pic(".#./#.#/.#."))
    assert ripser_betti(diamond) == (1, 1)


@settings(max_examples=300, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(3, 16), st.integers(3, 16)),
              elements=st.sampled_from([True, True, False])), st.integers(0, 2 ** 16))
def test_filling_air_regions_matches_labelling_the_solid_image(image, seed):
    from gatekeeper.topology.empty_space import label_air
    from gatekeeper.topology.homology import fill_components, label_cells

    image = np.pad(image, 1)
    air, n_air = label_air(image)
    fill = np.zeros(n_air + 1, dtype=bool)
    fill[2:] = np.random.default_rng(seed).random(n_air - 1) < 0.6  # some enclosed regions become solid
    cells = np.flatnonzero(image)
    labels, n = label_cells(cells, image.shape[1])
    holes = euler_holes(*label_components(image))
    solid_labels, n_solid, solid_holes, region_comp = fill_components(cells, labels, n, holes, image.shape[1],
                                                                      air, fill)
    solid = image | fill[air]
    dense, n_dense = label_components(solid)
    assert n_solid == n_dense
    assert np.array_equal(dense.ravel()[cells] - 1, solid_labels)
    assert solid_holes.tolist() == euler_holes(dense, n_dense).tolist()
    for k in np.flatnonzero(fill):
        assert set((dense[air == k] - 1).tolist()) == {region_comp[k]}


@pytest.mark.parametrize("seed", range(5))
def test_filling_the_holes_of_a_single_component_lattice(seed):
    """One component with many holes (a sliced layer's infill): the one-component shortcut of
    fill_components gives what labelling the solid image gives."""
    from gatekeeper.topology.empty_space import label_air
    from gatekeeper.topology.homology import fill_components, label_cells

    rng = np.random.default_rng(seed)
    image = np.zeros((3 * 12 + 3, 3 * 9 + 3), dtype=bool)
    image[1:-1, 1:-1] = True
    image[2:-2:3, 2:-2:3] = False  # a lattice of one-cell holes
    image[2:-2:3, 3:-2:3] &= rng.random(image[2:-2:3, 3:-2:3].shape) < 0.5  # some merge into two-cell holes
    air, n_air = label_air(image)
    fill = np.zeros(n_air + 1, dtype=bool)
    fill[2:] = rng.random(n_air - 1) < 0.5
    cells = np.flatnonzero(image)
    labels, n = label_cells(cells, image.shape[1])
    assert n == 1 and n_air > 20
    holes = euler_holes(*label_components(image))
    solid_labels, n_solid, solid_holes, region_comp = fill_components(cells, labels, n, holes, image.shape[1],
                                                                      air, fill)
    dense, n_dense = label_components(image | fill[air])
    assert n_solid == n_dense == 1 and np.all(solid_labels == 0)
    assert solid_holes.tolist() == euler_holes(dense, n_dense).tolist()
    assert np.all(region_comp[np.flatnonzero(fill)] == 0) and np.all(region_comp[~fill] == -1)
