"""No-penetration guard: a moving particle may not come closer to a wall than half a spacing along the
wall particle's normal (numba)."""

import numpy as np
from numba import njit, prange

#: the closest a fluid particle may come to a wall particle along its normal, in dx: a wall particle sits
#: on the boundary and the fluid's own particles start half a spacing off it
MIN_GAP = 0.5


@njit(parallel=True, cache=True)
def keep_out(x, u, normal, kind, rows, offsets, indices, dx, moved):
    """For each row i, every wall/bed neighbour j whose footprint (0.8 dx about j, across its
    normal n_j) covers i and with (x_i - x_j).n_j < MIN_GAP dx pushes i back out to MIN_GAP dx along n_j
    and removes the velocity into the wall. The pressure keeps the fluid out in a resolved flow; this
    only catches what it does not (a jet into the foot of a pile, a particle squeezed through a gap of the
    wall lattice), which otherwise is lost inside the dummy layers or leaves the domain. ``moved[i]`` is
    the distance it was moved."""
    dim = x.shape[1]
    gap = MIN_GAP * dx
    for a in prange(rows.size):
        i = rows[a]
        shift = np.zeros(dim)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] != 2 and kind[j] != 4:  # WALL, BED
                continue
            nn = 0.0
            for d in range(dim):
                nn += normal[j, d] * normal[j, d]
            if nn < 0.25:
                continue
            dn = 0.0
            for d in range(dim):
                dn += (x[i, d] + shift[d] - x[j, d]) * normal[j, d]
            if dn >= gap or dn < -2.0 * dx:
                continue
            lat = 0.0
            for d in range(dim):
                t = x[i, d] + shift[d] - x[j, d] - dn * normal[j, d]
                lat += t * t
            if lat > 0.64 * dx * dx:  # 0.8 dx: every point over a square lattice (0.71 dx) and its seams
                continue
            for d in range(dim):
                shift[d] += (gap - dn) * normal[j, d]
            un = 0.0
            for d in range(dim):
                un += u[i, d] * normal[j, d]
            if un < 0.0:
                for d in range(dim):
                    u[i, d] -= un * normal[j, d]
        s = 0.0
        for d in range(dim):
            x[i, d] += shift[d]
            s += shift[d] * shift[d]
        moved[i] = np.sqrt(s)
