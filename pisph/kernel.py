"""Cubic B-spline kernel (Monaghan 1992), h = 1.2 dx in the paper (SPEC.md section 1).

Numba-inlined scalar functions take precomputed prefactors so pair loops do no divisions by h^d:
``wfac = sigma_d / h^d`` and ``dwfac = sigma_d / h^(d+1)``.
"""

import math

import numpy as np
from numba import njit

SIGMA = {1: 2.0 / 3.0, 2: 10.0 / (7.0 * math.pi), 3: 1.0 / math.pi}


def factors(dim: int, h: float) -> tuple[float, float]:
    s = SIGMA[dim]
    return s / h**dim, s / h ** (dim + 1)


@njit(inline="always", cache=True)
def w(r, h_inv, wfac):
    """W(r, h) = sigma_d / h^d f(q)."""
    q = r * h_inv
    if q < 1.0:
        return wfac * (1.0 - 1.5 * q * q + 0.75 * q * q * q)
    if q < 2.0:
        t = 2.0 - q
        return wfac * 0.25 * t * t * t
    return 0.0


@njit(inline="always", cache=True)
def dwdr(r, h_inv, dwfac):
    """dW/dr = sigma_d / h^(d+1) f'(q)  (<= 0)."""
    q = r * h_inv
    if q < 1.0:
        return dwfac * (-3.0 * q + 2.25 * q * q)
    if q < 2.0:
        t = 2.0 - q
        return -dwfac * 0.75 * t * t
    return 0.0


@njit(cache=True)
def w_array(r, h, dim):
    wfac = (2.0 / 3.0, 10.0 / (7.0 * math.pi), 1.0 / math.pi)[dim - 1] / h**dim
    out = np.empty_like(r)
    for k in range(r.size):
        out[k] = w(r[k], 1.0 / h, wfac)
    return out


@njit(cache=True)
def dwdr_array(r, h, dim):
    dwfac = (2.0 / 3.0, 10.0 / (7.0 * math.pi), 1.0 / math.pi)[dim - 1] / h ** (dim + 1)
    out = np.empty_like(r)
    for k in range(r.size):
        out[k] = dwdr(r[k], 1.0 / h, dwfac)
    return out


@njit(inline="always", cache=True)
def dist2(x, i, j):
    """|r_i - r_j|^2."""
    s = 0.0
    for d in range(x.shape[1]):
        t = x[i, d] - x[j, d]
        s += t * t
    return s
