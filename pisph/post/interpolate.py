"""Shepard-normalised SPH interpolation of snapshot fields at arbitrary points, over a cell list
(numba): sum_j V_j f_j W(x - x_j) / sum_j V_j W(x - x_j), water particles only."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import kinds
from ..io.probes import cubic_f as _cubic


@njit(cache=True)
def _bin(cells, ncell):
    key = (cells[:, 2] * ncell[1] + cells[:, 1]) * ncell[0] + cells[:, 0]
    order = np.argsort(key)
    start = np.zeros(ncell[0] * ncell[1] * ncell[2] + 1, np.int64)
    for k in key:
        start[k + 1] += 1
    for c in range(start.size - 1):
        start[c + 1] += start[c]
    return start, order


@njit(parallel=True, cache=True)
def _shepard(x, vol, fields, points, h, origin, ncell, start, order):
    m, dim, nf = points.shape[0], x.shape[1], fields.shape[1]
    out = np.full((m, nf), np.nan)
    wsum = np.zeros(m)
    inv = 1.0 / (2.0 * h)
    for i in prange(m):
        c = np.zeros(3, np.int64)
        for d in range(dim):
            c[d] = int(math.floor((points[i, d] - origin[d]) * inv))
        acc = np.zeros(nf)
        s = 0.0
        for dz in range(-1, 2) if dim == 3 else range(0, 1):
            for dy in range(-1, 2):
                for dxc in range(-1, 2):
                    cx, cy, cz = c[0] + dxc, c[1] + dy, c[2] + dz
                    if cx < 0 or cy < 0 or cz < 0 or cx >= ncell[0] or cy >= ncell[1] or cz >= ncell[2]:
                        continue
                    key = (cz * ncell[1] + cy) * ncell[0] + cx
                    for b in range(start[key], start[key + 1]):
                        j = order[b]
                        r2 = 0.0
                        for d in range(dim):
                            t = points[i, d] - x[j, d]
                            r2 += t * t
                        q = math.sqrt(r2) / h
                        if q >= 2.0:
                            continue
                        w = vol[j] * _cubic(q)
                        s += w
                        for f in range(nf):
                            acc[f] += w * fields[j, f]
        wsum[i] = s
        if s > 0.0:
            for f in range(nf):
                out[i, f] = acc[f] / s
    return out, wsum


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
    origin = x.min(axis=0) - 2 * h
    cells = np.zeros((x.shape[0], 3), np.int64)
    cells[:, :dim] = np.floor((x - origin) / (2 * h)).astype(np.int64)
    ncell = np.ones(3, np.int64)
    ncell[:dim] = cells[:, :dim].max(axis=0) + 1
    start, order = _bin(cells, ncell)
    out, wsum = _shepard(np.ascontiguousarray(x, float), np.ascontiguousarray(vol, float),
                         np.ascontiguousarray(fields, float), points, float(h), origin, ncell, start, order)
    # a full support of the normalised-free kernel sums to h^dim / sigma_d per unit volume
    full = h**dim / (10.0 / (7.0 * math.pi) if dim == 2 else 1.0 / math.pi)
    out[wsum < min_weight * full] = np.nan
    return out
