"""Optional particle shifting: the Fickian form of Lind et al. (2012) with the velocity-scaled diffusion
coefficient of Skillen et al. (2013), D = A h |u| dt (SPEC 8). Off in paper-faithful mode."""

import numpy as np
from numba import njit, prange

from .kernel import FASTMATH, outer_acc, w, w_and_grad_factor
from .operators import ROWS_PER_TASK, task_buffers, volumes

TENSILE_R, TENSILE_N = 0.2, 4  # Lind et al. 2012 (Manchester ISPH defaults)
MAX_SHIFT = 0.1  # cap per step, in units of dx
#: the largest diffusion coefficient, in h^2: Lind et al.'s own A h^2 with A = 0.5. Above it the shift, an
#: explicit diffusion step of the particle concentration, amplifies a particle's offset instead of damping
#: it (A = 8 in the Taylor-Green case gave D = 2 h^2: a 1e-14 perturbation grew to 1e-3 in 15 steps; with
#: the cap to 6e-6 in 30 steps, and the vortex decays 2.1 % off exp(-2 nu k^2 t) instead of 2.4 %)
MAX_DIFFUSION = 0.5


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def _shift(x, u, mass, rho, is_fs, rows, offsets, indices, h, wfac, dwfac, dx, coeff, dt, with_layer,
           freeze_surface, dr_out, du_out):
    """dr and du of every row (see ``shift``). At and (``with_layer``) next to the free surface only the
    tangential part is kept, or nothing with ``freeze_surface`` (the packing before t = 0: the level must
    not move)."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    w_dx_inv = 1.0 / w(dx, h_inv, wfac)
    vol = volumes(mass, rho)
    surface = is_fs.astype(np.float64) if with_layer else np.zeros(x.shape[0])
    three = dim == 3
    buf, n_tasks = task_buffers(rows.size, offsets, 9)
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, rows.size)):
            i = rows[a]
            lo = offsets[a]
            n_pairs = offsets[a + 1] - lo
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if three else 0.0
            for k in range(n_pairs):  # gathered, then summed (``operators.task_buffers``)
                j = np.uint64(indices[lo + k])
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2] if three else 0.0
                buf[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
                buf[task, 1, k] = d0
                buf[task, 2, k] = d1
                buf[task, 3, k] = d2
                buf[task, 4, k] = vol[j]
                buf[task, 5, k] = surface[j]
                buf[task, 6, k] = u[j, 0] - u[i, 0]
                buf[task, 7, k] = u[j, 1] - u[i, 1]
                buf[task, 8, k] = u[j, 2] - u[i, 2] if three else 0.0
            # grad C in scalars, grad u in a register tuple (no arrays per particle); their third row and
            # column stay 0 in 2D. No branch in the pair loop (see ``kernel``): the self-pair and the
            # skin's pairs add exactly 0 (F = 0 at r = 0 and beyond 2h), and surface neighbours are counted
            c0 = c1 = c2 = 0.0
            m0 = m1 = m2 = 0.0  # the plain grad C = sum_j V_j grad_i W_ij, along the surface normal
            g = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # grad u, row by row
            n_surface = 0.0
            for k in range(n_pairs):
                r2 = buf[task, 0, k]
                d0 = buf[task, 1, k]
                d1 = buf[task, 2, k]
                d2 = buf[task, 3, k]
                n_surface += buf[task, 5, k] * (r2 < r2max)
                wv, f = w_and_grad_factor(np.sqrt(r2), h_inv, wfac, dwfac)
                vf = buf[task, 4, k] * f
                cv = vf * (1.0 + TENSILE_R * (wv * w_dx_inv) ** TENSILE_N)  # integer power: multiplications
                c0 += cv * d0
                c1 += cv * d1
                c2 += cv * d2
                m0 += vf * d0
                m1 += vf * d1
                m2 += vf * d2
                g = outer_acc(g, buf[task, 6, k] * vf, buf[task, 7, k] * vf, buf[task, 8, k] * vf, d0, d1, d2)
            umag = u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + (u[i, 2] * u[i, 2] if dim == 3 else 0.0)
            scale = -min(coeff * h * np.sqrt(umag) * dt, MAX_DIFFUSION * h * h)
            r0, r1, r2_ = scale * c0, scale * c1, scale * c2
            # keep only the tangential part at and (with_layer) next to the surface: the truncated support's
            # grad C would otherwise push the layer under the surface down, against the projection pushing it
            # back, a standing w of ~g dt that the flume's free surface does not survive; a splashing surface
            # instead needs that layer's normal shift to stay ordered. The normal is the plain kernel sum's
            # gradient, not the tensile-weighted one the shift lies along: projected off its own direction the
            # shift would leave nothing, and the surface would never shift at all (SPEC 8 as written)
            near = is_fs[i] or n_surface > 0.0
            if near and freeze_surface:
                r0 = r1 = r2_ = 0.0
            elif near:
                nn = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
                if nn > 0:
                    n0, n1, n2 = m0 / nn, m1 / nn, m2 / nn
                    along = r0 * n0 + r1 * n1 + r2_ * n2
                    r0, r1, r2_ = r0 - along * n0, r1 - along * n1, r2_ - along * n2
            mag = np.sqrt(r0 * r0 + r1 * r1 + r2_ * r2_)
            if mag > MAX_SHIFT * dx:
                cap = MAX_SHIFT * dx / mag
                r0, r1, r2_ = r0 * cap, r1 * cap, r2_ * cap
            dr_out[i, 0] = r0
            dr_out[i, 1] = r1
            du_out[i, 0] = g[0] * r0 + g[1] * r1 + g[2] * r2_
            du_out[i, 1] = g[3] * r0 + g[4] * r1 + g[5] * r2_
            if dim == 3:
                dr_out[i, 2] = r2_
                du_out[i, 2] = g[6] * r0 + g[7] * r1 + g[8] * r2_


def shift(step, st, fs) -> None:
    """Move fluid/TWP particles by dr = -A h |u| dt grad C and correct u by dr . grad u (Xu et al. 2009)."""
    mv, off = step._moving_rows()
    dr = np.zeros((st.n, st.dim))
    du = np.zeros((st.n, st.dim))
    _shift(st.x, st.u, st.mass, st.rho, fs, mv, off, step.nl.indices, step.h, step.wfac, step.dwfac,
           step.dx, step.case.scheme.shifting_coefficient, st.dt,
           step.case.scheme.shifting_surface_layer == "neighbours", False, dr, du)
    st.x[mv] += dr[mv]
    st.u[mv] += du[mv]
