"""decomposition.rcb: the bisection's passes over every box at once, against numpy box by box."""

from __future__ import annotations

import numpy as np

from decomposition.rcb import box_extents, box_histograms


def test_box_histograms_are_numpys_box_by_box():
    rng = np.random.default_rng(7)
    n, nbox, bins = 5000, 6, 16
    x = rng.random((n, 3))
    w = rng.random(n) + 0.5
    box = rng.integers(-1, nbox, n)
    axes = rng.integers(0, 3, nbox)
    lo = rng.uniform(0.0, 0.3, nbox)
    hi = lo + rng.uniform(0.2, 0.7, nbox)
    hi[4] = lo[4]  # an empty range: no histogram, as the bisection skips it
    # points exactly on the bin edges, where (v - lo) / (hi - lo) * bins can round to the wrong bin and
    # numpy corrects the index against its edges
    for b in (0, 1, 2, 3, 5):
        on = np.flatnonzero(box == b)[:2 * (bins + 1)]
        x[on, axes[b]] = np.tile(np.linspace(lo[b], hi[b], bins + 1), 2)[: on.size]
    got = box_histograms(x, w, box, axes, lo, hi, bins)
    for b in range(nbox):
        sel = box == b
        want = np.zeros(bins) if hi[b] <= lo[b] else \
            np.histogram(x[sel, axes[b]], bins=bins, range=(lo[b], hi[b]), weights=w[sel])[0]
        np.testing.assert_allclose(got[b], want, rtol=1e-12, atol=0)


def test_box_extents_are_each_boxs_min_and_max():
    rng = np.random.default_rng(8)
    x = rng.normal(size=(3000, 2))
    box = rng.integers(-1, 4, 3000)
    box[box == 2] = -1  # a box without points
    lo, hi = box_extents(x, box, 4)
    for b in (0, 1, 3):
        np.testing.assert_array_equal(lo[b], x[box == b].min(axis=0))
        np.testing.assert_array_equal(hi[b], x[box == b].max(axis=0))
    assert np.all(lo[2] == np.inf) and np.all(hi[2] == -np.inf)
