"""Pressure Poisson equation: unknown numbering, sources and CSR rows (numba).

Written as L(P)_i = RHS_i with the Laplacian of Wang et al. 2018 eq. (13) plus eta^2 (SPEC 3.2), or
(``scheme.laplacian = "consistent"``) that Laplacian made exact for linear fields and limited to stay an
M-matrix (``_limit``), and handed to PETSc as A = -L, b = -RHS so the diagonal is positive.
Free-surface particles are Dirichlet (P = 0) and are not unknowns; a dummy's pressure is its parent wall
particle's plus an offset (SPEC 3.4), so its column folds into the parent's.
"""

import numpy as np
from numba import njit, prange

from . import kinds
from .kernel import FASTMATH, grad_factor, offset
from .operators import (
    DET_MIN,
    ROWS_PER_TASK,
    inverse_of,
    ppe_weight,
    task_buffers,
    transposed_product,
    volumes,
)

SOURCES = ("density_invariant", "divergence_free", "hs", "hs_ecs")


def rhs(source: str, dt: float, rho_star, rho0, sig_star, div_star, eps_n, sig_n, relaxation: float = 0.0):
    """Right-hand sides RHS_i of L(P)_i = RHS_i (SPEC 3.3, 3.5), for the arrays given (owned rows).
    ``relaxation`` alpha adds the relaxed density invariance -alpha eps^n / dt^2 of Asai et al. (2012,
    SPEC 3.3 S3) to the velocity-based sources: they see only rates, and at rest the ECS term vanishes
    (both its coefficients carry sig^n), so nothing else pulls a slowly drifting particle back."""
    if source == "density_invariant":  # Shao & Lo 2003
        return (rho0 - rho_star) / (rho0 * dt * dt)
    if source == "divergence_free":  # Cummins & Rudman 1999
        out = div_star / dt
    elif source == "hs":  # Khayyer, Gotoh & Shao 2009: rate of the summation density at r*
        out = -sig_star / dt
    elif source == "hs_ecs":  # Khayyer & Gotoh 2011 ECS, SPH translation of SPEC 3.5
        out = -(sig_star + np.abs(eps_n) * sig_n + np.abs(sig_n) * eps_n) / dt
    else:
        raise ValueError(f"unknown PPE source {source!r}; allowed: {', '.join(SOURCES)}")
    return out - relaxation * eps_n / (dt * dt) if relaxation else out


def number_unknowns(kind, free_surface, n_owned, row_start, visit_key=None):
    """Global row of each owned unknown (fluid, turbid, wall, bed, buffer not Dirichlet), else -1.
    Numbered in the neighbour list's (cell, global id) order when ``visit_key`` (``neighbours.visit_keys``)
    is given: the columns of a row then come out nearly sorted, and merging them costs little; and the
    matrix, hence the solve's rounding, does not depend on the particles' order in memory."""
    k = kind[:n_owned]
    is_unknown = kinds.mask(k, kinds.MOVING + kinds.SOLID + kinds.BUFFERS) & ~free_surface[:n_owned]
    col = np.full(kind.shape[0], -1, np.int64)
    idx = np.flatnonzero(is_unknown)
    if visit_key is not None:
        idx = idx[np.argsort(visit_key[idx])]
    col[idx] = row_start + np.arange(idx.size)
    return col, idx


