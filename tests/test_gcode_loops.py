"""Outer-loop tracing (gatekeeper.gcode.source._outer_loops) on layers of many, long loops."""

from __future__ import annotations

import numpy as np
import pytest

from gatekeeper.gcode.source import _closed_loops, _outer_loops, _polygon_area, boundary_loops


def _circles(n_layers, per_layer, chords, radius=20.0):
    """Outer-typed extruding moves: per layer, `per_layer` circles of `chords` chords, 50 mm apart."""
    rows = []
    t = np.linspace(0, 2 * np.pi, chords + 1)
    for layer in range(n_layers):
        for i in range(per_layer):
            cx, cy = (i % 20) * 50.0, (i // 20) * 50.0
            x, y = cx + radius * np.cos(t), cy + radius * np.sin(t)
            rows.append(np.column_stack([x[:-1], y[:-1], x[1:], y[1:], np.full(chords, layer), np.ones(chords), np.ones(chords)]))
    return [np.concatenate(rows)], t


@pytest.mark.parametrize("chords", [40, 255, 256, 600, 1500])
def test_every_loop_of_a_crowded_layer_is_found_whole_on_its_circle(chords):
    # loops shorter and longer than the first search window (256 moves), many per layer
    moves, t = _circles(2, 60, chords)
    loops, n_open = _outer_loops(moves, tol_mm=0.05)
    assert n_open == 0
    assert sorted(loops) == [0, 1] and all(len(v) == 60 for v in loops.values())
    for k in (0, 1):
        for i, lp in enumerate(loops[k]):
            assert len(lp) == chords + 1  # start, then every chord's end: back at the start
            centre = np.array([(i % 20) * 50.0, (i // 20) * 50.0])
            np.testing.assert_allclose(lp, centre + 20.0 * np.column_stack([np.cos(t), np.sin(t)]), atol=1e-9)


def test_a_loop_cut_by_the_next_layer_is_closed_by_its_chord():
    moves, _ = _circles(2, 3, 300)
    m = np.delete(moves[0], np.arange(750, 900), axis=0)  # layer 0: the third circle stops half way
    loops, n_open = _outer_loops([m], tol_mm=0.05)
    assert n_open == 1 and len(loops[0]) == 3 and len(loops[1]) == 3


def test_a_wall_that_passes_near_its_start_closes_only_where_its_extrusion_stops():
    # a square whose second side dents inwards to within 0.03 mm of the start, then goes on
    pts = np.array([[0, 0], [10, 0], [10, 4], [0.03, 4.0], [0.03, 0.03], [0.06, 4.1], [10, 4.2], [10, 10], [0, 10], [0, 0.0]])
    rows = np.column_stack([pts[:-1], pts[1:], np.zeros(len(pts) - 1), np.ones(len(pts) - 1), np.ones(len(pts) - 1)])
    travel = np.array([[0, 0, 5, 5, 0, 0, 1.0]])  # then the nozzle leaves
    loops, n_open = _outer_loops([np.concatenate([rows, travel])], tol_mm=0.05)
    assert n_open == 0 and len(loops[0]) == 1 and len(loops[0][0]) == len(pts)


def _rows(pts, how, layer=0):
    """(k, 7) rows along the polyline `pts`, each move's `how` (1 extrude, 0 travel, -1 wipe)."""
    pts = np.asarray(pts, float)
    k = len(pts) - 1
    return np.column_stack([pts[:-1], pts[1:], np.full(k, layer), np.broadcast_to(how, k), np.ones(k)])


def test_a_thin_outer_piece_the_nozzle_leaves_is_no_edge_of_the_next_loop():
    # PrusaSlicer 2.5 (thingi-472042, z 11.55): a one-bead strip typed External perimeter, an
    # outer-typed travel away, inner perimeters (not listed), then the outer loop from the strip's start
    strip = _rows([[95.16, 125.63], [89.87, 125.63]], 1)
    away = _rows([[89.87, 125.63], [96.18, 126.44]], 0)
    box = _rows([[95.16, 125.63], [124.78, 125.62], [124.78, 131.23], [95.36, 131.07], [95.36, 125.82], [95.2, 125.67]], 1)
    loops = _closed_loops(_outer_loops([np.concatenate([strip, away, box])], tol_mm=0.11)[0], 0.45)
    assert len(loops[0]) == 1
    assert loops[0][0][:, 0].min() > 95.1  # the strip and the travel are not in it


def test_a_wipe_is_not_a_travel_leading_into_the_next_piece():
    # PrusaSlicer 2.5 (thingi-472042 MK3S, z 11.6): a closed loop, a wipe back over it, a travel,
    # then a thin strip extruded back to the loop's end: the wipe and the strip make no loop
    loop = _rows([[114.89, 130.68], [114.7, 136.13], [100.22, 136.04], [100.22, 130.75], [114.83, 130.7]], 1)
    wipe = _rows([[114.83, 130.7], [114.72, 130.83], [114.71, 133.94]], -1)
    travel = _rows([[114.71, 133.94], [120.15, 130.68]], 0)
    strip = _rows([[120.15, 130.68], [114.89, 130.68]], 1)
    wipe2 = _rows([[114.89, 130.68], [114.91, 130.68], [118.18, 130.68]], -1)
    loops, _ = _outer_loops([np.concatenate([loop, wipe, travel, strip, wipe2])], tol_mm=0.11)
    loops = _closed_loops(loops, 0.45)  # the strip's path ends 2 mm from its start: open
    assert len(loops[0]) == 1 and loops[0][0][:, 0].max() < 115


def _square(r, c=(0.0, 0.0)):
    return np.array([[c[0] - r, c[1] - r], [c[0] + r, c[1] - r], [c[0] + r, c[1] + r], [c[0] - r, c[1] + r]])


def test_without_markers_a_family_with_air_in_its_innermost_loop_is_a_ring_or_nothing():
    # every perimeter is a loop (a file without markers): 10 / 9.5 / 9 mm squares, one family
    family = [_square(10), _square(9.5), _square(9)]
    areas = lambda loops: sorted(round(abs(_polygon_area(lp))) for lp in loops)
    assert areas(boundary_loops(family, 0.45, lambda lp: True)) == [400]  # infill within: a contour
    assert areas(boundary_loops(family, 0.45, lambda lp: False)) == [324, 400]  # air within: the ring between
    assert boundary_loops([_square(10)], 0.45, lambda lp: False) == []  # a skirt round a foot: nothing
    assert areas(boundary_loops(family, 0.45)) == [400]  # with markers (overhang loops): as before
