"""Flume scene: a bed and side walls along an open channel with an inlet and an outlet buffer
(``pisph.boundaries.openbc``), optionally a vertical circular cylinder standing on the bed and a region
of the bed marked erodible (kind BED / BED_DUMMY) for the sediment model.
"""

from __future__ import annotations

import math

import numpy as np

from .. import kinds
from ..boundaries.openbc import inflow_profile, layout
from ..case import CaseError
from .lattice import CLOSED, OPEN_HI, PERIODIC, Walls, box_walls, grid

#: around the cylinder the water and the bed sit on rings r = R + k dx (k = 1 .. RINGS) instead of the
#: square lattice, which is cut at r = R + (RINGS + 1/2) dx: a lattice cut at the surface itself leaves
#: gaps and overlaps of up to a spacing at the wall, the foot of the pile starts 10 % too light or 1 %
#: too dense, and the first step blows a 0.2 m/s jet out of it
RINGS = 2
#: the packing moves the water only this many spacings round the pile: its sweeps spread the seam's
#: disorder to ~16 dx from the face and moved the water beyond by under 0.003 dx (roulund2005_coarse)
#: when they ran over the whole flume, which for the paper's took 110 s before every run (now 21 s)
PACK_REACH = 24


def wall_height(case) -> float:
    gp, dx = case.geometry.params, case.discretisation.dx
    top = gp["wall_height"] if gp["wall_height"] is not None else 1.3 * gp["water_depth"]
    return dx * math.ceil(top / dx - 1e-9)


def check(case) -> None:
    """Geometry errors that need dx (the [geometry] section is validated before [discretisation])."""
    gp, dx, h = case.geometry.params, case.discretisation.dx, case.h
    lay = layout(case)
    if lay.thickness < 2.0 * h - 1e-12:
        raise CaseError(f"{case.path}: key 'geometry.buffer_layers' = {gp['buffer_layers']} gives an inlet/"
                        f"outlet buffer of {lay.thickness:.4g} m, thinner than the kernel support 2h = "
                        f"{2 * h:.4g} m; allowed: buffer_layers >= {math.ceil(2 * h / dx - 1e-9)}")
    if lay.depth < 3 * dx:
        raise CaseError(f"{case.path}: key 'geometry.water_depth' = {gp['water_depth']:g} m holds fewer than "
                        f"3 particle layers at dx = {dx:g} m; allowed: water_depth >= {3 * dx:g} m")
    if case.dim == 3 and gp["cylinder_diameter"] is not None:
        R, xc, yc = 0.5 * gp["cylinder_diameter"], cylinder_x(case), cylinder_y(case)
        W = gp["width"]
        margin = 2.0 * h
        if not (lay.x_in + margin <= xc - R and xc + R <= lay.x_out - margin):
            raise CaseError(f"{case.path}: the cylinder (key 'geometry.cylinder_x' = {xc:g} m, diameter "
                            f"{2 * R:g} m) does not fit between the inlet at x = 0 and the outlet at x = "
                            f"{lay.x_out:g} m with 2h = {margin:.3g} m of water on each side; allowed: "
                            f"{R + margin:.4g} <= cylinder_x <= {lay.x_out - R - margin:.4g}")
        if gp["side_walls"] and not (margin <= yc - R and yc + R <= W - margin):
            raise CaseError(f"{case.path}: the cylinder (key 'geometry.cylinder_y' = {yc:g} m, diameter "
                            f"{2 * R:g} m) does not fit between the side walls at y = 0 and {W:g} m; "
                            f"allowed: "
                            f"{R + margin:.4g} <= cylinder_y <= {W - R - margin:.4g}")
        if R < 2 * dx:
            raise CaseError(f"{case.path}: key 'geometry.cylinder_diameter' = {2 * R:g} m is under 4 dx; "
                            f"allowed: cylinder_diameter >= {4 * dx:g} m at dx = {dx:g} m")
    if case.sediment is not None and case.sediment.bed_depth < layers_depth(case):
        raise CaseError(f"{case.path}: key 'sediment.bed_depth' = {case.sediment.bed_depth:g} m is thinner "
                        f"than the bed's wall layers and one erodible layer; allowed: bed_depth >= "
                        f"{layers_depth(case):g} m (wall_layers * dx)")
    inflow_profile(case)  # a table that does not cover the depth fails here


