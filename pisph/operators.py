"""SPH pair sums over a CSR neighbour list (numba).

Each function loops over the rows ``query[a]`` of a :class:`~pisph.neighbours.NeighbourList` and writes
results at the particle index ``i = query[a]``; entries of particles that are not rows are left alone.
Convention: ``r_ij = r_i - r_j``, ``u_ij = u_i - u_j``, ``grad_i W_ij = W'(r) r_ij / r`` (SPEC.md section 1).
"""

import numpy as np
from numba import njit, prange

from .kernel import FASTMATH, dist2, dwdr, grad_factor, offset, outer_acc, w_and_grad_factor

#: rows per task of the gather-then-compute pair loops (``task_buffers``)
ROWS_PER_TASK = 256


@njit(cache=True)
def volumes(mass, rho):
    """V_j = M_j / rho_j once per pass, so that the pair loops multiply instead of dividing."""
    return mass / rho


@njit(cache=True)
def task_buffers(n_rows, offsets, n_quantities):
    """Scratch of the gather-then-compute pair loops: one (n_quantities, longest row) block for each task
    of ROWS_PER_TASK rows, and the number of tasks. A row's pairs are gathered into its task's block
    (scalar loads: the neighbours lie anywhere), then summed in a loop over the block alone, which LLVM
    vectorises: the square root and the division of each pair then run four at a time. Gathers and sums
    in one loop do not vectorise (gathers are dear on these cores), and the sqrt and division units bound
    them: 8-9 ns a pair on the 58k tank, one core. The gathers index with the neighbour's index as an
    unsigned integer: numba then leaves out the wrap of a negative index at each load (the density's
    gather 8.0 -> 6.5 ms a call, best of 20 interleaved)."""
    longest = 0
    for a in range(n_rows):
        longest = max(longest, offsets[a + 1] - offsets[a])
    n_tasks = (n_rows + ROWS_PER_TASK - 1) // ROWS_PER_TASK
    return np.empty((n_tasks, n_quantities, longest)), n_tasks


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def density_rate(x, u, mass, rho, rho0, kind, query, offsets, indices, h, wfac, dwfac, rho_out, sig_out,
                 divr_out=None, wet_out=None, support_out=None):
    """Summation density, Wang et al. 2018 eq. (9); the HS rate sig_i = (1/rho0_i) sum_j M_j u_ij.grad_i W_ij
    (SPEC 3.5, the exact time derivative of eq. (9)); div r = -sum_j V_j r_ij.grad_i W_ij (Lee et al. 2008);
    and ``wet_out``, the part of the summation density carried by water (fluid, TWP and buffer particles).
    ``support_out``: the number of neighbours inside the kernel support, self included, which sizes the
    PPE rows at these positions (``ppe.assemble``) without a pass of its own. The last three are optional:
    numba compiles the pass without the sums of those left out (None), as at r^n, which needs rho and sig
    only (a quarter of the pass's time saved on the 58k tank). Gathered, then summed (``task_buffers``):
    22 -> 13 ms a call at r^n on the 58k tank, one core.
    """
    three = x.shape[1] == 3
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    n_all = x.shape[0]
    vol = volumes(mass, rho) if divr_out is not None else np.zeros(1)
    water = np.zeros(n_all if wet_out is not None else 1)
    if wet_out is not None:
        for j in range(n_all):
            water[j] = 1.0 if kind[j] <= 1 or kind[j] >= 7 else 0.0  # FLUID, TURBID, INLET, OUTLET
    buf, n_tasks = task_buffers(query.size, offsets, 5)
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, query.size)):
            i = query[a]
            lo = offsets[a]
            n_pairs = offsets[a + 1] - lo
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if three else 0.0
            ui0 = u[i, 0]
            ui1 = u[i, 1]
            ui2 = u[i, 2] if three else 0.0
            for k in range(n_pairs):
                j = np.uint64(indices[lo + k])  # unsigned: no negative-index wrap (task_buffers)
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2] if three else 0.0
                buf[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
                buf[task, 1, k] = mass[j]
                uij_rij = (ui0 - u[j, 0]) * d0 + (ui1 - u[j, 1]) * d1
                if three:
                    uij_rij += (ui2 - u[j, 2]) * d2
                buf[task, 2, k] = uij_rij
                if wet_out is not None:
                    buf[task, 3, k] = water[j]
                if divr_out is not None:
                    buf[task, 4, k] = vol[j]
            s_rho = 0.0
            s_sig = 0.0
            s_divr = 0.0
            s_wet = 0.0
            inside = 0
            for k in range(n_pairs):
                r2 = buf[task, 0, k]
                wv, f = w_and_grad_factor(np.sqrt(r2), h_inv, wfac, dwfac)  # grad_i W_ij = f r_ij
                wij = buf[task, 1, k] * wv
                s_rho += wij
                s_sig += buf[task, 1, k] * f * buf[task, 2, k]
                if support_out is not None:
                    inside += r2 < r2max
                if wet_out is not None:
                    s_wet += wij * buf[task, 3, k]
                if divr_out is not None:
                    s_divr -= buf[task, 4, k] * f * r2
            rho_out[i] = s_rho
            sig_out[i] = s_sig / rho0[i]
            if divr_out is not None:
                divr_out[i] = s_divr
            if wet_out is not None:
                wet_out[i] = s_wet
            if support_out is not None:
                support_out[i] = inside


#: SPEC 3.2: L = I where cond(M_i) > 1e3 (a support that is nearly a line or a plane: a splash, a thin jet)
COND_MAX = 1e3
#: SPEC 3.2: L = I where |det M_i| < 1e-3 (DualSPHysics' determinant limit of its first-order extrapolation)
DET_MIN = 1e-3


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def correction_matrix(x, mass, rho, query, offsets, indices, h, dwfac, det_min, skip, out, eta2=0.0,
                      moment_out=None):
    """CISPH kernel-gradient correction L_i = M_i^-1, M_i = sum_j V_j grad_i W_ij (x) (r_j - r_i)
    (Bonet & Lok 1999; Khayyer, Gotoh & Shao 2008). L = I where M_i is near-singular (truncated support):
    |det M_i| < det_min or cond(M_i) > COND_MAX.
    Neighbours with ``skip[j]`` are left out, as a zero volume: a branch in the pair loop cost 40 %.
    M is symmetric, so six sums; a cofactor inverse, no allocation inside the particle loop.
    ``moment_out`` (optional): the consistent Laplacian's first moment q_i = L_i^T sum_j a_ij (r_j - r_i)
    (``ppe.first_moments``, PPE weights a_ij with ``eta2``, every neighbour) from this same pass over
    the pairs at these positions, so the PPE assembly needs no pass of its own for it.
    """
    dim = x.shape[1]
    h_inv = 1.0 / h
    vol = np.where(skip, 0.0, volumes(mass, rho))
    for a in prange(query.size):
        i = query[a]
        m00 = m01 = m02 = m11 = m12 = m22 = 0.0
        c0 = c1 = c2 = 0.0
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            d0, d1, d2 = offset(x, i, j)
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            r = np.sqrt(r2)
            f = -grad_factor(r, h_inv, dwfac) * vol[j]  # the self-pair adds f r_ij r_ij = 0
            m00 += f * d0 * d0
            m01 += f * d0 * d1
            m02 += f * d0 * d2
            m11 += f * d1 * d1
            m12 += f * d1 * d2
            m22 += f * d2 * d2
            if moment_out is not None:
                aij = ppe_weight(r, r2, mass[j], rho[i], rho[j], h_inv, dwfac, eta2)
                c0 -= aij * d0
                c1 -= aij * d1
                c2 -= aij * d2
        store_inverse(out, i, dim, det_min, (m00, m01, m02, m11, m12, m22))
        if moment_out is not None:
            q0, q1, q2 = transposed_product(out, i, c0, c1, c2)
            moment_out[i, 0] = q0
            moment_out[i, 1] = q1
            if dim == 3:
                moment_out[i, 2] = q2


@njit(inline="always", cache=True)
def transposed_product(lcorr, i, c0, c1, c2):
    """L_i^T c (c2 ignored and 0 returned in 2D)."""
    if lcorr.shape[1] == 2:
        return lcorr[i, 0, 0] * c0 + lcorr[i, 1, 0] * c1, lcorr[i, 0, 1] * c0 + lcorr[i, 1, 1] * c1, 0.0
    return (lcorr[i, 0, 0] * c0 + lcorr[i, 1, 0] * c1 + lcorr[i, 2, 0] * c2,
            lcorr[i, 0, 1] * c0 + lcorr[i, 1, 1] * c1 + lcorr[i, 2, 1] * c2,
            lcorr[i, 0, 2] * c0 + lcorr[i, 1, 2] * c1 + lcorr[i, 2, 2] * c2)


#: the identity, row by row: L where M_i is near-singular
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@njit(inline="always", cache=True)
def inverse_of(m, dim, det_min):
    """M^-1, row by row (nine numbers; the third row and column 0 in 2D), for the symmetric M of six sums
    (m00, m01, m02, m11, m12, m22), or the identity where M is near-singular: |det M| < det_min, or
    cond(M) > COND_MAX, estimated from above by ||M||_F ||M^-1||_F (a/b + b/a for eigenvalues a, b in
    2D). Scalars in and out, so that a pair loop can take it without an array that might alias its own."""
    m00, m01, m02, m11, m12, m22 = m
    if dim == 2:
        det = m00 * m11 - m01 * m01
        if abs(det) < det_min:
            return IDENTITY
        inv = (m11 / det, -m01 / det, 0.0, -m01 / det, m00 / det, 0.0, 0.0, 0.0, 0.0)
        m_frob2 = m00 * m00 + 2.0 * m01 * m01 + m11 * m11
    else:
        c00 = m11 * m22 - m12 * m12
        c01 = m12 * m02 - m01 * m22
        c02 = m01 * m12 - m11 * m02
        det = m00 * c00 + m01 * c01 + m02 * c02
        if abs(det) < det_min:
            return IDENTITY
        inv = (c00 / det, (m02 * m12 - m01 * m22) / det, (m01 * m12 - m02 * m11) / det,
               c01 / det, (m00 * m22 - m02 * m02) / det, (m02 * m01 - m00 * m12) / det,
               c02 / det, (m01 * m02 - m00 * m12) / det, (m00 * m11 - m01 * m01) / det)
        m_frob2 = m00 * m00 + m11 * m11 + m22 * m22 + 2.0 * (m01 * m01 + m02 * m02 + m12 * m12)
    l2 = 0.0
    for v in inv:
        l2 += v * v
    if m_frob2 * l2 > COND_MAX * COND_MAX:
        return IDENTITY
    return inv


@njit(inline="always", cache=True)
def store_inverse(out, i, dim, det_min, m):
    """out[i] = M^-1 for the symmetric M of six sums (``inverse_of``)."""
    inv = inverse_of(m, dim, det_min)
    for p in range(dim):
        for q in range(dim):
            out[i, p, q] = inv[3 * p + q]


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def velocity_gradient(x, u, mass, rho, query, offsets, indices, h, dwfac, out):
    """du_l/dx_m |_i = sum_j V_j (u_lj - u_li) dW_ij/dx_m|_i (SPEC 4.2). Branch-free over the list like the
    other loops (the skin pairs and the self-pair add exactly 0), summed in registers (``outer_acc``)."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    three = dim == 3
    vol = volumes(mass, rho)
    buf, n_tasks = task_buffers(query.size, offsets, 8)
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, query.size)):
            i = query[a]
            lo = offsets[a]
            n_pairs = offsets[a + 1] - lo
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if three else 0.0
            for k in range(n_pairs):  # gathered, then summed (``task_buffers``)
                j = np.uint64(indices[lo + k])
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2] if three else 0.0
                buf[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
                buf[task, 1, k] = d0
                buf[task, 2, k] = d1
                buf[task, 3, k] = d2
                buf[task, 4, k] = vol[j]
                buf[task, 5, k] = u[j, 0] - u[i, 0]
                buf[task, 6, k] = u[j, 1] - u[i, 1]
                buf[task, 7, k] = u[j, 2] - u[i, 2] if three else 0.0
            g = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            for k in range(n_pairs):
                f = grad_factor(np.sqrt(buf[task, 0, k]), h_inv, dwfac) * buf[task, 4, k]
                g = outer_acc(g, buf[task, 5, k] * f, buf[task, 6, k] * f, buf[task, 7, k] * f,
                              buf[task, 1, k], buf[task, 2, k], buf[task, 3, k])
            for p in range(dim):
                for q in range(dim):
                    out[i, p, q] = g[3 * p + q]


@njit(inline="always", cache=True)
def _row_dot(m, i, e, v0, v1, v2):
    """(m_i v)_e for a dim x dim matrix m_i; v2 is ignored in 2D."""
    if m.shape[2] == 3:
        return m[i, e, 0] * v0 + m[i, e, 1] * v1 + m[i, e, 2] * v2
    return m[i, e, 0] * v0 + m[i, e, 1] * v1


@njit(inline="always", cache=True)
def _pack_symmetric(m, j, scale, out):
    """The upper triangle of the symmetric dim x dim matrix m_j, times scale, into out[j]."""
    if m.shape[1] == 3:
        out[j, 0] = scale * m[j, 0, 0]
        out[j, 1] = scale * m[j, 0, 1]
        out[j, 2] = scale * m[j, 0, 2]
        out[j, 3] = scale * m[j, 1, 1]
        out[j, 4] = scale * m[j, 1, 2]
        out[j, 5] = scale * m[j, 2, 2]
    else:
        out[j, 0] = scale * m[j, 0, 0]
        out[j, 1] = scale * m[j, 0, 1]
        out[j, 2] = scale * m[j, 1, 1]


@njit(inline="always", cache=True)
def _packed_dot(t, j, v0, v1, v2):
    """m_j v for the symmetric matrix packed by ``_pack_symmetric`` (v2 and the third entry 0 in 2D)."""
    if t.shape[1] == 6:
        return (t[j, 0] * v0 + t[j, 1] * v1 + t[j, 2] * v2,
                t[j, 1] * v0 + t[j, 3] * v1 + t[j, 4] * v2,
                t[j, 2] * v0 + t[j, 4] * v1 + t[j, 5] * v2)
    return t[j, 0] * v0 + t[j, 1] * v1, t[j, 1] * v0 + t[j, 2] * v1, 0.0


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def viscous_sps_accel(x, u, mass, rho, tau, query, offsets, indices, h, dwfac, nu, nu_extra, eta2, use_tau,
                      out):
    """Laminar viscosity in the Morris et al. (1997) / Shao & Lo (2003) form (SPEC 4.1, replacing the
    garbled eq. (12)), plus the SPS stress divergence of Wang et al. 2018 eq. (11) when ``use_tau``:
    (1/rho div tau)_i = sum_j M_j (tau_j/rho_j^2 + tau_i/rho_i^2) . grad_i W_ij.
    Wall and dummy particles take part with u = 0 (no-slip) and tau = 0. ``nu_extra`` (per particle, or
    empty) adds the pair viscosity (nu_extra_i + nu_extra_j)/2: the free-surface damping.
    """
    dim = x.shape[1]
    h_inv = 1.0 / h
    # each array bound once and filled in place: numba 0.68's parallel array analysis miscompiles a
    # variable rebound to an array of another shape (np.zeros((1, d, d)), then tau / rho^2 under an if,
    # read back garbage in the prange loop)
    nu_half = np.zeros(x.shape[0])
    if nu_extra.size > 0:
        nu_half[:] = 0.5 * nu_extra
    # tau_j / rho_j^2, its upper triangle packed (xx, xy, xz, yy, yz, zz; 2D: xx, xy, yy): tau is symmetric,
    # and the pair loop gathers 6 numbers a neighbour instead of 9
    tau_rho2 = np.zeros((tau.shape[0] if use_tau else 1, 3 * dim - 3))
    if use_tau:
        for j in prange(tau.shape[0]):
            _pack_symmetric(tau, j, 1.0 / (rho[j] * rho[j]), tau_rho2)
    three = dim == 3
    buf, n_tasks = task_buffers(query.size, offsets, 13 if use_tau else 7)
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, query.size)):
            i = query[a]
            _viscous_row(x, u, mass, rho, tau_rho2, nu + nu_half[i], nu_half, i, offsets[a], offsets[a + 1],
                         indices, h_inv, dwfac, eta2, use_tau, three, buf, task, out)


@njit(inline="always", cache=True)
def _viscous_row(x, u, mass, rho, tau_rho2, nu_i, nu_half, i, lo, hi, indices, h_inv, dwfac, eta2, use_tau,
                 three, buf, task, out):
    """Row i of ``viscous_sps_accel``: its pairs gathered into ``buf[task]``, then summed
    (``task_buffers``). With the stress, sum_j M_j F_ij (T_j + T_i) r_ij, T = tau / rho^2: T_i leaves the
    sum, as T_i sum_j M_j F_ij r_ij."""
    n_pairs = hi - lo
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2] if three else 0.0
    rho_i = rho[i]
    for k in range(n_pairs):
        j = np.uint64(indices[lo + k])
        d0 = xi0 - x[j, 0]
        d1 = xi1 - x[j, 1]
        d2 = xi2 - x[j, 2] if three else 0.0
        buf[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
        buf[task, 1, k] = mass[j]
        buf[task, 2, k] = nu_i + nu_half[j]
        buf[task, 3, k] = rho_i + rho[j]
        buf[task, 4, k] = u[i, 0] - u[j, 0]
        buf[task, 5, k] = u[i, 1] - u[j, 1]
        buf[task, 6, k] = u[i, 2] - u[j, 2] if three else 0.0
        if use_tau:
            buf[task, 7, k] = d0
            buf[task, 8, k] = d1
            buf[task, 9, k] = d2
            t0, t1, t2 = _packed_dot(tau_rho2, j, d0, d1, d2)
            buf[task, 10, k] = t0
            buf[task, 11, k] = t1
            buf[task, 12, k] = t2
    a0 = a1 = a2 = 0.0
    # a laminar run's loop has no stress term at all
    if use_tau:
        s0 = s1 = s2 = 0.0
        for k in range(n_pairs):
            r2 = buf[task, 0, k]
            r = np.sqrt(r2)
            c = _morris(buf[task, 1, k], buf[task, 2, k], buf[task, 3, k], r, r2, h_inv, dwfac, eta2)
            mf = buf[task, 1, k] * grad_factor(r, h_inv, dwfac)  # grad_i W_ij = f r_ij
            s0 += mf * buf[task, 7, k]
            s1 += mf * buf[task, 8, k]
            s2 += mf * buf[task, 9, k]
            a0 += c * buf[task, 4, k] + mf * buf[task, 10, k]
            a1 += c * buf[task, 5, k] + mf * buf[task, 11, k]
            a2 += c * buf[task, 6, k] + mf * buf[task, 12, k]
        t0, t1, t2 = _packed_dot(tau_rho2, i, s0, s1, s2)
        a0 += t0
        a1 += t1
        a2 += t2
    else:
        for k in range(n_pairs):
            r2 = buf[task, 0, k]
            r = np.sqrt(r2)
            c = _morris(buf[task, 1, k], buf[task, 2, k], buf[task, 3, k], r, r2, h_inv, dwfac, eta2)
            a0 += c * buf[task, 4, k]
            a1 += c * buf[task, 5, k]
            a2 += c * buf[task, 6, k]
    out[i, 0] = a0
    out[i, 1] = a1
    if three:
        out[i, 2] = a2


@njit(inline="always", cache=True)
def _morris(mass_j, nu_ij, rho_sum, r, r2, h_inv, dwfac, eta2):
    """The Morris pair coefficient 4 M_j nu_ij (r_ij.grad_i W_ij) / ((rho_i + rho_j)(r^2 + eta^2)), with
    r_ij.grad_i W_ij = r W'(r): 0 for the self-pair."""
    return 4.0 * mass_j * nu_ij * dwdr(r, h_inv, dwfac) * r / (rho_sum * (r2 + eta2))


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def pressure_accel(x, p, mass, rho, rho0, lcorr, is_fs, skip, query, offsets, indices, h, dwfac, corrected,
                   symmetric, out, floor=None):
    """-(grad P / rho)_i by the symmetric form of Wang et al. 2018 eq. (10),
    sum_j M_j (P_i/rho_i^2 + P_j/rho_j^2) grad_i W_ij; with ``corrected`` the gradient is the
    antisymmetrised corrected one 0.5 (L_i + L_j) grad_i W_ij (SPEC 3.2), which keeps momentum exact.
    ``floor`` (symmetric only; per particle, ``pressure_floor``): the symmetric form of the pressure above
    row i's floor, P - F_i in place of P in both terms. The gradient of a constant is zero, so this is the
    same gradient to the form's truncation error, whose term 2 (P_i - F_i) sum_j M_j grad W_ij / rho^2
    then scales with the pressure's variation over a support instead of its absolute value; momentum is no
    longer exact where F_i != F_j.
    ``symmetric`` false: the difference form (1/rho0_i) sum_j V_j (P_j - P_i) L_i grad_i W_ij, exact for a
    linear pressure; it divides by the reference density, because near the free surface the summation
    density is a truncation artefact (0.8 rho0 on the surface) and not the fluid's inertia.
    Neighbours with ``skip[j]`` (dry walls, see ``ISPHStep._gradient_support``) are left out, as a zero
    mass (no branch in the pair loop, see ``correction_matrix``).
    """
    dim = x.shape[1]
    h_inv = 1.0 / h
    # c_ij = (a_i + b_j) w_j F_ij: symmetric, a = P/rho^2, w = M; difference, a = -P, b = P, w = V (the
    # 1/rho0_i after the sum): one pair loop for both forms
    # one binding each, filled in place (see viscous_sps_accel on numba's array analysis)
    w_p = np.where(skip, 0.0, mass)
    b_p = p.copy()
    if symmetric:
        b_p /= rho * rho
    else:
        w_p /= rho
    three = dim == 3
    # F_i / rho_j^2 of the floor's pair term: 1 / rho^2 (numba compiles it out without a floor)
    inv_rho2 = 1.0 / (rho * rho) if floor is not None else np.zeros(1)
    buf, n_tasks = task_buffers(query.size, offsets, 8)
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, query.size)):
            i = query[a]
            f_i = floor[i] if floor is not None else 0.0
            _pressure_row(x, p, b_p, w_p, rho0, lcorr, is_fs, i, offsets[a], offsets[a + 1], indices, h_inv,
                          dwfac, corrected, symmetric, three, buf, task, out, f_i, inv_rho2,
                          floor is not None)


