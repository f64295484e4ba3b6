"""No-penetration guard: a moving particle may not come closer to a wall than half a spacing along the
wall particle's normal (numba)."""

import numpy as np
from numba import njit, prange

from ..kernel import offset, w

#: the closest a fluid particle may come to a wall particle along its normal, in dx: a wall particle sits
#: on the boundary and the fluid's own particles start half a spacing off it
MIN_GAP = 0.5


@njit(parallel=True, cache=True)
def keep_out(x, u, normal, kind, rows, offsets, indices, dx, erodible, moved, margin):
    """For each row i, every wall/bed neighbour j whose footprint (0.8 dx about j, across its
    normal n_j) covers i and with (x_i - x_j).n_j < MIN_GAP dx pushes i back out to MIN_GAP dx along n_j
    and removes the velocity into the wall. The pressure keeps the fluid out in a resolved flow; this
    only catches what it does not (a jet into the foot of a pile, a particle squeezed through a gap of the
    wall lattice), which otherwise is lost inside the dummy layers or leaves the domain. ``moved[i]`` is
    the distance it was moved. With ``erodible`` the interface bed only stops motion into it, vertically (a
    bed is a height field), and moves nothing: water in a scour pit sits level with the pit's rim, and
    pushed out along the rim's MLS normals, or vertically where the rings round a pile meet the lattice at
    under a spacing, it was lifted every step until it piled up at 1.5 rho0 against the pile within 70
    steps. What does get into the sediment, where it stands beside the water rather than under it, is
    pushed back out of a sphere of ``DUMMY_EXCLUSION`` dx round every bed dummy and of ``MARGIN_EXCLUSION``
    dx round every interface particle of the margin's side (``margin``: the axis (x, y), the erodible
    radius beyond which the bed never erodes, and the height under which its particles stand in a hole's
    side: a cliff once a hole reaches the edge), and loses its velocity towards each. Water in a resolved
    flow never comes that close (a bed particle with water within 1.5 dx is interface, and the interface
    is a spacing in front of its first dummies), and neither lattice of spheres leaves a gap. In
    experiment 5 a TWP squeezed through the margin's three spacings into the void under the flume and
    fell out of the domain; with the dummies' spheres alone, one that got in turned the dummies round it
    into interface (water within 1.5 dx) and burrowed through; guards that took the face's plane at the
    TWP (a colour gradient, its interface neighbours' covariance) missed a jagged face."""
    dim = x.shape[1]
    gap = MIN_GAP * dx
    for a in prange(rows.size):
        i = rows[a]
        s0 = s1 = s2 = 0.0  # the shift so far (no array per particle: most rows see no wall)
        if erodible:
            s0, s1, s2 = _out_of_the_sediment(x, u, kind, i, indices, offsets[a], offsets[a + 1], dx, margin)
        for k in range(offsets[a], offsets[a + 1]):
            j = indices[k]
            if kind[j] != 2 and kind[j] != 4:  # WALL, BED
                continue
            column = erodible and kind[j] == 4
            if column:
                n0, n1, n2 = 0.0, 0.0, 1.0
                if dim == 2:
                    n0, n1, n2 = 0.0, 1.0, 0.0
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
            if dn >= gap or dn < (-0.5 if column else -2.0) * dx:  # beside a higher column is not in it
                continue
            t0, t1, t2 = d0 - dn * n0, d1 - dn * n1, d2 - dn * n2
            if t0 * t0 + t1 * t1 + t2 * t2 > 0.64 * dx * dx:  # 0.8 dx: a square lattice (0.71 dx), seams
                continue
            if not column:
                s0 += (gap - dn) * n0
                s1 += (gap - dn) * n1
                s2 += (gap - dn) * n2
            _stop_into(u, i, n0, n1, n2)
        x[i, 0] += s0
        x[i, 1] += s1
        if dim == 3:
            x[i, 2] += s2
        moved[i] = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)


@njit(cache=True)
def _stop_into(u, i, n0, n1, n2):
    """Row i loses its velocity into a surface whose outward normal is n, if it moves into it. Not inlined:
    an inlined helper given arrays aliases them in the caller."""
    un = u[i, 0] * n0 + u[i, 1] * n1 + (u[i, 2] * n2 if u.shape[1] == 3 else 0.0)
    if un < 0.0:
        u[i, 0] -= un * n0
        u[i, 1] -= un * n1
        if u.shape[1] == 3:
            u[i, 2] -= un * n2


#: the radius, in dx, of the sphere round a bed dummy that water may not enter: past the half-diagonal of
#: the dummy lattice (0.71 dx) and of its half-spacing slab (0.87 dx), short of where a water particle half
#: a spacing off the interface sits (1.5 dx from the dummy under it)
DUMMY_EXCLUSION = 0.9
#: and round an interface particle in the side of the margin: past the half-diagonal of its lattice
MARGIN_EXCLUSION = 0.75


@njit(cache=True)
def _out_of_the_sediment(x, u, kind, i, indices, lo, hi, dx, margin):
    """The shift that takes row i out of the sphere round each bed dummy (``DUMMY_EXCLUSION``) and each
    interface particle in the margin's side (``MARGIN_EXCLUSION``; ``keep_out``) in its list, one after the
    other, each from where the ones before left it, removing its velocity towards each one it was in.
    Not inlined: an inlined helper given arrays aliases them in the caller."""
    dim = x.shape[1]
    s0 = s1 = s2 = 0.0
    for k in range(lo, hi):
        j = indices[k]
        if kind[j] == 5:  # BED_DUMMY
            reach = DUMMY_EXCLUSION * dx
        elif kind[j] == 4 and x[j, dim - 1] < margin[3]:  # BED, under the bed's surface
            r2 = (x[j, 0] - margin[0]) ** 2 + ((x[j, 1] - margin[1]) ** 2 if dim == 3 else 0.0)
            if r2 < margin[2] * margin[2]:
                continue
            reach = MARGIN_EXCLUSION * dx
        else:
            continue
        d0, d1, d2 = offset(x, i, j)
        d0 += s0
        d1 += s1
        d2 += s2
        r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if r >= reach or r == 0.0:
            continue
        n0, n1, n2 = d0 / r, d1 / r, d2 / r
        s0 += (reach - r) * n0
        s1 += (reach - r) * n1
        s2 += (reach - r) * n2
        _stop_into(u, i, n0, n1, n2)
    return s0, s1, s2


def margin_of(erosion, dx: float) -> np.ndarray:
    """``keep_out``'s ``margin``: the erodible region's axis and radius, and half a spacing under the bed's
    surface (z = 0); nothing (an infinite radius) without an erodible bed."""
    if erosion is None:
        return np.array([0.0, 0.0, np.inf, 0.0])
    axis = np.zeros(2)
    axis[: erosion.axis.size] = erosion.axis
    return np.array([axis[0], axis[1], erosion.radius, -0.5 * dx])


@njit(cache=True)
def _touching(kind, offsets, indices, n_rows):
    """Rows whose list holds a wall, bed or bed dummy particle."""
    out = np.zeros(n_rows, np.bool_)
    for a in range(n_rows):
        for k in range(offsets[a], offsets[a + 1]):
            kj = kind[indices[k]]
            if kj == 2 or kj == 4 or kj == 5:  # WALL, BED, BED_DUMMY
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
    """The rows (and their lists, as a CSR of their own) that ``keep_out`` can act on: those with a wall,
    bed or bed dummy particle in their neighbour list. Built with the list, it holds until the next build
    (the walls stay put, and the list's radius is wider than the guard's reach), and spares the interior's
    rows: 4 of 6 ms on the 58k tank."""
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
