"""No-penetration guard: a moving particle may not come closer to a wall than half a spacing along the
wall particle's normal (numba)."""

import numpy as np
from numba import njit, prange

from ..kernel import offset, w

#: the closest a fluid particle may come to a wall particle along its normal, in dx: a wall particle sits
#: on the boundary and the fluid's own particles start half a spacing off it
MIN_GAP = 0.5


@njit(parallel=True, cache=True)
def keep_out(x, u, normal, kind, rows, offsets, indices, dx, erodible, moved):
    """For each row i, every wall/bed neighbour j whose footprint (0.8 dx about j, across its
    normal n_j) covers i and with (x_i - x_j).n_j < MIN_GAP dx pushes i back out to MIN_GAP dx along n_j
    and removes the velocity into the wall. The pressure keeps the fluid out in a resolved flow; this
    only catches what it does not (a jet into the foot of a pile, a particle squeezed through a gap of the
    wall lattice), which otherwise is lost inside the dummy layers or leaves the domain. ``moved[i]`` is
    the distance it was moved. With ``erodible`` the interface bed only stops motion into it, vertically (a
    bed is a height field), and moves nothing: water in a scour pit sits level with the pit's rim, and
    pushed out along the rim's MLS normals, or vertically where the rings round a pile meet the lattice at
    under a spacing, it was lifted every step until it piled up at 1.5 rho0 against the pile within 70
    steps. Where the sediment lies beside row i rather than under it (``_face``: a hole's steep side, the
    edge of the erodible region), its interface particles are a wall as well, with the face's normal as
    seen from i, and still columns (as walls alone, the floor at a cliff's foot let water sink into it):
    nothing else kept water out of the side of a 0.35 m cliff at the erodible region's edge in experiment
    5, where a TWP squeezed through the three spacings of sediment there into the void under the flume and
    fell out of the domain."""
    dim = x.shape[1]
    gap = MIN_GAP * dx
    for a in prange(rows.size):
        i = rows[a]
        s0 = s1 = s2 = 0.0  # the shift so far (no array per particle: most rows see no wall)
        f0 = f1 = f2 = 0.0
        side = False
        if erodible:
            f0, f1, f2, side = _face(x, kind, i, indices, offsets[a], offsets[a + 1], dx)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] != 2 and kind[j] != 4:  # WALL, BED
                continue
            bed = erodible and kind[j] == 4
            for mode in range(2 if bed and side else 1):  # a bed particle: its column, then the face
                column = bed and mode == 0
                if column:
                    n0, n1, n2 = 0.0, 0.0, 1.0
                    if dim == 2:
                        n0, n1, n2 = 0.0, 1.0, 0.0
                elif bed:
                    n0, n1, n2 = f0, f1, f2
                else:
                    n0, n1 = normal[j, 0], normal[j, 1]
                    n2 = normal[j, 2] if dim == 3 else 0.0
                if n0 * n0 + n1 * n1 + n2 * n2 < 0.25:
                    continue
                d0, d1, d2 = offset(x, i, j)
                d0 += s0
                d1 += s1
                d2 += s2
                dn = d0 * n0 + d1 * n1 + d2 * n2
                # beside a higher column is not in it, nor is the far side of a trench behind a face
                if dn >= gap or dn < (-0.5 if bed else -2.0) * dx:
                    continue
                t0, t1, t2 = d0 - dn * n0, d1 - dn * n1, d2 - dn * n2
                if t0 * t0 + t1 * t1 + t2 * t2 > 0.64 * dx * dx:  # 0.8 dx: a square lattice (0.71 dx), seams
                    continue
                if not column:
                    s0 += (gap - dn) * n0
                    s1 += (gap - dn) * n1
                    s2 += (gap - dn) * n2
                un = u[i, 0] * n0 + u[i, 1] * n1 + (u[i, 2] * n2 if dim == 3 else 0.0)
                if un < 0.0:
                    u[i, 0] -= un * n0
                    u[i, 1] -= un * n1
                    if dim == 3:
                        u[i, 2] -= un * n2
        x[i, 0] += s0
        x[i, 1] += s1
        if dim == 3:
            x[i, 2] += s2
        moved[i] = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)


