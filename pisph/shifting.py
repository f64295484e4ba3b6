"""Optional particle shifting: the Fickian form of Lind et al. (2012) with the velocity-scaled diffusion
coefficient of Skillen et al. (2013), D = A h |u| dt (SPEC 8). Off in paper-faithful mode."""

import numpy as np
from numba import njit, prange

from .kernel import offset, w, w_and_grad_factor

TENSILE_R, TENSILE_N = 0.2, 4  # Lind et al. 2012 (Manchester ISPH defaults); _shift squares twice
MAX_SHIFT = 0.1  # cap per step, in units of dx
#: the largest diffusion coefficient, in h^2: Lind et al.'s own A h^2 with A = 0.5. Above it the shift, an
#: explicit diffusion step of the particle concentration, amplifies a particle's offset instead of damping
#: it (A = 8 in the Taylor-Green case gave D = 2 h^2: a 1e-14 perturbation grew to 1e-3 in 15 steps; with
#: the cap to 6e-6 in 30 steps, and the vortex decays 2.1 % off exp(-2 nu k^2 t) instead of 2.4 %)
MAX_DIFFUSION = 0.5


@njit(parallel=True, cache=True)
def _shift(x, u, mass, rho, is_fs, rows, offsets, indices, h, wfac, dwfac, dx, coeff, dt, with_layer, dr_out,
           du_out):
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    w_dx_inv = 1.0 / w(dx, h_inv, wfac)
    vol = mass / rho
    for a in prange(rows.size):
        i = rows[a]
        gc = np.zeros(dim)
        gu = np.zeros((dim, dim))
        near = is_fs[i]
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            r_ij = offset(x, i, j)
            r2 = r_ij[0] * r_ij[0] + r_ij[1] * r_ij[1] + r_ij[2] * r_ij[2]
            if r2 >= r2max or r2 < 1e-24:
                continue
            near = near or (with_layer and is_fs[j])
            wv, f = w_and_grad_factor(np.sqrt(r2), h_inv, wfac, dwfac)
            vf = vol[j] * f
            ww = wv * w_dx_inv
            ww *= ww
            ten = 1.0 + TENSILE_R * ww * ww  # TENSILE_N = 4
            for d in range(dim):
                gc[d] += vf * ten * r_ij[d]
                for e in range(dim):
                    gu[d, e] += (u[j, d] - u[i, d]) * vf * r_ij[e]
        umag = 0.0
        for d in range(dim):
            umag += u[i, d] * u[i, d]
        dr = -min(coeff * h * np.sqrt(umag) * dt, MAX_DIFFUSION * h * h) * gc
        # keep only the tangential part at and (with_layer) next to the surface (normal -grad C): the
        # truncated support's grad C would otherwise push the layer under the surface down, against the
        # projection pushing it back, a standing w of ~g dt that the flume's free surface does not survive;
        # a splashing surface instead needs that layer's normal shift to stay ordered
        if near:
            nn = np.sqrt(np.sum(gc * gc))
            if nn > 0:
                nv = gc / nn
                dr -= np.sum(dr * nv) * nv
        mag = np.sqrt(np.sum(dr * dr))
        if mag > MAX_SHIFT * dx:
            dr *= MAX_SHIFT * dx / mag
        dr_out[i] = dr
        for d in range(dim):
            s = 0.0
            for e in range(dim):
                s += gu[d, e] * dr[e]
            du_out[i, d] = s


def shift(step, st, fs) -> None:
    """Move fluid/TWP particles by dr = -A h |u| dt grad C and correct u by dr . grad u (Xu et al. 2009)."""
    mv, off = step._moving_rows()
    dr = np.zeros((st.n, st.dim))
    du = np.zeros((st.n, st.dim))
    _shift(st.x, st.u, st.mass, st.rho, fs, mv, off, step.nl.indices, step.h, step.wfac, step.dwfac,
           step.dx, step.case.scheme.shifting_coefficient, st.dt,
           step.case.scheme.shifting_surface_layer == "neighbours", dr, du)
    st.x[mv] += dr[mv]
    st.u[mv] += du[mv]
