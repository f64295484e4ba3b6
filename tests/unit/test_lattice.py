"""Wall + dummy layers of axis-aligned boxes (pisph.geometry.lattice.box_walls)."""

from __future__ import annotations

import numpy as np
import pytest

from pisph import kinds
from pisph.geometry.lattice import CLOSED, OPEN_HI, PERIODIC, box_walls, grid

TOL = 1e-9  # positions are integer multiples of dx (or half-integers on periodic axes): round-off only

CASES = [
    # lengths, dx, layers, modes, walls, dummies (counts by hand, see test_counts_by_hand)
    ((1.0, 0.5), 0.1, 3, (CLOSED, CLOSED), 30, 84),
    ((1.0, 0.5), 0.1, 3, (CLOSED, OPEN_HI), 21, 54),
    ((1.0, 0.5), 0.1, 3, (PERIODIC, CLOSED), 20, 40),
    ((0.4, 0.3, 0.2), 0.1, 3, (CLOSED, CLOSED, CLOSED), 54, 444),
    ((0.4, 0.3, 0.2), 0.1, 4, (PERIODIC, CLOSED, OPEN_HI), 32, 192),
]
IDS = ["2d-closed", "2d-open-top", "2d-periodic-x", "3d-closed", "3d-periodic-open"]


def test_grid():
    pts = grid([3, 2], 0.5, np.array([1.0, -1.0]))
    np.testing.assert_array_equal(pts, [[1.0, -1.0], [1.0, -0.5], [1.5, -1.0], [1.5, -0.5], [2.0, -1.0],
                                        [2.0, -0.5]])


def test_counts_by_hand():
    # 2D closed box 1.0 x 0.5, dx = 0.1 -> n = (10, 5) lattice intervals, 3 layers (1 wall + 2 dummy):
    # the wall is the boundary of the (n0+1) x (n1+1) = 11 x 6 point rectangle: 66 - 9 * 4 interior = 30
    # (= 2 (n0 + n1)); the dummies fill the (n0+5) x (n1+5) = 15 x 10 rectangle around it: 150 - 66 = 84.
    w = box_walls((1.0, 0.5), 0.1, 3, (CLOSED, CLOSED))
    assert np.count_nonzero(w.kind == kinds.WALL) == 30
    assert np.count_nonzero(w.kind == kinds.DUMMY) == 84
    assert w.x.shape == (114, 2) and w.normal.shape == (114, 2) and w.parent.shape == (114,)
    # one layer: walls only
    w1 = box_walls((1.0, 0.5), 0.1, 1, (CLOSED, CLOSED))
    assert np.count_nonzero(w1.kind == kinds.WALL) == 30 and np.count_nonzero(w1.kind == kinds.DUMMY) == 0
    # open top: bottom row 11 + two side columns of 5 above it = 21 walls; the dummies are the
    # 15 x 8 rectangle (y from -2 to 5) minus the 11 x 6 box points = 54
    w2 = box_walls((1.0, 0.5), 0.1, 3, (CLOSED, OPEN_HI))
    assert np.count_nonzero(w2.kind == kinds.WALL) == 21 and np.count_nonzero(w2.kind == kinds.DUMMY) == 54


@pytest.mark.parametrize("lengths, dx, layers, modes, n_wall, n_dummy", CASES, ids=IDS)
def test_counts(lengths, dx, layers, modes, n_wall, n_dummy):
    # 2D periodic x (n0 = 10 columns, no walls), closed y (n1 = 5): per column 2 walls + 2 * 2 dummies.
    # 3D closed 0.4 x 0.3 x 0.2, 3 layers: surface of the 5x4x3 box points = 60 - 3x2x1 = 54 walls, and
    # 9x8x7 - 60 = 444 dummies.
    # 3D periodic x (4 columns at (i + 1/2) dx), closed y (n = 3), open-top z (n = 2), 4 layers: per column
    # the y-z section has y in -3..6 (10) and z in -3..2 (6, nothing above the open top) = 60 points, of
    # which the 4 x 3 in the box are walls (bottom row 4, side columns 2 x 2 = 8) or dropped (the other 4);
    # walls = 4 * 8 = 32, dummies = 4 * (60 - 12) = 192.
    w = box_walls(lengths, dx, layers, modes)
    assert np.count_nonzero(w.kind == kinds.WALL) == n_wall
    assert np.count_nonzero(w.kind == kinds.DUMMY) == n_dummy
    assert set(np.unique(w.kind).tolist()) <= {kinds.WALL, kinds.DUMMY}


