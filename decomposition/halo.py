"""Which owned particles each rank needs as ghosts: a rank's halo box is the extent of its particles widened
by the halo, and a ghost is one of this rank's particles (shifted by a periodic image or not) inside it.

Only the (image, rank) pairs whose halo box meets this rank's own extent are tested, and each test is one
numba pass: the number of pairs a rank tests is its number of neighbours in the bisection (26 for a box
inside a regular 3D split), not the number of ranks. Testing every rank with numpy cost about 3 ms per
rank for 50 000 particles here, 0.19 s a rebuild on 64 ranks (``benchmarks/many_ranks.py``).
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

from .rcb import box_extents


@njit(cache=True)
def _inside(x, shift, lo, hi, axes, out):
    """Indices i (ascending) with lo < x_i + shift < hi on every axis, into ``out``; their number. The axes
    are tested in the order ``axes``, the box's narrowest across this rank's extent first, so that most
    particles fail at the first test."""
    m = 0
    for i in range(x.shape[0]):
        ok = True
        for d in axes:
            y = x[i, d] + shift[d]
            if not (y > lo[d] and y < hi[d]):
                ok = False
                break
        if ok:
            out[m] = i
            m += 1
    return m


def extent(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower corner, upper corner) of the points in one numba pass (numpy's min and max along axis 0 of an
    (n, 3) array took a few ms each for 50 000 points here); inf and -inf for none."""
    lo, hi = box_extents(x, np.zeros(x.shape[0], np.int64), 1)
    return lo[0], hi[0]


def image_shifts(periodic: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The periodic images' shifts (0 and +-L on each periodic axis), the unshifted first, (k, dim)."""
    per_axis = [(0.0, -1.0, 1.0) if periodic[ax] else (0.0,) for ax in range(periodic.size)]
    return np.array(list(itertools.product(*per_axis))) * length


def halo_sends(x: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray, rank: int,
               shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What this rank sends as ghosts: destination rank, particle index and shift of each copy, ordered by
    destination, then image (in ``shifts`` order), then index. ``box_lo``/``box_hi`` (ranks, dim): every
    rank's halo box (an empty rank's is empty: lo = inf, hi = -inf). A rank's own particles go to itself
    only as periodic images."""
    n, dim = x.shape
    dest, idx, shift = [], [], []
    if n:
        ext_lo, ext_hi = extent(x)
        span = np.maximum(ext_hi - ext_lo, 1e-300)
        out = np.empty(n, np.int64)
        for k, s in enumerate(shifts):
            meets = np.all(ext_hi + s > box_lo, axis=1) & np.all(ext_lo + s < box_hi, axis=1)
            if k == 0:  # shifts[0] is no shift at all: no ghost of one's own particles
                meets[rank] = False
            for r in np.flatnonzero(meets):
                covered = (np.minimum(box_hi[r], ext_hi + s) - np.maximum(box_lo[r], ext_lo + s)) / span
                m = _inside(x, s, box_lo[r], box_hi[r], np.argsort(covered), out)
                dest.append(np.full(m, r, np.int64))
                idx.append(out[:m].copy())
                shift.append(np.broadcast_to(s, (m, dim)))
    if not dest:
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, dim))
    dest_all = np.concatenate(dest)
    order = np.argsort(dest_all, kind="stable")
    return dest_all[order], np.concatenate(idx)[order], np.concatenate(shift)[order]
