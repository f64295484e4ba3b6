"""SPS / Smagorinsky eddy viscosity (Wang et al. 2018 eqs. (3)-(5); Gotoh et al. 2001)."""

import numpy as np
from numba import njit, prange

KAPPA = 0.4  # von Karman constant, the paper's value


@njit(parallel=True, cache=True)
def sps_stress(grad_u, rho, rows, l2, tau_out, nut_out):
    """tau_i = rho_i 2 nu_t (S_i - tr(S_i)/d I), nu_t = l_i^2 |S|, |S| = sqrt(2 S:S) (eqs. (3)-(5)), with
    l = Cs dx (the paper's SPS) or Prandtl's mixing length (``mixing_length2``). The trace part (k of
    eq. (3)) is absorbed into P (paper, after eq. (8))."""
    dim = grad_u.shape[1]
    for a in prange(rows.size):
        i = rows[a]
        ss = 0.0
        tr = 0.0
        for p in range(dim):
            tr += grad_u[i, p, p]
            for q in range(dim):
                s_pq = 0.5 * (grad_u[i, p, q] + grad_u[i, q, p])
                ss += s_pq * s_pq
        nut = l2[i] * np.sqrt(2.0 * ss)
        nut_out[i] = nut
        c = 2.0 * rho[i] * nut
        for p in range(dim):
            for q in range(dim):
                s_pq = 0.5 * (grad_u[i, p, q] + grad_u[i, q, p])
                tau_out[i, p, q] = c * (s_pq - (tr / dim if p == q else 0.0))


def mixing_length2(z: np.ndarray, depth: float) -> np.ndarray:
    """l^2 of Prandtl's mixing length over a bed at z = 0, l = kappa z sqrt(1 - z/H): with the stress of a
    channel driven by g_x = u*^2 / H, tau = rho u*^2 (1 - z/H) = rho l^2 (du/dz)^2 gives du/dz = u*/(kappa z),
    the log law over the whole depth."""
    zz = np.clip(z, 0.0, depth)
    return (KAPPA * zz) ** 2 * (1.0 - zz / depth)