def layers_depth(case) -> float:
    return case.discretisation.wall_layers * case.discretisation.dx


def cylinder_x(case) -> float:
    gp = case.geometry.params
    return gp["cylinder_x"] if gp["cylinder_x"] is not None else 0.45 * layout(case).x_out


def cylinder_y(case) -> float:
    gp = case.geometry.params
    return gp["cylinder_y"] if gp["cylinder_y"] is not None else 0.5 * gp["width"]


def cylinder_walls(xc: float, yc: float, R: float, dx: float, layers: int, z_top: float,
                   buried: int = 0) -> Walls:
    """Rings of particles on the cylinder surface r = R (wall) and at R - m dx inside (dummies), one ring
    every dx in z from the bed's lowest dummy layer up to ``z_top``; each ring has round(2 pi r / dx)
    particles, one of the outer ring on the upstream stagnation line (theta = pi). A dummy's parent is
    the outer-ring particle at the nearest angle on its level, or at z = 0 below the bed, where the
    outer ring is dummy too. With ``buried`` > 0 (an erodible bed) the pile goes on ``buried`` levels
    deeper, BURIED (asleep) until the scour comes near; every outer-ring particle then has its radial
    normal, which it keeps when the scour uncovers it and it turns wall."""
    levels = np.arange(-(layers - 1) - buried, int(round(z_top / dx)) + 1)
    radii = [R - m * dx for m in range(layers) if R - m * dx >= 0.25 * dx]
    sizes = [max(1, int(round(2 * math.pi * r / dx))) for r in radii]
    block = sum(sizes)  # particles per level; the outer ring comes first in each level's block
    n0 = sizes[0]
    xs, kind, normal, parent = [], [], [], []
    for lev in levels:
        for m, (r, n) in enumerate(zip(radii, sizes, strict=True)):
            th = math.pi + 2 * math.pi * np.arange(n) / n
            xs.append(np.column_stack([xc + r * np.cos(th), yc + r * np.sin(th), np.full(n, lev * dx)]))
            nrm = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)])
            is_wall = m == 0 and lev >= 0
            k = kinds.BURIED if lev < -(layers - 1) else (kinds.WALL if is_wall else kinds.DUMMY)
            kind.append(np.full(n, k, np.int8))
            # a dummy's normal points at its parent; under an erodible bed the outer ring's is radial
            normal.append(nrm if is_wall or (m == 0 and buried > 0) else -nrm)
            j = np.mod(np.round((th - math.pi) / (2 * math.pi / n0)).astype(np.int64), n0)
            first = (max(lev, 0) - levels[0]) * block
            parent.append(np.full(n, -1, np.int64) if is_wall or k == kinds.BURIED else first + j)
    return Walls(np.concatenate(xs), np.concatenate(kind), np.concatenate(normal), np.concatenate(parent))


def _drop(walls: Walls, keep: np.ndarray) -> Walls:
    """Walls without the particles not in ``keep``; a dummy whose parent goes goes with it."""
    keep = keep & ((walls.parent < 0) | keep[np.maximum(walls.parent, 0)])
    new_index = np.cumsum(keep) - 1
    parent = np.where(walls.parent >= 0, new_index[np.maximum(walls.parent, 0)], -1)[keep]
    return Walls(walls.x[keep], walls.kind[keep], walls.normal[keep], parent)


def _join(a: Walls, b: Walls) -> Walls:
    parent_b = np.where(b.parent >= 0, b.parent + a.x.shape[0], -1)
    return Walls(np.concatenate([a.x, b.x]), np.concatenate([a.kind, b.kind]),
                 np.concatenate([a.normal, b.normal]), np.concatenate([a.parent, parent_b]))


