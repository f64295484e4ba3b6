"""CSR neighbour lists (pisph.neighbours) against brute force, and the Verlet displacement check."""

from __future__ import annotations

import numpy as np
import pytest

from pisph import neighbours

# Pairs whose squared distance is within this relative band of radius^2 may fall on either side in the
# numba arithmetic versus numpy's; they are neither required nor forbidden. The random data put no pair
# there in practice, so the comparison is effectively exact.
AMBIGUOUS = 1e-12


def _cell_size(pts, radius):
    """The cell edge pisph.neighbours.build uses (replicated to place points exactly on cell faces)."""
    dim = pts.shape[1]
    lo = pts.min(axis=0) - 1e-9 * radius
    hi = pts.max(axis=0)
    ncell = np.maximum(1, np.floor((hi - lo) / radius).astype(np.int64))
    cell = max(float(np.max((hi - lo) / ncell[:dim])), radius)
    return lo, cell


def _points(dim, n, radius, seed):
    """Random points in [0, 1]^dim with duplicate coordinates, points snapped onto cell faces, and the
    bounding-box corners present (so the snapped points do not move the box)."""
    rng = np.random.default_rng(seed)
    x = rng.random((n, dim))
    x[0] = 0.0
    x[1] = 1.0
    lo, cell = _cell_size(x, radius)
    ncell = int(np.floor((1.0 - lo.max()) / cell))
    # 10 % of the points get one or all coordinates exactly on a cell face lo + k * cell
    snap = rng.choice(np.arange(2, n), size=n // 10, replace=False)
    for a, i in enumerate(snap):
        dims = range(dim) if a % 2 else [a % dim]
        for d in dims:
            x[i, d] = lo[d] + rng.integers(1, ncell) * cell
    # duplicates: 5 % copy another point's coordinates exactly, some in triplicate
    src = rng.choice(np.arange(2, n), size=n // 20, replace=False)
    dst = rng.choice(np.setdiff1d(np.arange(2, n), src), size=n // 20, replace=False)
    x[dst] = x[src]
    x[dst[: n // 100]] = x[src[0]]
    return x


def _brute(x, query, candidates, radius):
    rows = []
    r2max = radius * radius
    for i in query:
        t = x[candidates] - x[i]
        d2 = np.einsum("ij,ij->i", t, t)
        rows.append((set(candidates[d2 < r2max * (1 - AMBIGUOUS)].tolist()),
                     set(candidates[d2 < r2max * (1 + AMBIGUOUS)].tolist())))
    return rows


def _check(nl, x, query, candidates, radius):
    assert nl.offsets.shape == (query.size + 1,)
    assert nl.offsets[0] == 0 and np.all(np.diff(nl.offsets) >= 0)
    assert nl.indices.size == nl.offsets[-1] == nl.n_pairs
    np.testing.assert_array_equal(nl.query, query)
    assert nl.radius == radius
    for a, (must, may) in enumerate(_brute(x, query, candidates, radius)):
        row = nl.indices[nl.offsets[a]: nl.offsets[a + 1]]
        got = set(row.tolist())
        assert len(got) == row.size, f"row {a} lists a neighbour twice"
        assert must <= got <= may, (a, sorted(must ^ got))


@pytest.mark.parametrize("dim, n, radius", [(2, 3000, 0.05), (3, 3000, 0.11)])
def test_all_pairs_match_brute_force(dim, n, radius):
    x = _points(dim, n, radius, seed=11 + dim)
    everyone = np.arange(n)
    nl = neighbours.build(x, everyone, everyone, radius)
    _check(nl, x, everyone, everyone, radius)
    # self is a neighbour of every row; duplicates see each other
    for a in range(0, n, 97):
        assert a in nl.indices[nl.offsets[a]: nl.offsets[a + 1]]
    # symmetric relation when query == candidates
    pairs = set(zip(np.repeat(everyone, np.diff(nl.offsets)).tolist(), nl.indices.tolist(), strict=True))
    assert all((j, i) in pairs for i, j in pairs)


@pytest.mark.parametrize("dim, n, radius", [(2, 3000, 0.05), (3, 3000, 0.11)])
def test_query_and_candidate_subsets(dim, n, radius):
    x = _points(dim, n, radius, seed=23 + dim)
    rng = np.random.default_rng(5)
    query = np.sort(rng.choice(n, size=n // 3, replace=False))
    candidates = np.sort(rng.choice(n, size=n // 2, replace=False))
    nl = neighbours.build(x, query, candidates, radius)
    _check(nl, x, query, candidates, radius)
    # rows in an arbitrary (unsorted) query order are still the rows of those particles
    shuffled = rng.permutation(query)
    _check(neighbours.build(x, shuffled, candidates, radius), x, shuffled, candidates, radius)


@pytest.mark.parametrize("dim", [2, 3])
def test_queries_outside_candidate_box(dim):
    # candidates only in the half x0 < 0.5: queries on the other side, some far outside the candidates'
    # bounding box (their cell coordinates are clamped), must still find exactly the candidates in range
    radius = 0.08
    x = _points(dim, 2000, radius, seed=3)
    candidates = np.flatnonzero(x[:, 0] < 0.5)
    far = np.array([[-0.5] + [0.5] * (dim - 1), [2.0] * dim, [0.5 + 0.5 * radius] + [0.3] * (dim - 1)])
    xq = np.vstack([x, far])
    query = np.arange(xq.shape[0])
    nl = neighbours.build(xq, query, candidates, radius)
    _check(nl, xq, query, candidates, radius)


def test_empty_rows_and_single_point():
    x = np.array([[0.0, 0.0], [5.0, 5.0]])
    nl = neighbours.build(x, np.array([0, 1]), np.array([0]), 1.0)
    np.testing.assert_array_equal(nl.offsets, [0, 1, 1])
    np.testing.assert_array_equal(nl.indices, [0])


@pytest.mark.parametrize("dim", [2, 3])
def test_max_displacement(dim):
    rng = np.random.default_rng(9)
    x = rng.random((500, dim))
    nl = neighbours.build(x, np.arange(500), np.arange(500), 0.1)
    assert neighbours.max_displacement(nl, x) == 0.0
    # moving x in place after the build must not move the stored build positions
    moved = rng.choice(500, size=40, replace=False)
    step = rng.normal(scale=0.01, size=(40, dim))
    x[moved] += step
    expected = np.linalg.norm(step, axis=1).max()
    # the displacement is recomputed from differences of O(1) coordinates: 1e-12 relative is round-off
    assert neighbours.max_displacement(nl, x) == pytest.approx(expected, rel=1e-12)
    # a different particle count means the list is stale
    assert neighbours.max_displacement(nl, x[:-1]) == np.inf


@pytest.mark.parametrize("dim, n, radius", [(2, 3000, 0.05), (3, 3000, 0.11)])
def test_one_pass_search_with_a_capacity_equals_the_counting_one(dim, n, radius):
    # the longest row as the bound fits exactly; a bound too small for some rows must fall back to
    # counting, not cut them
    x = _points(dim, n, radius, seed=31 + dim)
    everyone = np.arange(n)
    counted = neighbours.build(x, everyone, everyone, radius)
    longest = counted.longest_row
    assert longest == np.diff(counted.offsets).max()
    for capacity in (longest, longest + 7, longest // 2):
        one_pass = neighbours.build(x, everyone, everyone, radius, capacity=capacity)
        np.testing.assert_array_equal(one_pass.offsets, counted.offsets)
        np.testing.assert_array_equal(one_pass.indices, counted.indices)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_smaller_radius_on_the_same_cells_lists_a_subset_in_the_same_order(dim):
    # what makes the Verlet skin a matter of cost only: on one grid, the pairs inside the kernel support
    # come in the same order whatever the list's radius, so every pair sum rounds alike
    x = _points(dim, 3000, 0.1, seed=41 + dim)
    everyone = np.arange(x.shape[0])
    big = neighbours.build(x, everyone, everyone, 0.1, cell=0.05)
    small = neighbours.build(x, everyone, everyone, 0.08, cell=0.05)
    assert small.n_pairs < big.n_pairs
    for a in range(0, x.shape[0], 13):
        row_big = big.indices[big.offsets[a]: big.offsets[a + 1]]
        d2 = np.sum((x[row_big] - x[a]) ** 2, axis=1)
        row_small = small.indices[small.offsets[a]: small.offsets[a + 1]]
        np.testing.assert_array_equal(row_small, row_big[d2 < 0.08**2])
