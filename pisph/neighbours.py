"""Cell-linked list -> CSR neighbour list (numba).

One list, built with a radius of 2h plus a skin, serves every pair loop until some particle has moved
more than half the skin since the build (Verlet list). Pair loops test r < 2h themselves, since the
kernel vanishes there anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange


@dataclass
class NeighbourList:
    query: np.ndarray  # particle indices whose neighbours are listed (rows)
    offsets: np.ndarray  # CSR row pointer, len(query) + 1
    indices: np.ndarray  # neighbour particle indices (self included)
    radius: float
    x_built: np.ndarray  # positions of all particles at build time
    cell_key: np.ndarray  # cell of every particle; rows list neighbours in (cell, index) order

    @property
    def n_pairs(self) -> int:
        return int(self.offsets[-1])


@njit(cache=True)
def _cell_coords(x, origin, inv_cell):
    """Integer cell of every particle on the grid anchored at ``origin`` (global, rank-independent)."""
    n, dim = x.shape
    c = np.zeros((n, 3), np.int64)
    for i in range(n):
        for d in range(dim):
            c[i, d] = int(np.floor((x[i, d] - origin[d]) * inv_cell))
    return c


@njit(cache=True)
def _bin(cc, ncell, candidates, tie):
    """Members of each cell in (cell, tie) order: with ``tie`` = global id, every rank count lists a
    particle's neighbours in the same order, so the pair sums round alike."""
    ntot = ncell[0] * ncell[1] * ncell[2]
    key = np.empty(candidates.size, np.int64)
    tmax = 1
    for a in range(candidates.size):
        tmax = max(tmax, tie[candidates[a]] + 1)
    for a in range(candidates.size):
        i = candidates[a]
        key[a] = (cc[i, 2] * ncell[1] + cc[i, 1]) * ncell[0] + cc[i, 0]
    order = np.argsort(key * tmax + tie[candidates], kind="mergesort")
    start = np.zeros(ntot + 1, np.int64)
    for a in range(candidates.size):
        start[key[a] + 1] += 1
    for k in range(ntot):
        start[k + 1] += start[k]
    return start, candidates[order]


@njit(parallel=True, cache=True)
def _search(x, query, cc, ncell, start, members, r2max, offsets, indices, count_only):
    dim = x.shape[1]
    zr = 1 if dim == 3 else 0
    for a in prange(query.size):
        i = query[a]
        cnt = 0
        pos = 0 if count_only else offsets[a]
        for dz in range(-zr, zr + 1):
            cz = cc[i, 2] + dz
            if cz < 0 or cz >= ncell[2]:
                continue
            for dy in range(-1, 2):
                cy = cc[i, 1] + dy
                if cy < 0 or cy >= ncell[1]:
                    continue
                for dx in range(-1, 2):
                    cx = cc[i, 0] + dx
                    if cx < 0 or cx >= ncell[0]:
                        continue
                    key = (cz * ncell[1] + cy) * ncell[0] + cx
                    for b in range(start[key], start[key + 1]):
                        j = members[b]
                        r2 = 0.0
                        for d in range(dim):
                            t = x[i, d] - x[j, d]
                            r2 += t * t
                        if r2 < r2max:
                            if not count_only:
                                indices[pos + cnt] = j
                            cnt += 1
        if count_only:
            offsets[a + 1] = cnt


def build(x: np.ndarray, query: np.ndarray, candidates: np.ndarray, radius: float,
          origin: np.ndarray | None = None, tie: np.ndarray | None = None) -> NeighbourList:
    """Neighbours within ``radius`` of each ``query`` particle among ``candidates`` (indices into x).
    Cells of side ``radius`` on a grid anchored at ``origin`` (default: the candidates' lower corner);
    within a cell, neighbours come in ``tie`` order (default: index). With a global origin and ``tie`` =
    global ids the lists do not depend on how particles are split among ranks."""
    dim = x.shape[1]
    query = np.ascontiguousarray(query, np.int64)
    candidates = np.ascontiguousarray(candidates, np.int64)
    if origin is None:
        origin = x[candidates].min(axis=0) if candidates.size else np.zeros(dim)
    if tie is None:
        tie = np.arange(x.shape[0], dtype=np.int64)
    cc = _cell_coords(x, np.ascontiguousarray(origin, np.float64), 1.0 / radius)
    in_use = np.zeros(x.shape[0], np.bool_)  # the union of rows and candidates, without a sort
    in_use[query] = True
    in_use[candidates] = True
    used = np.flatnonzero(in_use)
    c0 = cc[used].min(axis=0) if used.size else np.zeros(3, np.int64)
    cc -= c0  # local cell numbers; the relative layout, hence the visiting order, is global
    ncell = (cc[used].max(axis=0) + 1) if used.size else np.ones(3, np.int64)
    cc = np.clip(cc, 0, ncell - 1)  # particles outside rows and candidates are never visited
    ncell = np.ascontiguousarray(ncell, np.int64)
    start, members = _bin(cc, ncell, candidates, np.ascontiguousarray(tie, np.int64))
    offsets = np.zeros(query.size + 1, np.int64)
    _search(x, query, cc, ncell, start, members, radius * radius, offsets, np.empty(0, np.int32), True)
    np.cumsum(offsets, out=offsets)
    # int32: the list is the largest array of a step (~80 entries a particle in 3D), and a rank's
    # particle indices stay far below 2^31
    indices = np.empty(offsets[-1], np.int32)
    _search(x, query, cc, ncell, start, members, radius * radius, offsets, indices, False)
    key = (cc[:, 2] * ncell[1] + cc[:, 1]) * ncell[0] + cc[:, 0]
    return NeighbourList(query, offsets, indices, radius, x.copy(), key)


@njit(parallel=True, cache=True)
def _max_disp2(x, x0):
    n, dim = x0.shape
    out = np.zeros(n)
    for i in prange(n):
        s = 0.0
        for d in range(dim):
            t = x[i, d] - x0[i, d]
            s += t * t
        out[i] = s
    return out.max() if n else 0.0


def max_displacement(nl: NeighbourList, x: np.ndarray) -> float:
    """Largest distance any particle moved since the list was built."""
    if x.shape != nl.x_built.shape:
        return np.inf
    return float(np.sqrt(_max_disp2(x, nl.x_built)))