def build(case, pack: bool = True):
    """The flume: x in [0, length) water, the inlet buffer below x = 0 and the outlet buffer from x = length,
    a bed (wall particles at z = 0, the datum of every height) running under both buffers, side walls
    (3D) and the optional cylinder. ``pack`` False skips the packing round the cylinder (the particle
    count is the same: for estimates)."""
    from .scenes import Scene

    check(case)
    dim, dx, g, rho0 = case.dim, case.discretisation.dx, case.physics.gravity[-1], case.physics.rho0
    gp, layers = case.geometry.params, case.discretisation.wall_layers
    lay = layout(case)
    prof = inflow_profile(case)
    side = dim == 3 and gp["side_walls"]
    nb = gp["buffer_layers"]
    pad = nb + layers  # the bed runs this many spacings beyond each buffer
    nx = int(round(lay.x_out / dx))
    total = [dx * (nx + 2 * pad)]
    if dim == 3:
        total.append(dx * max(1, round(gp["width"] / dx)))
    modes = [PERIODIC] + ([CLOSED if side else PERIODIC] if dim == 3 else []) + [OPEN_HI]
    walls = box_walls(total + [wall_height(case)], dx, layers, modes)
    walls.x[:, 0] -= pad * dx
    nz = int(round(lay.depth / dx))
    counts, origin = [nx + 2 * nb], [-nb * dx + 0.5 * dx]
    if dim == 3:
        counts.append(int(round(total[1] / dx)) - (1 if side else 0))
        origin.append(dx if side else 0.5 * dx)
    water = grid(counts + [nz], dx, origin + [dx])
    xw = water[:, 0]
    wkind = np.where(xw < lay.x_in, kinds.INLET, np.where(xw >= lay.x_out, kinds.OUTLET, kinds.FLUID))
    info = {"water_depth": lay.depth, "free_surface_z": lay.depth, "x_in": lay.x_in, "x_out": lay.x_out,
            "buffer": lay.thickness, "mean_velocity": prof.mean, "u_star": prof.u_star, "z0": prof.z0}
    if dim == 3 and gp["cylinder_diameter"] is not None:
        R, xc, yc = 0.5 * gp["cylinder_diameter"], cylinder_x(case), cylinder_y(case)
        cut = R + (RINGS + 0.5) * dx
        keep = np.hypot(water[:, 0] - xc, water[:, 1] - yc) >= cut
        rings = _rings(xc, yc, R + dx * np.arange(1, RINGS + 1), dx * np.arange(1, nz + 1), dx)
        water = np.concatenate([water[keep], rings])
        wkind = np.concatenate([wkind[keep], np.full(rings.shape[0], kinds.FLUID)])
        # the bed too: a lattice cut at the surface leaves holes up to a spacing wide at the foot of
        # the pile; cut inside it, or run on under it, it overlaps the rings (the foot's water starts
        # 5-10 % too dense and the first steps blow 0.2-0.7 m/s jets out of it)
        walls = _drop(walls, np.hypot(walls.x[:, 0] - xc, walls.x[:, 1] - yc) >= cut)
        bed = _rings(xc, yc, R + dx * np.arange(1, RINGS + 1), [0.0], dx)[:, :2]
        walls = _join(_join(walls, _bed_columns(bed, dx, layers)),
                      cylinder_walls(xc, yc, R, dx, layers, wall_height(case), sediment_levels(case)))
        info.update(cylinder_x=xc, cylinder_y=yc, cylinder_diameter=2 * R)
    if gp["erodible_radius"] is not None:
        walls = _mark_erodible(walls, case, gp["erodible_radius"])
    u = np.zeros_like(water)
    if gp["initial_velocity"] == "profile":
        u[:, 0] = prof(water[:, -1])
    n_w = water.shape[0]
    x = np.concatenate([water, walls.x])
    kind = np.concatenate([wkind.astype(np.int8), walls.kind])
    n = x.shape[0]
    normal = np.zeros((n, dim))
    normal[n_w:] = walls.normal
    parent = np.full(n, -1, np.int64)
    parent[n_w:] = np.where(walls.parent >= 0, walls.parent + n_w, -1)
    vel = np.zeros((n, dim))
    vel[:n_w] = u
    p = np.zeros(n)
    p[:n_w] = rho0 * abs(g) * np.maximum(lay.depth - water[:, -1], 0.0)
    from ..state import new_state

    st = new_state(dim, x, kind, np.full(n, rho0 * dx**dim), np.full(n, rho0), normal=normal,
                   parent_gid=parent, u=vel, p=p)
    if "cylinder_x" in info and pack:  # even out the water where rings meet lattice, then re-apply u and p
        from .packing import pack

        near = np.hypot(st.x[:, 0] - xc, st.x[:, 1] - yc) < R + PACK_REACH * dx
        info["packing_max_shift_dx"] = pack(st, dx, case.h, case.scheme.free_surface_threshold, near=near)
        fl = np.flatnonzero(st.kind == kinds.FLUID)
        st.p[fl] = rho0 * abs(g) * np.maximum(lay.depth - st.x[fl, -1], 0.0)
        if gp["initial_velocity"] == "profile":
            st.u[fl, 0] = prof(st.x[fl, -1])
    lo, hi = walls.x.min(axis=0), walls.x.max(axis=0)
    lo[0] -= 0.5 * dx
    hi[0] += 0.5 * dx
    hi[-1] = max(hi[-1], wall_height(case))  # without side walls nothing else marks the top
    periodic = [False] + ([not side] if dim == 3 else []) + [False]
    if dim == 3 and not side:
        lo[1], hi[1] = 0.0, total[1]
    return Scene(st, lo, hi, tuple(periodic), info)


