"""Numba kernels on the bed particles: MLS normals (SPEC 9.3), the near-bed water velocity and the bed
shear stress (Wang et al. 2018 eq. (23), SPEC 9.4), the erosion criterion (eq. (21)/(22), SPEC 9.5) and
the searches the relabelling of the bed's layers needs. Rows and CSR lists as everywhere: ``rows[a]``'s
neighbours are ``indices[offsets[a]:offsets[a+1]]``."""

import numpy as np
from numba import njit, prange

from ..boundaries.walls import log_law_u_star
from ..kernel import dist2, w
from .threshold import dey_ratio

BED = 4  # kinds.BED (numba sees literals)


@njit(cache=True)
def _plane_normal(x, i, js, ws, dim, sag):
    """Weighted least-squares plane z = c0 + c.(x - x_i) through the points ``js`` (weights ``ws``), its
    upward unit normal; (0, .., 1) when the fit is ill-posed (too few points, cond(A) > 1e6) or the
    weighted mean height of the other points is more than ``sag`` over the particle: it lies in a pit, whose
    bottom faces up (fitted to the pit's sides, the bottom of a pit beside the pile leaned 35-55 degrees,
    failed as beyond repose at zero stress, and the pit drilled down to the floor in four steps)."""
    m = dim
    a = np.zeros((m, m))
    b = np.zeros(m)
    for k in range(js.size):
        j = js[k]
        row = np.empty(m)
        row[0] = 1.0
        for d in range(dim - 1):
            row[d + 1] = x[j, d] - x[i, d]
        for p in range(m):
            b[p] += ws[k] * row[p] * x[j, dim - 1]
            for q in range(m):
                a[p, q] += ws[k] * row[p] * row[q]
    n = np.zeros(dim)
    n[dim - 1] = 1.0
    if js.size < dim + 1 or np.linalg.cond(a) > 1e6:
        return n
    zs = 0.0
    ws_other = 0.0
    for k in range(js.size):
        if js[k] != i:
            zs += ws[k] * x[js[k], dim - 1]
            ws_other += ws[k]
    if ws_other > 0.0 and zs / ws_other - x[i, dim - 1] > sag:
        return n
    c = np.linalg.solve(a, b)
    s = 1.0
    for d in range(dim - 1):
        s += c[d + 1] * c[d + 1]
    s = np.sqrt(s)
    for d in range(dim - 1):
        n[d] = -c[d + 1] / s
    n[dim - 1] = 1.0 / s
    return n


@njit(parallel=True, cache=True)
def mls_normals(x, kind, rows, offsets, indices, h, wfac, sag, normal):
    """Unit normal of every interface bed row: the plane fitted by weighted least squares (W(r, h)) to its
    interface neighbours within 2h, itself included (SPEC 9.3); vertical in a pit (``_plane_normal``)."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(rows.size):
        i = rows[a]
        if kind[i] != BED:
            continue
        lo, hi = offsets[a], offsets[a + 1]
        js = np.empty(hi - lo, np.int64)
        ws = np.empty(hi - lo)
        cnt = 0
        for k in range(lo, hi):
            j = indices[k]
            if kind[j] != BED:
                continue
            r2 = dist2(x, i, j)
            if r2 >= r2max:
                continue
            js[cnt] = j
            ws[cnt] = w(np.sqrt(r2), h_inv, wfac)
            cnt += 1
        n = _plane_normal(x, i, js[:cnt], ws[:cnt], dim, sag)
        for d in range(dim):
            normal[i, d] = n[d]


@njit(parallel=True, cache=True)
def near_bed_velocity(x, u, kind, normal, rows, offsets, indices, h, wfac, u_out, zp_out):
    """Shepard mean of the water's (fluid and TWP) velocity at every interface bed row, and the mean
    distance z_p of that water from the bed along the normal (SPEC 9.4); z_p = 0 where none is near."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(rows.size):
        i = rows[a]
        if kind[i] != BED:
            continue
        s = 0.0
        zs = 0.0
        acc = np.zeros(dim)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] > 1:  # FLUID, TURBID
                continue
            r2 = 0.0
            dn = 0.0
            for d in range(dim):
                t = x[j, d] - x[i, d]
                r2 += t * t
                dn += t * normal[i, d]
            if r2 >= r2max:
                continue
            wj = w(np.sqrt(r2), h_inv, wfac)
            s += wj
            zs += wj * dn
            for d in range(dim):
                acc[d] += wj * u[j, d]
        if s > 0.0:
            for d in range(dim):
                u_out[i, d] = acc[d] / s
            zp_out[i] = zs / s
        else:
            for d in range(dim):
                u_out[i, d] = 0.0
            zp_out[i] = 0.0


@njit(cache=True)
def _downslope(n, axis):
    """Unit vector in the bed plane along the projection of ``axis`` (-1: steepest descent), pointing
    down the slope; zero on a flat bed (for the steepest descent) or a degenerate projection."""
    dim = n.shape[0]
    v = np.zeros(dim)
    if axis < 0:
        v[dim - 1] = -1.0
    else:
        v[axis] = 1.0
    vn = 0.0
    for d in range(dim):
        vn += v[d] * n[d]
    s = 0.0
    for d in range(dim):
        v[d] -= vn * n[d]
        s += v[d] * v[d]
    if s < 1e-24:
        return np.zeros(dim)
    s = np.sqrt(s)
    sign = -1.0 if v[dim - 1] > 0.0 else 1.0
    for d in range(dim):
        v[d] *= sign / s
    return v