@pytest.mark.parametrize("lengths, dx, layers, modes, n_wall, n_dummy", CASES, ids=IDS)
def test_walls_on_faces(lengths, dx, layers, modes, n_wall, n_dummy):
    w = box_walls(lengths, dx, layers, modes)
    L = np.asarray(lengths)
    xw = w.x[w.kind == kinds.WALL]
    walled = np.array([m != PERIODIC for m in modes])
    # inside the closed box on every walled axis
    assert np.all((xw[:, walled] >= -TOL) & (xw[:, walled] <= L[walled] + TOL))
    # on a face: a coordinate at 0 on a walled axis, or at L on a closed axis
    on_lo = np.abs(xw) <= TOL
    on_hi = np.abs(xw - L) <= TOL
    closed = np.array([m == CLOSED for m in modes])
    assert np.all(np.any((on_lo & walled) | (on_hi & closed), axis=1))
    # dummies are strictly outside the box on some walled axis
    xd = w.x[w.kind == kinds.DUMMY]
    assert np.all(np.any(((xd < -TOL) | (xd > L + TOL)) & walled, axis=1))
    # no two particles coincide
    key = np.round(w.x / (0.5 * dx)).astype(np.int64)
    assert np.unique(key, axis=0).shape[0] == w.x.shape[0]


@pytest.mark.parametrize("lengths, dx, layers, modes, n_wall, n_dummy", CASES, ids=IDS)
def test_dummy_parents(lengths, dx, layers, modes, n_wall, n_dummy):
    w = box_walls(lengths, dx, layers, modes)
    dim = len(lengths)
    d = np.flatnonzero(w.kind == kinds.DUMMY)
    assert np.all(w.parent[w.kind == kinds.WALL] == -1)
    p = w.parent[d]
    assert np.all(w.kind[p] == kinds.WALL)
    dist = np.linalg.norm(w.x[d] - w.x[p], axis=1)
    # at most (layers - 1) lattice steps along every axis: the corner dummy is the farthest
    assert np.all(dist <= (layers - 1) * dx * np.sqrt(dim) + TOL)
    assert np.all(dist >= dx - TOL)
    # the parent is the dummy's position clamped onto the box (nearest wall along the normal), so it is
    # the nearest wall particle of all
    L = np.asarray(lengths)
    walled = np.array([m != PERIODIC for m in modes])
    clamped = np.where(walled, np.clip(w.x[d], 0.0, L), w.x[d])
    np.testing.assert_allclose(w.x[p], clamped, atol=TOL)
    xw = w.x[w.kind == kinds.WALL]
    nearest = np.min(np.linalg.norm(w.x[d][:, None, :] - xw[None, :, :], axis=2), axis=1)
    np.testing.assert_allclose(dist, nearest, atol=TOL)


@pytest.mark.parametrize("lengths, dx, layers, modes, n_wall, n_dummy", CASES, ids=IDS)
def test_inward_normals(lengths, dx, layers, modes, n_wall, n_dummy):
    w = box_walls(lengths, dx, layers, modes)
    L = np.asarray(lengths)
    walled = np.array([m != PERIODIC for m in modes])
    np.testing.assert_allclose(np.linalg.norm(w.normal, axis=1), 1.0, rtol=1e-12)
    # no normal component along a periodic axis
    assert np.all(w.normal[:, ~walled] == 0.0)
    wall = w.kind == kinds.WALL
    # a wall particle stepped half a dx along its normal is strictly inside the box on every walled axis
    # (corners and edges: the normal is the normalised sum of the face normals, still pointing inwards);
    # at the top of an open axis (the rim of a tank) "inside" allows the open end itself
    closed = np.array([m == CLOSED for m in modes])
    y = w.x[wall] + 0.5 * dx * w.normal[wall]
    assert np.all(y[:, walled] > TOL)
    assert np.all(y[:, closed] < L[closed] - TOL)
    assert np.all(y[:, walled & ~closed] <= L[walled & ~closed] + TOL)
    # a dummy's normal points at its parent
    d = np.flatnonzero(~wall)
    to_parent = w.x[w.parent[d]] - w.x[d]
    to_parent /= np.linalg.norm(to_parent, axis=1)[:, None]
    np.testing.assert_allclose(w.normal[d], to_parent, atol=1e-12)


def test_face_normals_2d_closed():
    # the middle of each face has the axis normal; corners the diagonal one
    w = box_walls((1.0, 0.5), 0.1, 3, (CLOSED, CLOSED))

    def normal_at(px, py):
        k = np.flatnonzero(np.all(np.abs(w.x - [px, py]) <= TOL, axis=1))
        assert k.size == 1
        return w.normal[k[0]]

    s = 1 / np.sqrt(2)
    for pos, nrm in [((0.5, 0.0), (0, 1)), ((0.5, 0.5), (0, -1)), ((0.0, 0.2), (1, 0)), ((1.0, 0.2), (-1, 0)),
                     ((0.0, 0.0), (s, s)), ((1.0, 0.5), (-s, -s)), ((1.0, 0.0), (-s, s))]:
        np.testing.assert_allclose(normal_at(*pos), nrm, atol=1e-12)


def test_periodic_axis_lattice():
    # a periodic axis carries the lattice at (i + 1/2) dx, i = 0 .. n-1
    w = box_walls((1.0, 0.5), 0.1, 3, (PERIODIC, CLOSED))
    np.testing.assert_allclose(np.unique(np.round(w.x[:, 0], 9)), (np.arange(10) + 0.5) * 0.1, atol=TOL)