#: the sediment is beside a row, not under it, where the direction away from it leans more than 60 degrees
#: from the vertical (the repose angle is 30-40 degrees: only a cliff the bed model cannot relax is steeper)
FACE_NZ = 0.5
#: and where it is one-sided: the direction's length over the sum of the weights (0 in a slot between two
#: faces, 1 with every sediment particle on one side)
FACE_CLARITY = 0.3


@njit(inline="always", cache=True)
def _face(x, kind, i, indices, lo, hi, dx):
    """Unit direction away from the sediment (BED, BED_DUMMY) within 1.5 dx of row i, weighted by
    1.5 dx - r, and whether it is a side face (``FACE_NZ``, ``FACE_CLARITY``). Scalars: the guard's rows
    are many, the faces few."""
    dim = x.shape[1]
    reach = 1.5 * dx
    g0 = g1 = g2 = 0.0
    wsum = 0.0
    for k in range(lo, hi):
        j = indices[k]
        if kind[j] != 4 and kind[j] != 5:  # BED, BED_DUMMY
            continue
        d0, d1, d2 = offset(x, i, j)
        r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if r >= reach or r == 0.0:
            continue
        wt = (reach - r) / r
        g0 += wt * d0
        g1 += wt * d1
        g2 += wt * d2
        wsum += wt * r
    glen = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    if wsum == 0.0 or glen < FACE_CLARITY * wsum:
        return 0.0, 0.0, 0.0, False
    up = g2 if dim == 3 else g1
    return g0 / glen, g1 / glen, g2 / glen, up < FACE_NZ * glen


@njit(cache=True)
def _touching(kind, offsets, indices, n_rows):
    """Rows whose list holds a wall or bed particle."""
    out = np.zeros(n_rows, np.bool_)
    for a in range(n_rows):
        for k in range(offsets[a], offsets[a + 1]):
            if kind[indices[k]] == 2 or kind[indices[k]] == 4:  # WALL, BED
                out[a] = True
                break
    return out


@njit(cache=True)
def _gather_rows(offsets, indices, pick, sub_offsets):
    out = np.empty(sub_offsets[-1], indices.dtype)
    for b in range(pick.size):
        src = offsets[pick[b]]
        for k in range(sub_offsets[b + 1] - sub_offsets[b]):
            out[sub_offsets[b] + k] = indices[src + k]
    return out


def wall_rows(kind, rows, offsets, indices):
    """The rows (and their lists, as a CSR of their own) that ``keep_out`` can act on: those with a wall
    or bed particle in their neighbour list. Built with the list, it holds until the next build (the walls
    stay put, and the list's radius is wider than the guard's reach), and spares the interior's rows: 4 of
    6 ms on the 58k tank."""
    pick = np.flatnonzero(_touching(kind, offsets, indices, rows.size))
    sub_offsets = np.zeros(pick.size + 1, np.int64)
    np.cumsum(offsets[pick + 1] - offsets[pick], out=sub_offsets[1:])
    return rows[pick], sub_offsets, _gather_rows(offsets, indices, pick, sub_offsets)


@njit(inline="always", cache=True)
def _fluid_weight(x, mass, rho, kind, i, j, h_inv, wfac, r2max):
    """V_j W_ij of a water neighbour j of wall particle i (0 for other kinds and beyond the support)."""
    if kind[j] > 1:  # FLUID, TURBID only
        return 0.0
    r2 = 0.0
    for d in range(x.shape[1]):
        t = x[i, d] - x[j, d]
        r2 += t * t
    if r2 >= r2max:
        return 0.0
    return w(np.sqrt(r2), h_inv, wfac) * mass[j] / rho[j]


