"""The bisection's per-particle passes, for every box of a tree level at once (numba): each particle is
visited once per pass, not once per box, so a level's cost does not grow with its number of boxes. Looping
over the boxes with a numpy mask each made one rank's bisection take 0.51 s on 256 ranks and 1.7 s on
1 024 for 50 000 particles here, at the start of a run and at every rebalance; 0.05 and 0.10 s now
(``benchmarks/many_ranks.py``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def box_extents(x, box, nbox):
    """The extent (lo, hi), (nbox, dim) each, of the points of each box: ``box[i]`` is point i's box, or
    -1 for none; inf and -inf for a box without points."""
    dim = x.shape[1]
    lo = np.full((nbox, dim), np.inf)
    hi = np.full((nbox, dim), -np.inf)
    for i in range(x.shape[0]):
        b = box[i]
        if b < 0:
            continue
        for d in range(dim):
            v = x[i, d]
            if v < lo[b, d]:
                lo[b, d] = v
            if v > hi[b, d]:
                hi[b, d] = v
    return lo, hi


@njit(cache=True)
def box_histograms(x, w, box, axes, lo, hi, bins):
    """For each box b: ``np.histogram(x[box == b, axes[b]], bins, range=(lo[b], hi[b]),
    weights=w[box == b])[0]``, the same bins (numpy's edges and its corrections at them), all zeros where
    hi[b] <= lo[b]; (nbox, bins)."""
    nbox = lo.size
    hist = np.zeros((nbox, bins))
    edges = np.empty((nbox, bins + 1))
    for b in range(nbox):
        step = (hi[b] - lo[b]) / bins
        for k in range(bins):
            edges[b, k] = k * step + lo[b]
        edges[b, bins] = hi[b]
    for i in range(x.shape[0]):
        b = box[i]
        if b < 0 or not hi[b] > lo[b]:
            continue
        v = x[i, axes[b]]
        if v < lo[b] or v > hi[b]:
            continue
        k = int((v - lo[b]) / (hi[b] - lo[b]) * bins)
        if k == bins:
            k -= 1
        if v < edges[b, k]:
            k -= 1
        if k != bins - 1 and v >= edges[b, k + 1]:
            k += 1
        hist[b, k] += w[i]
    return hist
