"""Free-surface flags for the PPE Dirichlet rows (SPEC 5)."""

import numpy as np
from numba import njit, prange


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