@njit(inline="always", cache=True)
def log_law_u_star(speed, zp, ks, nu, kappa):
    """u* of the log law through |u_t| = speed at the height zp: u* = kappa speed / ln(zp/z0), z0 = k_s/30
    (rough) or nu/(9 u*) (smooth, solved by fixed-point iteration)."""
    u_star = kappa * speed / 10.0
    for _ in range(30):
        z0 = ks / 30.0 if ks > 0.0 else nu / (9.0 * u_star)
        u_star = kappa * speed / np.log(max(zp / z0, 1.0 + 1e-9))
    return u_star


@njit(parallel=True, cache=True)
def log_law_bed(x, u, mass, rho, kind, normal, rows, offsets, indices, h, wfac, nu, ks, rho0, kappa, u_wall,
                tau_wall):
    """Log-law wall function on the bed (wall particles with an upward normal): the water's tangential
    velocity u_t at the wall particle (Shepard) at its mean height z_p gives u* = kappa |u_t| / ln(z_p/z0),
    z0 = k_s/30 or nu/(9 u*) (SPEC 9.4's wall function). The wall then moves, for the viscous and velocity-
    gradient sums only, at u_t - (u*/kappa) t: one spacing above it the SPH gradient reads the log law's
    du/dz = u*/(kappa z), not |u_t|/z; and it carries the stress tau_xz = rho0 u*^2 t, so that the stress
    divergence of the first water layer sees the bed's friction rather than a jump to zero."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(rows.size):
        i = rows[a]
        if (kind[i] != 2 and kind[i] != 4) or normal[i, dim - 1] < 0.99:
            continue
        s = 0.0
        zs = 0.0
        ut = np.zeros(dim - 1)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            wv = _fluid_weight(x, mass, rho, kind, i, j, h_inv, wfac, r2max)
            s += wv
            zs += wv * (x[j, dim - 1] - x[i, dim - 1])
            for d in range(dim - 1):
                ut[d] += wv * u[j, d]
        if s <= 0.0:
            continue
        zp = zs / s
        speed = 0.0
        for d in range(dim - 1):
            ut[d] /= s
            speed += ut[d] * ut[d]
        speed = np.sqrt(speed)
        if speed <= 0.0 or zp <= 0.0:
            continue
        u_star = log_law_u_star(speed, zp, ks, nu, kappa)
        for d in range(dim - 1):
            tdir = ut[d] / speed
            u_wall[i, d] = ut[d] - u_star / kappa * tdir
            tau_wall[i, d, dim - 1] = rho0 * u_star * u_star * tdir
            tau_wall[i, dim - 1, d] = rho0 * u_star * u_star * tdir


@njit(parallel=True, cache=True)
def balance_bed_stress(x, mass, rho, kind, normal, tau, rows, offsets, indices, h, wfac):
    """The stress divergence of the water next to a wall reads the pair mean (tau_wall + tau_i)/2, so a
    wall that is to exert tau_b carries 2 tau_b - tau_1, tau_1 the water's stress at it (Shepard): the
    bed then takes out of the flow exactly rho u*^2 per unit area (``log_law_bed`` put tau_b in ``tau``)."""
    dim = x.shape[1]
    h_inv = 1.0 / h
    r2max = 4.0 * h * h
    for a in prange(rows.size):
        i = rows[a]
        if (kind[i] != 2 and kind[i] != 4) or normal[i, dim - 1] < 0.99:
            continue
        s = 0.0
        t1 = np.zeros(dim - 1)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            wv = _fluid_weight(x, mass, rho, kind, i, j, h_inv, wfac, r2max)
            s += wv
            for d in range(dim - 1):
                t1[d] += wv * tau[j, d, dim - 1]
        if s <= 0.0:
            continue
        for d in range(dim - 1):
            v = 2.0 * tau[i, d, dim - 1] - t1[d] / s
            tau[i, d, dim - 1] = v
            tau[i, dim - 1, d] = v