@njit(cache=True)
def fold_dummies(kind, x, rho0, parent, col, off, fix, g, hydrostatic, owned_only, n_owned):
    """P_d = P_w(d) + rho0 g.(r_d - r_w): the hydrostatic Neumann offset (SPEC 3.4, errata item 17),
    or zero offset (the paper's zero-gradient condition) when ``hydrostatic`` is false."""
    n = n_owned if owned_only else kind.shape[0]
    dim = x.shape[1]
    for d in range(n):
        if kind[d] != 3 and kind[d] != 5:  # DUMMY, BED_DUMMY
            continue
        w = parent[d]
        b = 0.0
        if hydrostatic:
            for e in range(dim):
                b += rho0[d] * g[e] * (x[d, e] - x[w, e])
        col[d] = col[w]
        off[d] = off[w] + b
        fix[d] = fix[w] + b


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def first_moments(x, mass, rho, lcorr, rows, qpos, offsets, indices, h, dwfac, eta2, out):
    """q_i = L_i^T sum_j a_ij (r_j - r_i): what eq. (13) reads into a linear field on a truncated support.
    Subtracting q_i . (corrected gradient) makes the Laplacian exact for linear fields (first-order
    consistent, Schwaiger 2008 / Fatehi & Manzari 2011), so a hydrostatic pressure solves the PPE right up
    to the free surface instead of sagging below it. The scheme gets them from the assembly's own pass
    (``_rows``' ``moment_out``), or from the correction matrix's where the corrected divergence reads L
    before the rows (``operators.correction_matrix``'s ``moment_out``); this pass is for callers without
    either."""
    h_inv = 1.0 / h
    for r in prange(rows.size):
        i = rows[r]
        a = qpos[r]
        c0 = c1 = c2 = 0.0
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            d0, d1, d2 = offset(x, i, j)
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            aij = ppe_weight(np.sqrt(r2), r2, mass[j], rho[i], rho[j], h_inv, dwfac, eta2)
            c0 -= aij * d0
            c1 -= aij * d1
            c2 -= aij * d2
        q0, q1, q2 = transposed_product(lcorr, i, c0, c1, c2)
        out[i, 0] = q0
        out[i, 1] = q1
        if x.shape[1] == 3:
            out[i, 2] = q2


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def _rows(x, mass, rho, col, off, fix, rhs_v, query, rowpos, offsets, indices, h, dwfac, eta2, moment, skip,
          det_min, lcorr_out, moment_out, raw_ptr, raw_col, raw_val, nnz, b, overflow):
    """The rows of the list's rows ``query[a]`` that are unknowns (``rowpos[a]`` >= 0, the PPE row), and the
    correction matrix L of every list row into ``lcorr_out`` unless it is None (``assemble``); the consistent
    correction where ``moment`` is not None, or, with ``moment_out`` (and ``lcorr_out``), with the first
    moments q_i = L_i^T sum_j a_ij (r_j - r_i) of this same pass, written there: q_i needs only row i's
    own pairs, L_i as scalars (``operators.inverse_of``), and a second loop over the row, over the
    F_ij V_j r_ij the first one kept (a buffer, not the positions gathered again: 8 ms a call less on the
    58k tank), then gives the correction (numba compiles the pass without what is None).
    Each row in three loops: its pairs gathered into the task's buffer (``operators.task_buffers``), the
    weights a_ij of all its pairs (and L's sums) over the buffer alone, with no branch, which LLVM
    vectorises, then the columns (``_columns``), which branch on each neighbour's kind. L is inverted from
    its six sums as scalars (``operators.inverse_of``) and written entry by entry. The assembly and L per
    call on the 58k tank, one core: 73.4 ms as two passes (``operators.correction_matrix``, then the rows
    in one branching loop), 60.5 ms with the weights in a loop of their own that gathers as it goes (which
    numba 0.68 leaves scalar), 41-45 ms gathered first."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    # the volumes of L and of the consistent correction: zero for the neighbours in ``skip``
    # (operators.correction_matrix)
    vol_l = np.where(skip, 0.0, volumes(mass, rho))
    pairs, n_tasks = task_buffers(query.size, offsets, 7)
    longest = pairs.shape[2]
    weights = np.empty((n_tasks, longest))
    # the consistent correction of each pair, kept apart so that the row can be limited (``_limit``)
    consistent = moment is not None or moment_out is not None
    shifts = np.empty((n_tasks if consistent else 1, longest))
    fd = np.empty((n_tasks if moment_out is not None else 1, 3, longest))
    three = dim == 3
    for task in prange(n_tasks):
        for a in range(task * ROWS_PER_TASK, min((task + 1) * ROWS_PER_TASK, query.size)):
            r = rowpos[a]
            if r < 0 and lcorr_out is None:
                continue
            i = query[a]
            lo = offsets[a]
            hi = offsets[a + 1]
            q0 = q1 = q2 = 0.0
            if moment is not None:
                q0 = moment[i, 0]
                q1 = moment[i, 1]
                if three:
                    q2 = moment[i, 2]
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if three else 0.0
            rho_i = rho[i]
            m0 = m1 = m2 = m3 = m4 = m5 = 0.0
            c0 = c1 = c2 = 0.0
            for k in range(hi - lo):  # gathered, then summed (operators.task_buffers)
                j = np.uint64(indices[lo + k])  # unsigned: no negative-index wrap
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2] if three else 0.0
                pairs[task, 0, k] = d0 * d0 + d1 * d1 + d2 * d2
                pairs[task, 1, k] = d0
                pairs[task, 2, k] = d1
                pairs[task, 3, k] = d2
                pairs[task, 4, k] = vol_l[j]
                pairs[task, 5, k] = mass[j]
                pairs[task, 6, k] = rho[j]
            for k in range(hi - lo):  # the self-pair and the skin's pairs weigh exactly 0
                r2 = pairs[task, 0, k]
                d0 = pairs[task, 1, k]
                d1 = pairs[task, 2, k]
                d2 = pairs[task, 3, k]
                rr = np.sqrt(r2)
                f = grad_factor(rr, h_inv, dwfac) * pairs[task, 4, k]
                if lcorr_out is not None:
                    m0 -= f * d0 * d0
                    m1 -= f * d0 * d1
                    m2 -= f * d0 * d2
                    m3 -= f * d1 * d1
                    m4 -= f * d1 * d2
                    m5 -= f * d2 * d2
                aij = ppe_weight(rr, r2, pairs[task, 5, k], rho_i, pairs[task, 6, k], h_inv, dwfac, eta2)
                weights[task, k] = aij
                if moment is not None:
                    shifts[task, k] = f * (q0 * d0 + q1 * d1 + q2 * d2)
                elif moment_out is not None:
                    fd[task, 0, k] = f * d0  # the shift f q_i . r_ij once q_i is known, below
                    fd[task, 1, k] = f * d1
                    fd[task, 2, k] = f * d2
                    c0 -= aij * d0
                    c1 -= aij * d1
                    c2 -= aij * d2
            if lcorr_out is not None:
                lt = inverse_of((m0, m1, m2, m3, m4, m5), dim, det_min)
                for p in range(dim):  # not store_inverse: an inlined helper given an array aliases it
                    for s in range(dim):
                        lcorr_out[i, p, s] = lt[3 * p + s]
            if moment_out is not None:
                q0 = lt[0] * c0 + lt[3] * c1 + lt[6] * c2  # L^T c
                q1 = lt[1] * c0 + lt[4] * c1 + lt[7] * c2
                q2 = lt[2] * c0 + lt[5] * c1 + lt[8] * c2
                moment_out[i, 0] = q0
                moment_out[i, 1] = q1
                if three:
                    moment_out[i, 2] = q2
                if r >= 0:
                    for k in range(hi - lo):
                        shifts[task, k] = q0 * fd[task, 0, k] + q1 * fd[task, 1, k] + q2 * fd[task, 2, k]
            if consistent and r >= 0:
                _limit(weights, shifts, task, hi - lo)
            if r >= 0:
                _columns(col, off, fix, rhs_v[r], i, indices, lo, hi, weights, task, raw_ptr[r],
                         raw_ptr[r + 1], raw_col, raw_val, nnz, b, r, overflow)


@njit(cache=True)
def _limit(weights, shifts, task, n):
    """a_ij - theta s_ij, the consistent weights of a row blended back towards eq. (13)'s by the largest
    theta <= 1 that keeps every weight >= 0, so that the matrix stays an M-matrix. Where the support is
    truncated (the free surface, a wall's corner) the full correction s_ij can exceed a_ij."""
    theta = 1.0
    for k in range(n):
        s = shifts[task, k]
        a = weights[task, k]
        if s > a and s > 0.0:
            theta = min(theta, a / s)
    for k in range(n):
        weights[task, k] -= theta * shifts[task, k]


@njit(cache=True)
def _columns(col, off, fix, bi, i, indices, lo, hi, weights, task, base, top, raw_col, raw_val, nnz, b, r,
             overflow):
    """Row r of the matrix from the weights of row i's pairs (``weights[task]``): a Dirichlet neighbour's
    value goes to b, a dummy's column is its parent's (its offset to b), the rest are entries, kept in
    column order. Not inlined: an inlined helper that takes arrays would alias them in ``_rows``' body."""
    ci = col[i]
    raw_col[base] = ci
    diag = 0.0
    m = 1
    ns = 0  # entries out of column order (a dummy's column is its parent's), kept from top down
    last = -1
    for k in range(lo, hi):
        aij = weights[task, k - lo]
        if aij == 0.0:
            continue
        j = indices[k]
        cj = col[j]
        if cj < 0:
            bi -= aij * fix[j]
            diag -= aij
        elif cj == ci:  # a dummy of i itself: P_j - P_i = off_j
            bi -= aij * off[j]
        else:
            bi -= aij * off[j]
            diag -= aij
            if base + m + ns == top:  # a support count that does not match these positions
                overflow[0] = True
                break
            if cj > last:
                raw_col[base + m] = cj
                raw_val[base + m] = aij
                m += 1
                last = cj
            else:
                ns += 1
                raw_col[top - ns] = cj
                raw_val[top - ns] = aij
    raw_val[base] = diag
    cnt = m
    if ns:
        cnt = _merge_side(raw_col, raw_val, base, m, top, ns)
    if diag == 0.0:  # isolated unknown: pin it to zero rather than hand PETSc an empty row
        raw_val[base] = -1.0  # L-space: +1 in A = -L
        cnt = 1
        bi = 0.0
    nnz[r] = cnt
    b[r] = bi


@njit(cache=True)
def _merge_side(raw_col, raw_val, base, m, top, ns):
    """Merge a raw row's out-of-order entries (``ns`` of them, stored from ``top`` down in arrival order)
    into its increasing ones (base + 1 .. base + m - 1), and sum the entries of one column (several dummies
    folding into one parent) in arrival order. A row has a few such entries: sorting only them and merging
    costs a pass, where an insertion sort of the whole row moved every entry they jumped. Returns the
    row's length, diagonal included."""
    side_col = np.empty(ns, raw_col.dtype)
    side_val = np.empty(ns)
    for q in range(ns):  # stable insertion sort of the few
        cv = raw_col[top - 1 - q]
        vv = raw_val[top - 1 - q]
        p = q - 1
        while p >= 0 and side_col[p] > cv:
            side_col[p + 1] = side_col[p]
            side_val[p + 1] = side_val[p]
            p -= 1
        side_col[p + 1] = cv
        side_val[p + 1] = vv
    i = base + m - 1
    k = ns - 1
    o = base + m + ns - 1
    while k >= 0:  # from the back: a column's increasing entry, which came first, stays before the others
        if i > base and raw_col[i] > side_col[k]:
            raw_col[o] = raw_col[i]
            raw_val[o] = raw_val[i]
            i -= 1
        else:
            raw_col[o] = side_col[k]
            raw_val[o] = side_val[k]
            k -= 1
        o -= 1
    w = base + 1
    for p in range(base + 2, base + m + ns):
        if raw_col[p] == raw_col[w]:
            raw_val[w] += raw_val[p]
        else:
            w += 1
            raw_col[w] = raw_col[p]
            raw_val[w] = raw_val[p]
    return w - base + 1


@njit(cache=True)
def _compact_in_place(raw_ptr, raw_col, raw_val, nnz, sign):
    """Close the gaps between the raw rows and move each diagonal (stored first) to its sorted place, as
    PETSc wants. In place, row after row: a row's entries only ever move left, onto entries already read,
    so the matrix costs one buffer (the neighbour list's size), not a raw one and a compact one."""
    nrow = nnz.size
    indptr = np.zeros(nrow + 1, np.int32)
    for r in range(nrow):
        base = raw_ptr[r]
        dcol = raw_col[base]
        dval = raw_val[base]
        out = indptr[r]
        placed = False
        for p in range(base + 1, base + nnz[r]):
            cp = raw_col[p]
            vp = raw_val[p]
            if not placed and cp > dcol:
                raw_col[out] = dcol
                raw_val[out] = sign * dval
                out += 1
                placed = True
            raw_col[out] = cp
            raw_val[out] = sign * vp
            out += 1
        if not placed:
            raw_col[out] = dcol
            raw_val[out] = sign * dval
            out += 1
        indptr[r + 1] = out
    return indptr


@njit(parallel=True, cache=True)
def _support_counts(x, rows, qpos, offsets, indices, r2max):
    """Neighbours inside the kernel support of each row: a row's length bound. The Verlet list's skin
    pairs would size the matrix buffer 40 % larger in 3D (79 entries a row for 57 on a lattice)."""
    out = np.empty(rows.size, np.int64)
    for r in prange(rows.size):
        i = rows[r]
        c = 0
        for k in range(offsets[qpos[r]], offsets[qpos[r] + 1]):
            d0, d1, d2 = offset(x, i, indices[k])
            if d0 * d0 + d1 * d1 + d2 * d2 < r2max:
                c += 1
        out[r] = c
    return out


def assemble(x, mass, rho, col, off, fix, rhs_rows, rows, qpos, nl, h, dwfac, eta2, row_start, lcorr=None,
             skip=None, support=None, moment=None, correction_out=None, det_min=DET_MIN, moment_out=None):
    """CSR (indptr, global cols, values) and b of A P = b, A = -L, b = -RHS, for the owned unknowns
    ``rows`` (particle indices, in row order); ``qpos[r]`` is the row of ``rows[r]`` in ``nl``.
    With ``lcorr`` (the correction matrices L_i, built without the neighbours flagged in ``skip``) the
    Laplacian is the first-order consistent one, blended back towards eq. (13) in a row where it would make
    a weight negative (``_limit``); ``moment`` (per particle), when the correction matrix's
    pass computed the first moments, spares ``first_moments``. ``support`` (per particle, self included),
    when the density pass at these positions counted it, spares the pass that sizes the rows.
    ``correction_out`` (per particle): the correction matrix of every row of ``nl``, as
    ``operators.correction_matrix`` builds it (without the neighbours in ``skip``, ``det_min``), from this
    pass over the pairs: a pass of its own cost 12 ms a step on the 58k tank (one core), this one adds
    about half of that. With ``moment_out`` as well (per particle) the Laplacian is the consistent one, its
    first moments from this pass too, written there: the separate pass of ``operators.correction_matrix``
    cost 41 ms a step on the 58k tank (one core)."""
    consistent = lcorr is not None
    if consistent and correction_out is not None:
        raise ValueError("ppe.assemble: pass lcorr (the consistent Laplacian with L already built) or "
                         "correction_out (L built here), not both")
    if moment_out is not None and correction_out is None:
        raise ValueError("ppe.assemble: moment_out needs correction_out: the first moments read L")
    if not consistent:
        moment = None
    elif moment is None:
        moment = np.zeros((x.shape[0], x.shape[1]))
        first_moments(x, mass, rho, lcorr, rows, qpos, nl.offsets, nl.indices, h, dwfac, eta2, moment)
    if skip is None:
        skip = np.zeros(x.shape[0], np.bool_)
    if support is None:
        support = np.zeros(x.shape[0], np.int64)
        support[rows] = _support_counts(x, rows, qpos, nl.offsets, nl.indices, 4.0 * h * h)
    counts = support[rows] + 1  # + the diagonal
    raw_ptr = np.zeros(rows.size + 1, np.int64)
    np.cumsum(counts, out=raw_ptr[1:])
    raw_col = np.empty(raw_ptr[-1], np.int32)  # PETSc's own indices are 32-bit: global columns fit
    raw_val = np.empty(raw_ptr[-1])
    nnz = np.empty(rows.size, np.int64)
    b = np.empty(rows.size)
    overflow = np.zeros(1, np.bool_)
    rowpos = np.full(nl.query.size, -1, np.int64)
    rowpos[qpos] = np.arange(rows.size)
    _rows(x, mass, rho, col, off, fix, rhs_rows, nl.query, rowpos, nl.offsets, nl.indices, h, dwfac, eta2,
          moment, skip, det_min, correction_out, moment_out, raw_ptr, raw_col, raw_val, nnz, b, overflow)
    if overflow[0]:
        raise ValueError("ppe.assemble: a row has more neighbours inside the support than `support` gives")
    indptr = _compact_in_place(raw_ptr, raw_col, raw_val, nnz, -1.0)
    return indptr, raw_col[: indptr[-1]], raw_val[: indptr[-1]], -b
