"""Shepard-normalised SPH interpolation of snapshot fields at arbitrary points,
sum_j V_j f_j W(x - x_j) / sum_j V_j W(x - x_j), water particles only, over the solver's own cell-list
neighbour search (the points as rows, the particles as candidates; numba)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import kinds, neighbours
from ..io.probes import cubic_f as _cubic


@njit(parallel=True, cache=True)
def _shepard(x, vol, fields, rows, offsets, indices, h, out, wsum):
    """Row a of the neighbour list is the point x[rows[a]]; its neighbours are the particles."""
    for a in prange(rows.size):
        i = rows[a]
        acc = np.zeros(fields.shape[1])
        s = 0.0
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            r2 = 0.0
            for d in range(x.shape[1]):
                t = x[i, d] - x[j, d]
                r2 += t * t
            wv = vol[j] * _cubic(math.sqrt(r2) / h)
            s += wv
            for f in range(fields.shape[1]):
                acc[f] += wv * fields[j, f]
        wsum[a] = s
        if s > 0.0:
            for f in range(fields.shape[1]):
                out[a, f] = acc[f] / s


def water(snap: dict) -> np.ndarray:
    """Mask of the particles that carry the flow: fluid, TWP and the buffers."""
    return kinds.mask(snap["kind"], kinds.MOVING + kinds.BUFFERS)


def shepard(x: np.ndarray, vol: np.ndarray, fields: np.ndarray, points: np.ndarray, h: float,
            min_weight: float = 0.3) -> np.ndarray:
    """``fields`` (n, k) of the particles at ``x`` interpolated at ``points`` (m, dim) -> (m, k); NaN where
    the kernel sum of the volumes is below ``min_weight`` of a full support (outside the water)."""
    dim = x.shape[1]
    points = np.ascontiguousarray(points, float).reshape(-1, dim)
    if x.shape[0] == 0:
        return np.full((points.shape[0], fields.shape[1]), np.nan)
    n, m = x.shape[0], points.shape[0]
    both = np.vstack([np.asarray(x, float), points])  # the points are the rows, the particles candidates
    nl = neighbours.build(both, np.arange(n, n + m), np.arange(n), 2.0 * h)
    out = np.full((m, fields.shape[1]), np.nan)
    wsum = np.zeros(m)
    _shepard(both, np.ascontiguousarray(vol, float), np.ascontiguousarray(fields, float), nl.query,
             nl.offsets, nl.indices, float(h), out, wsum)
    # a full support of the normalised-free kernel sums to h^dim / sigma_d per unit volume
    full = h**dim / (10.0 / (7.0 * math.pi) if dim == 2 else 1.0 / math.pi)
    out[wsum < min_weight * full] = np.nan
    return out