def _ring_angles(r: float, dx: float) -> np.ndarray:
    n = max(1, int(round(2 * math.pi * r / dx)))
    return math.pi + 2 * math.pi * np.arange(n) / n  # one point on the upstream line theta = pi


def _rings(xc: float, yc: float, radii, levels, dx: float) -> np.ndarray:
    """Points on concentric circles about the axis, one ring per radius and height, ~dx apart."""
    pts = []
    for r in radii:
        th = _ring_angles(r, dx)
        for z in levels:
            pts.append(np.column_stack([xc + r * np.cos(th), yc + r * np.sin(th), np.full(th.size, z)]))
    return np.concatenate(pts)


def _bed_columns(xy: np.ndarray, dx: float, layers: int) -> Walls:
    """A bed wall particle at z = 0 over each (x, y) and ``layers - 1`` dummies under it, each dummy's
    parent the wall particle straight above it."""
    n = xy.shape[0]
    lev = np.repeat(np.arange(layers), n)
    x = np.column_stack([np.tile(xy, (layers, 1)), -dx * lev])
    kind = np.where(lev == 0, kinds.WALL, kinds.DUMMY).astype(np.int8)
    normal = np.tile([0.0, 0.0, 1.0], (n * layers, 1))  # up; for a dummy, towards its parent
    parent = np.where(lev == 0, -1, np.tile(np.arange(n), layers))
    return Walls(x, kind, normal, parent.astype(np.int64))


def sediment_levels(case) -> int:
    """Layers of sediment under the bed's dummy layers (0 without a [sediment] section)."""
    if case.sediment is None:
        return 0
    dx, layers = case.discretisation.dx, case.discretisation.wall_layers
    return max(0, int(round(case.sediment.bed_depth / dx)) - (layers - 1))


def _mark_erodible(walls: Walls, case, radius: float) -> Walls:
    """Bed wall particles within ``radius`` of the cylinder axis (2D: of x = cylinder_x) become BED, their
    dummies BED_DUMMY: the region the sediment model may erode. With a [sediment] section the columns go
    on down to sediment.bed_depth in DORMANT particles, which cost nothing until the bed above erodes."""
    dim = case.dim
    xc = cylinder_x(case)
    on_bed = (walls.kind == kinds.WALL) & (np.abs(walls.x[:, -1]) < 1e-9) & (walls.normal[:, -1] > 0.99)
    if dim == 3:
        r = np.hypot(walls.x[:, 0] - xc, walls.x[:, 1] - cylinder_y(case))
    else:
        r = np.abs(walls.x[:, 0] - xc)
    deep = sediment_levels(case)
    dx, layers = case.discretisation.dx, case.discretisation.wall_layers
    # a sediment bed runs on past the erodible radius by a margin that never erodes: the hole's sides are
    # bed particles, and the relabelling finds them, where the flume's own bed has only two dummy layers
    margin = layers * dx if deep else 0.0
    bed = on_bed & (r < radius + margin)
    walls.kind[bed] = kinds.BED
    dummy = walls.parent >= 0
    walls.kind[dummy & bed[np.maximum(walls.parent, 0)]] = kinds.BED_DUMMY
    if deep == 0:
        return walls
    top = walls.x[bed]
    lev = np.repeat(np.arange(layers, layers + deep), top.shape[0])
    x = np.tile(top, (deep, 1))
    x[:, -1] = -dx * lev
    n = x.shape[0]
    dormant = Walls(x, np.full(n, kinds.DORMANT, np.int8), np.zeros((n, case.dim)), np.full(n, -1, np.int64))
    return _join(walls, dormant)