@njit(parallel=True, cache=True)
def erosion_criterion(x, kind, normal, u_bed, zp, rows, axis, radius, z_floor, rho_w, kappa, nu, ks, tan_phi,
                      eta, shear_law, slope_law, tau_out, ratio_out, tdir_out):
    """tau_b at every interface bed row, and Dey's factor at those above ``z_floor`` and within ``radius``
    of the vertical ``axis`` (2D: of x = axis[0]; inf elsewhere: they never erode). ``shear_law`` 0: eq. (23),
    tau_b = rho (kappa u_b)^2 (D cancels); 1: the log-law wall function tau_b = rho (kappa u_b /
    ln(z_p/z0))^2, z0 = k_s/30 or nu/(9 u*). ``slope_law`` 0: eq. (21) with the flow's own direction
    (SPEC 9.2's vector form); 1: eq. (22), gamma = 0 (the flow taken along the streamwise downslope); 2:
    no slope correction. The particle erodes where tau_out >= tau_c * ratio_out."""
    dim = x.shape[1]
    for a in prange(rows.size):
        i = rows[a]
        tau_out[i] = 0.0
        ratio_out[i] = np.inf
        if kind[i] != BED:
            continue
        n = normal[i].copy()
        un = 0.0
        for d in range(dim):
            un += u_bed[i, d] * n[d]
        ut = np.empty(dim)
        ub = 0.0
        for d in range(dim):
            ut[d] = u_bed[i, d] - un * n[d]
            ub += ut[d] * ut[d]
        ub = np.sqrt(ub)
        if ub > 1e-12:
            t = ut / ub
        else:
            t = _downslope(n, -1)
        for d in range(dim):
            tdir_out[i, d] = t[d]
        if shear_law == 0:
            tau_out[i] = rho_w * (kappa * ub) ** 2
        elif zp[i] > 0.0 and ub > 0.0:
            u_star = log_law_u_star(ub, zp[i], ks, nu, kappa)
            tau_out[i] = rho_w * u_star * u_star
        r2 = 0.0
        for d in range(dim - 1):
            r2 += (x[i, d] - axis[d]) ** 2
        if r2 >= radius * radius or x[i, dim - 1] < z_floor:
            continue  # the margin and the floor: their stress is known, they never erode
        if slope_law == 0:
            ratio_out[i] = dey_ratio(n, t, tan_phi, eta)
        elif slope_law == 1:
            ratio_out[i] = dey_ratio(n, _downslope(n, 0), tan_phi, eta)
        else:
            ratio_out[i] = 1.0


@njit(parallel=True, cache=True)
def settling(x, kind, tau_b, rows, offsets, indices, dx, tau_max, out):
    """``out[a]``: for a TWP row, the interface particle it settles on, else -1: the nearest one within
    1.5 dx and at least dx/4 under it whose column has room and calm (``_site_ok``) for the site one spacing
    over it, where the TWP will sit."""
    dim = x.shape[1]
    for a in prange(rows.size):
        i = rows[a]
        out[a] = -1
        if kind[i] != 1:  # TURBID
            continue
        best_r2 = (1.5 * dx) ** 2
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] != BED or tau_b[j] >= tau_max or x[i, dim - 1] - x[j, dim - 1] < 0.25 * dx:
                continue
            r2 = dist2(x, i, j)
            if r2 < best_r2 and _site_ok(x, kind, tau_b, offsets, indices, a, i, j, dx, tau_max):
                best_r2 = r2
                out[a] = j


@njit(inline="always", cache=True)
def _site_ok(x, kind, tau_b, offsets, indices, a, i, j, dx, tau_max):
    """The site over interface particle ``j`` (of TWP ``i``, row ``a``) is free, no particle but ``i``
    within dx/2 (over an interface particle on a hole's wall lies the wall's next particle; a deposit on
    another TWP buried it, cut off from the water, and it fell through the dormant bed), and calm: every
    interface particle the TWP sees within 1.5 dx of it, ``j`` included, has its bed stress under
    ``tau_max`` (the TWP's list reaches 2h plus the skin, 2.65 dx: most of that disc, all of it over a
    TWP straight over its site). The support alone is not enough: at the bottom of a hole it is
    sheltered, and a deposit refilling the hole met the surface's stress and was eroded again at once."""
    dim = x.shape[1]
    for k in range(offsets[a], offsets[a + 1]):
        m = indices[k]
        if m == i:
            continue
        r2 = 0.0
        for d in range(dim):
            site = x[j, d] + (dx if d == dim - 1 else 0.0)
            r2 += (x[m, d] - site) ** 2
        if r2 < 0.25 * dx * dx or (kind[m] == BED and r2 < 2.25 * dx * dx and tau_b[m] >= tau_max):
            return False
    return True


@njit(parallel=True, cache=True)
def near_water(x, kind, rows, offsets, indices, r2max, out):
    """``out[a]``: a fluid or TWP particle lies within sqrt(r2max) of rows[a]."""
    for a in prange(rows.size):
        i = rows[a]
        hit = False
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] > 1:
                continue
            r2 = dist2(x, i, j)
            if r2 < r2max:
                hit = True
                break
        out[a] = hit


@njit(parallel=True, cache=True)
def nearest_of_kind(x, kind, gid, rows, offsets, indices, target, r2max, out):
    """``out[a]``: the nearest particle of kind ``target`` to rows[a] within sqrt(r2max) (ties: the lower
    global id, so every rank count picks the same), else -1."""
    for a in prange(rows.size):
        i = rows[a]
        best = -1
        best_r2 = r2max
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] != target or j == i:
                continue
            r2 = dist2(x, i, j)
            if r2 < best_r2 - 1e-12 * r2max or (best >= 0 and abs(r2 - best_r2) <= 1e-12 * r2max
                                                and gid[j] < gid[best]):
                best, best_r2 = j, r2
        out[a] = best