@njit(inline="always", cache=True)
def _pressure_row(x, p, b_p, w_p, rho0, lcorr, is_fs, i, lo, hi, indices, h_inv, dwfac, corrected, symmetric,
                  three, buf, task, out, f_i, inv_rho2, floored):
    """Row i of ``pressure_accel``: its pairs gathered into ``buf[task]``, then summed (``task_buffers``)."""
    dim = 3 if three else 2
    a_i = b_p[i] if symmetric else -p[i]
    if floored:
        a_i -= f_i * inv_rho2[i]
    scale = 1.0 if symmetric else 1.0 / rho0[i]
    # s_own = sum_j c_ij r_ij takes L_i after the sum; only the symmetric corrected form needs each
    # neighbour's L_j inside it (s_nbr = sum_j c_ij L_j r_ij)
    wj = 0.5 if (corrected and symmetric and not is_fs[i]) else 0.0
    n_pairs = hi - lo
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2] if three else 0.0
    for k in range(n_pairs):
        j = np.uint64(indices[lo + k])
        d0 = xi0 - x[j, 0]
        d1 = xi1 - x[j, 1]
        d2 = xi2 - x[j, 2] if three else 0.0
        buf[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
        if floored:
            buf[task, 1, k] = (a_i + b_p[j] - f_i * inv_rho2[j]) * w_p[j]
        else:
            buf[task, 1, k] = (a_i + b_p[j]) * w_p[j]
        buf[task, 2, k] = d0
        buf[task, 3, k] = d1
        buf[task, 4, k] = d2
        if wj != 0.0:
            buf[task, 5, k] = _row_dot(lcorr, j, 0, d0, d1, d2)
            buf[task, 6, k] = _row_dot(lcorr, j, 1, d0, d1, d2)
            buf[task, 7, k] = _row_dot(lcorr, j, 2, d0, d1, d2) if three else 0.0
    s0 = s1 = s2 = 0.0
    n0 = n1 = n2 = 0.0
    if wj == 0.0:
        for k in range(n_pairs):
            c = buf[task, 1, k] * grad_factor(np.sqrt(buf[task, 0, k]), h_inv, dwfac)
            s0 += c * buf[task, 2, k]  # the self-pair adds c r_ij = 0
            s1 += c * buf[task, 3, k]
            s2 += c * buf[task, 4, k]
    else:
        for k in range(n_pairs):
            c = buf[task, 1, k] * grad_factor(np.sqrt(buf[task, 0, k]), h_inv, dwfac)
            s0 += c * buf[task, 2, k]
            s1 += c * buf[task, 3, k]
            s2 += c * buf[task, 4, k]
            n0 += c * buf[task, 5, k]
            n1 += c * buf[task, 6, k]
            n2 += c * buf[task, 7, k]
    s0, s1, s2 = s0 * scale, s1 * scale, s2 * scale
    if corrected:
        li = 1.0 - wj
        for e in range(dim):
            nbr = n0 if e == 0 else (n1 if e == 1 else n2)
            out[i, e] = -(li * _row_dot(lcorr, i, e, s0, s1, s2) + wj * nbr)
    else:
        out[i, 0] = -s0
        out[i, 1] = -s1
        if dim == 3:
            out[i, 2] = -s2


@njit(parallel=True, cache=True)
def pressure_floor(x, p, skip, query, offsets, indices, h, out):
    """F_i = max(0, min_j P_j) over the support 2h of each row, itself included, without the neighbours in
    ``skip``: the reference pressure of the MPS gradient (Koshizuka & Oka 1996), for the floored
    symmetric form of ``pressure_accel``. Bounded below by zero: a floor that follows a negative pressure
    into a surface particle's support pushes that particle off its neighbours (the dam break at dx = 0.05 m
    threw one out over the tank at t = 0.17 s). A free-surface particle's floor is zero (its own P), so the
    surface and a thin surge keep the symmetric form as it is."""
    r2max = 4.0 * h * h
    for a in prange(query.size):
        i = query[a]
        m = p[i]
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if not skip[j] and p[j] < m and dist2(x, i, j) < r2max:
                m = p[j]
        out[i] = max(m, 0.0)


@njit(parallel=True, cache=True)
def corrected_divergence(x, u, mass, rho, lcorr, query, offsets, indices, h, dwfac, out):
    """(div u)_i = -sum_j V_j u_ij . L_i grad_i W_ij: exact for linear velocity fields (CISPH source)."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(query.size):
        i = query[a]
        s = 0.0
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            r2 = dist2(x, i, j)
            if r2 >= r2max or r2 < 1e-24:
                continue
            f = grad_factor(np.sqrt(r2), h_inv, dwfac) * mass[j] / rho[j]
            for e in range(dim):
                g = 0.0
                for d in range(dim):
                    g += lcorr[i, e, d] * (x[i, d] - x[j, d])
                s -= (u[i, e] - u[j, e]) * f * g
        out[i] = s


@njit(inline="always", cache=True)
def ppe_weight(r, r2, mass_j, rho_i, rho_j, h_inv, dwfac, eta2):
    """a_ij = -8 M_j / (rho_i + rho_j)^2 (r_ij . grad_i W_ij) / (r^2 + eta^2) >= 0: the Laplacian weight
    of Wang et al. 2018 eq. (13) with the eta^2 regulariser (SPEC 3.2)."""
    rs = rho_i + rho_j
    return -8.0 * mass_j * dwdr(r, h_inv, dwfac) * r / (rs * rs * (r2 + eta2))  # one division a pair


@njit(parallel=True, cache=True)
def laplacian(x, phi, mass, rho, query, offsets, indices, h, dwfac, eta2, out):
    """sum_j a_ij (phi_j - phi_i) with the PPE weights a_ij of eq. (13) plus eta^2 (SPEC 3.2)."""
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(query.size):
        i = query[a]
        s = 0.0
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            r2 = dist2(x, i, j)
            if r2 >= r2max or r2 < 1e-24:
                continue
            aij = ppe_weight(np.sqrt(r2), r2, mass[j], rho[i], rho[j], h_inv, dwfac, eta2)
            s += aij * (phi[j] - phi[i])
        out[i] = s
