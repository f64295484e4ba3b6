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


#: floating-point licence of the pair loops: reciprocals, fused multiply-adds, reassociated sums and
#: signed zeros, but not "no NaN / no inf", so a NaN still propagates to the run's finiteness guard
FASTMATH = {"arcp", "contract", "reassoc", "nsz"}


# The cubic spline as one expression over the whole support, f(q) = (2-q)_+^3 / 4 - (1-q)_+^3 with
# (a)_+ = max(a, 0), rather than a branch on q < 1 and q < 2: a pair loop then needs no branch at all (the
# pairs of the Verlet skin give exactly 0), which LLVM needs to vectorise it. A loop that also gathers the
# neighbours' data stays scalar on numba 0.68 (one sqrt and one division at a time), so the hot loops
# gather a row's pairs first and sum them in a loop of their own (``operators.task_buffers``).
@njit(inline="always", cache=True)
def _spline(r, h_inv):
    q = r * h_inv
    return max(2.0 - q, 0.0), max(1.0 - q, 0.0)


@njit(inline="always", cache=True)
def w(r, h_inv, wfac):
    """W(r, h) = sigma_d / h^d f(q)."""
    t, s = _spline(r, h_inv)
    return wfac * (0.25 * t * t * t - s * s * s)


@njit(inline="always", cache=True)
def dwdr(r, h_inv, dwfac):
    """dW/dr = sigma_d / h^(d+1) f'(q)  (<= 0)."""
    t, s = _spline(r, h_inv)
    return dwfac * (3.0 * s * s - 0.75 * t * t)


@njit(inline="always", cache=True)
def grad_factor(r, h_inv, dwfac):
    """F(r) = W'(r) / r, so that grad_i W_ij = F r_ij; 0 for r = 0 (the self-pair, whose r_ij is 0)."""
    return dwdr(r, h_inv, dwfac) / max(r, 1e-300)


@njit(inline="always", cache=True)
def w_and_grad_factor(r, h_inv, wfac, dwfac):
    """(W(r), W'(r) / r): inlined, the two share one evaluation of the spline's terms."""
    return w(r, h_inv, wfac), grad_factor(r, h_inv, dwfac)


def lattice_distances(dim: int) -> np.ndarray:
    """Distances, in spacings, from one point of a full lattice to every point within 3 spacings of it
    along each axis (itself included): the support of h = 1.2 dx and more."""
    r = np.arange(-3, 4)
    pts = np.stack(np.meshgrid(*([r] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
    return np.linalg.norm(pts, axis=1).astype(float)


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
def offset(x, i, j):
    """r_i - r_j as three scalars (the third 0 in 2D): pair loops unroll on it instead of looping on dim."""
    d2 = x[i, 2] - x[j, 2] if x.shape[1] == 3 else 0.0
    return x[i, 0] - x[j, 0], x[i, 1] - x[j, 1], d2


@njit(inline="always", cache=True)
def outer_acc(g, e0, e1, e2, d0, d1, d2):
    """g + e (x) d for a 3 x 3 sum g held row by row in a 9-tuple: gradient sums stay in registers, with
    no array per particle (in 2D the third entries are 0 and stay 0)."""
    return (g[0] + e0 * d0, g[1] + e0 * d1, g[2] + e0 * d2,
            g[3] + e1 * d0, g[4] + e1 * d1, g[5] + e1 * d2,
            g[6] + e2 * d0, g[7] + e2 * d1, g[8] + e2 * d2)


@njit(inline="always", cache=True)
def dist2(x, i, j):
    """|r_i - r_j|^2."""
    s = 0.0
    for d in range(x.shape[1]):
        t = x[i, d] - x[j, d]
        s += t * t
    return s
