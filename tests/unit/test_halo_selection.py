"""decomposition.halo: the ghosts a rank sends, against testing every rank and every image directly."""

from __future__ import annotations

import importlib.util
import itertools
from pathlib import Path

import numpy as np
import pytest

from decomposition.halo import halo_sends, image_shifts

# the selection before 2026-12-22, every rank and image tested with numpy: the benchmark's baseline
_spec = importlib.util.spec_from_file_location(
    "many_ranks", Path(__file__).resolve().parents[2] / "benchmarks" / "many_ranks.py")
_bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_bench)
every_rank = _bench.every_rank


def boxes(grid, halo, rng, empty=()):
    """Halo boxes of ranks on a grid of the unit box, each extent jittered (unmigrated particles stretch
    a rank's extent into its neighbour's)."""
    cells = np.array(list(itertools.product(*(range(g) for g in grid))), float)
    lo = cells / grid + rng.uniform(-0.02, 0.01, cells.shape)
    hi = (cells + 1) / grid + rng.uniform(-0.01, 0.02, cells.shape)
    lo, hi = lo - halo, hi + halo
    for r in empty:
        lo[r], hi[r] = np.inf, -np.inf
    return lo, hi


@pytest.mark.parametrize("grid, periodic", [((4, 3, 2), (True, False, True)), ((8, 8), (False, False)),
                                            ((2, 2, 2), (True, True, True)), ((3, 1), (True, True))])
def test_halo_sends_are_every_ranks_selection(grid, periodic):
    rng = np.random.default_rng(len(grid) * 10 + sum(grid))
    dim, periodic, length = len(grid), np.array(periodic), np.ones(len(grid))
    lo, hi = boxes(np.array(grid), 0.12, rng, empty=(1,))
    shifts = image_shifts(periodic, length)
    for rank in (0, 2, lo.shape[0] - 1):
        cell = np.array(list(itertools.product(*(range(g) for g in grid)))[rank], float)
        x = (cell + rng.random((2000, dim))) / np.array(grid)
        got = halo_sends(x, lo, hi, rank, shifts)
        want = every_rank(x, lo, hi, rank, periodic, length)
        assert got[0].size > 0
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)


def test_an_empty_rank_sends_nothing():
    lo, hi = boxes(np.array([2, 2]), 0.1, np.random.default_rng(0))
    dest, idx, shift = halo_sends(np.empty((0, 2)), lo, hi, 0, image_shifts(np.array([True, True]),
                                                                             np.ones(2)))
    assert dest.size == idx.size == shift.shape[0] == 0 and shift.shape[1] == 2
