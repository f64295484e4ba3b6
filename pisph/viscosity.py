"""SPS / Smagorinsky eddy viscosity (Wang et al. 2018 eqs. (3)-(5); Gotoh et al. 2001)."""

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def sps_stress(grad_u, rho, rows, cs_dx2, tau_out, nut_out):
    """tau_i = rho_i 2 nu_t (S_i - tr(S_i)/d I), nu_t = (Cs dx)^2 |S|, |S| = sqrt(2 S:S) (eqs. (3)-(5)).
    The trace part (k of eq. (3)) is absorbed into P (paper, after eq. (8))."""
    dim = grad_u.shape[1]
    for a in prange(rows.size):
        i = rows[a]
        s = 0.5 * (grad_u[i] + grad_u[i].T)
        ss = 0.0
        tr = 0.0
        for p in range(dim):
            tr += s[p, p]
            for q in range(dim):
                ss += s[p, q] * s[p, q]
        nut = cs_dx2 * np.sqrt(2.0 * ss)
        nut_out[i] = nut
        for p in range(dim):
            for q in range(dim):
                tau_out[i, p, q] = 2.0 * rho[i] * nut * (s[p, q] - (tr / dim if p == q else 0.0))
