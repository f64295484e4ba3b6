"""Free-surface flags for the PPE Dirichlet rows (SPEC 5)."""

import numpy as np
from numba import njit, prange

from .kernel import lattice_distances


def flags(method: str, threshold: float, rows: np.ndarray, rho: np.ndarray, rho0: np.ndarray,
          divr: np.ndarray, n: int) -> np.ndarray:
    """``density``: rho*_i < threshold rho0_i (Wang et al. 2018 sec. 2.3, threshold 0.9);
    ``div_r``: div r_i < threshold (Lee et al. 2008)."""
    fs = np.zeros(n, bool)
    if method == "density":
        fs[rows] = rho[rows] < threshold * rho0[rows]
    elif method == "div_r":
        fs[rows] = divr[rows] < threshold
    else:
        raise ValueError(f"unknown free-surface method {method!r}; allowed: density, div_r")
    return fs


#: a fluid particle with fewer than this share of a full lattice's support particles is free surface,
#: whatever its density: 14 of 21 in 2D, 39 of 57 in 3D. Below a flat surface the top layer keeps 13 of 21
#: (2D) and 39 of 57 (3D), the next one 18 and 52, so the guard reaches no deeper than the density
#: criterion there; it takes droplets and sheets a particle or two thick (``sparse_supports``)
SPARSE_SUPPORT = 0.7


def min_support(dim: int, h_factor: float) -> int:
    """The least number of particles within 2h (the particle itself included) of an interior particle."""
    return int(SPARSE_SUPPORT * lattice_support(dim, h_factor))


def lattice_support(dim: int, h_factor: float) -> int:
    """Particles of a full lattice within the support 2h of one of them, itself included (21 in 2D and
    57 in 3D at h = 1.2 dx)."""
    return int(np.count_nonzero(lattice_distances(dim) < 2.0 * h_factor))


def sparse_supports(kind, rows, support, min_count, out):
    """Flag the fluid rows with fewer than ``min_count`` particles within 2h, themselves included (a
    droplet, a thin sheet), as free surface; ``support`` is that count per particle, which the density
    pass at r* makes (``operators.density_rate``'s ``support_out``). A few particles packed tight can
    pass the density criterion: three a fifth of h apart sum to more than 0.9 rho0 in 2D. Such a row is an
    unknown tied to Dirichlet neighbours only, or nearly, and takes P = b_i / sum_j a_ij from a source that
    the truncated support makes up: in the dam break at dx = 0.01 m a droplet of three particles (its
    correction matrix amplifying gradients twentyfold, |det M| just above DET_MIN) solved to 4e20 Pa at
    t = 0.78 s, and a particle at 0.9009 rho0 in the surge's two-particle tip, 13 particles in its
    support, to 1.2e5 Pa at t = 0.55 s. A pass over the pairs of its own cost 5-7 ms of a 200 ms step on
    the 58k tank (one core); the density pass counts them anyway."""
    water = kind[rows] <= 1  # FLUID, TURBID
    out[rows[water & (support[rows] < min_count)]] = True


@njit(parallel=True, cache=True)
def waterline_walls(x, u, kind, is_fs, g, rows, offsets, indices, h, out):
    """Flag wall particles at or above the local free surface: a free-surface fluid neighbour not higher
    than the wall particle (along -g), and not moving towards it, means the wall is at the waterline,
    where P = 0. Without this a waterline wall particle solves a PPE row that averages the pressures
    below it and pushes the corner fluid away from the wall. A jet hitting the wall keeps it an unknown."""
    dim = x.shape[1]
    r2max = 4.0 * h * h
    for a in prange(rows.size):
        i = rows[a]
        if kind[i] != 2 and kind[i] != 4:  # WALL, BED
            continue
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] > 1 or not is_fs[j]:
                continue
            r2 = 0.0
            up = 0.0  # height of j above i, along -g
            approach = 0.0
            for d in range(dim):
                t = x[j, d] - x[i, d]
                r2 += t * t
                up -= g[d] * t
                approach -= u[j, d] * t
            if r2 < r2max and up <= 1e-9 * h and approach <= 0.0:
                out[i] = True
                break
