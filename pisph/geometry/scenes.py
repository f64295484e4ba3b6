"""Scene builders: the initial particles of each geometry type of the case file."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .. import kinds
from ..case import CaseError
from ..state import ParticleState, new_state
from .lattice import CLOSED, OPEN_HI, PERIODIC, box_walls, grid


@dataclass
class Scene:
    state: ParticleState
    lo: np.ndarray  # domain box (walls and dummies included)
    hi: np.ndarray
    periodic: tuple
    info: dict = field(default_factory=dict)  # what verification needs: water depth, column size, ...


def _assemble(dim, dx, rho0, fluid_x, walls, fluid_u=None, fluid_p=None) -> ParticleState:
    nf = fluid_x.shape[0]
    x = np.concatenate([fluid_x, walls.x]) if walls is not None else fluid_x
    kind = np.concatenate([np.full(nf, kinds.FLUID, np.int8), walls.kind]) if walls is not None else \
        np.full(nf, kinds.FLUID, np.int8)
    n = x.shape[0]
    normal = np.zeros((n, dim))
    parent = np.full(n, -1, np.int64)
    if walls is not None:
        normal[nf:] = walls.normal
        parent[nf:] = np.where(walls.parent >= 0, walls.parent + nf, -1)
    u = np.zeros((n, dim))
    p = np.zeros(n)
    if fluid_u is not None:
        u[:nf] = fluid_u
    if fluid_p is not None:
        p[:nf] = fluid_p
    mass = np.full(n, rho0 * dx**dim)
    return new_state(dim, x, kind, mass, np.full(n, rho0), normal=normal, parent_gid=parent, u=u, p=p)


def _hydrostatic(z, top, rho0, g):
    return rho0 * abs(g) * np.maximum(top - z, 0.0)


def tank(case) -> Scene:
    """Hydrostatic tank: water at rest, walls at the bottom and sides, open top."""
    dim, dx, g = case.dim, case.discretisation.dx, case.physics.gravity[-1]
    gp = case.geometry.params
    lengths = [gp["length"]] + ([gp["width"]] if dim == 3 else [])
    height = gp.get("height") or 1.2 * gp["water_depth"]
    height = dx * math.ceil(height / dx - 1e-9)
    walls = box_walls(lengths + [height], dx, case.discretisation.wall_layers,
                      [CLOSED] * (dim - 1) + [OPEN_HI])
    nz = int(round(gp["water_depth"] / dx))
    counts = [int(round(L / dx)) - 1 for L in lengths] + [nz]
    fx = grid(counts, dx, [dx] * dim)
    top = nz * dx
    rho0 = case.physics.rho0
    st = _assemble(dim, dx, rho0, fx, walls, fluid_p=_hydrostatic(fx[:, -1], top, rho0, g))
    return Scene(st, walls.x.min(axis=0), walls.x.max(axis=0), (False,) * dim,
                 {"water_depth": top, "free_surface_z": top})


def dam_break(case) -> Scene:
    """Dam break: a column column_width x column_height at the left wall of an open-top tank."""
    dim, dx, g = case.dim, case.discretisation.dx, case.physics.gravity[-1]
    gp = case.geometry.params
    lengths = [gp["tank_length"]] + ([gp["tank_width"]] if dim == 3 else [])
    height = dx * math.ceil(gp["tank_height"] / dx - 1e-9)
    walls = box_walls(lengths + [height], dx, case.discretisation.wall_layers,
                      [CLOSED] * (dim - 1) + [OPEN_HI])
    nx = int(round(gp["column_width"] / dx))
    nz = int(round(gp["column_height"] / dx))
    counts = [nx] + ([int(round(gp["tank_width"] / dx)) - 1] if dim == 3 else []) + [nz]
    fx = grid(counts, dx, [dx] * dim)
    rho0 = case.physics.rho0
    st = _assemble(dim, dx, rho0, fx, walls, fluid_p=_hydrostatic(fx[:, -1], nz * dx, rho0, g))
    return Scene(st, walls.x.min(axis=0), walls.x.max(axis=0), (False,) * dim,
                 {"column_width": nx * dx, "column_height": nz * dx, "tank_length": walls.x[:, 0].max()})


def channel(case) -> Scene:
    """Plane channel between walls at z = 0 and z = height, periodic along x (and y in 3D)."""
    dim, dx = case.dim, case.discretisation.dx
    gp = case.geometry.params
    # snapped to the lattice, so that the periodic image shift is a whole number of spacings
    lengths = [dx * max(1, round(L / dx)) for L in [gp["length"]] + ([gp["width"]] if dim == 3 else [])]
    height = dx * max(2, round(gp["height"] / dx))
    walls = box_walls(lengths + [height], dx, case.discretisation.wall_layers,
                      [PERIODIC] * (dim - 1) + [CLOSED])
    counts = [int(round(L / dx)) for L in lengths] + [int(round(height / dx)) - 1]
    fx = grid(counts, dx, [0.5 * dx] * (dim - 1) + [dx])
    st = _assemble(dim, dx, case.physics.rho0, fx, walls)
    lo = np.zeros(dim)
    hi = np.array(lengths + [0.0])
    lo[-1], hi[-1] = walls.x[:, -1].min(), walls.x[:, -1].max()
    return Scene(st, lo, hi, (True,) * (dim - 1) + (False,), {"height": height})


def open_channel(case) -> Scene:
    """Water of depth H over a bed (wall + dummy layers at z <= 0), free surface on top, periodic along x
    and, without side walls, along y; at rest, hydrostatic, until physics.body_force drives it."""
    dim, dx, g = case.dim, case.discretisation.dx, case.physics.gravity[-1]
    gp = case.geometry.params
    side = dim == 3 and gp["side_walls"]
    lengths = [dx * max(1, round(gp["length"] / dx))]
    if dim == 3:
        lengths.append(dx * max(1, round(gp["width"] / dx)))
    nz = int(round(gp["water_depth"] / dx))
    top = nz * dx
    modes = [PERIODIC] + ([CLOSED if side else PERIODIC] if dim == 3 else []) + [OPEN_HI]
    height = dx * math.ceil(1.2 * top / dx)  # side walls reach this high; particles may not go higher
    walls = box_walls(lengths + [height], dx, case.discretisation.wall_layers, modes)
    counts = [int(round(lengths[0] / dx))]
    origin = [0.5 * dx]
    if dim == 3:
        counts.append(int(round(lengths[1] / dx)) - (1 if side else 0))
        origin.append(dx if side else 0.5 * dx)
    fx = grid(counts + [nz], dx, origin + [dx])
    rho0 = case.physics.rho0
    u = None
    if gp["initial_velocity"] == "log_law":
        u = np.zeros_like(fx)
        u[:, 0] = log_law(case, top)(fx[:, -1])
    st = _assemble(dim, dx, rho0, fx, walls, fluid_u=u, fluid_p=_hydrostatic(fx[:, -1], top, rho0, g))
    lo, hi = walls.x.min(axis=0), walls.x.max(axis=0)
    lo[0], hi[0] = 0.0, lengths[0]
    hi[-1] = max(hi[-1], height)
    periodic = [True] + ([not side] if dim == 3 else []) + [False]
    if dim == 3 and not side:
        lo[1], hi[1] = 0.0, lengths[1]
    return Scene(st, lo, hi, tuple(periodic), {"water_depth": top, "free_surface_z": top})


def log_law(case, depth: float):
    """The log law of the body force's u* = sqrt(g_x H) over the bed (smooth or geometry.bed_roughness)."""
    from ..boundaries.openbc import InflowProfile, smooth_z0

    gx = case.physics.body_force[0]
    if gx <= 0:
        raise CaseError(f"{case.path}: key 'geometry.initial_velocity' = 'log_law' needs a body force along "
                        f"+x; physics.body_force = {list(case.physics.body_force)}")
    u_star = math.sqrt(gx * depth)
    ks = case.geometry.params["bed_roughness"]
    z0 = ks / 30.0 if ks else smooth_z0(u_star, case.physics.nu)
    return InflowProfile("log", 0.0, u_star, z0, max(0.5 * case.discretisation.dx, math.e * z0))


def periodic_box(case) -> Scene:
    """Fully periodic square/cube [0, L)^d; Taylor-Green initial velocity
    u = U (-cos kx sin ky, sin kx cos ky) with its pressure p = -rho U^2/4 (cos 2kx + cos 2ky),
    k = 2 pi / L."""
    dim, dx = case.dim, case.discretisation.dx
    gp = case.geometry.params
    L = gp["length"]
    n = int(round(L / dx))
    fx = grid([n] * dim, dx, [0.5 * dx] * dim)
    u = np.zeros_like(fx)
    p = np.zeros(fx.shape[0])
    if gp["initial_velocity"] == "taylor_green":
        k, U, rho0 = 2 * np.pi / L, gp["velocity_amplitude"], case.physics.rho0
        X, Y = fx[:, 0], fx[:, 1]
        u[:, 0] = -U * np.cos(k * X) * np.sin(k * Y)
        u[:, 1] = U * np.sin(k * X) * np.cos(k * Y)
        p = -0.25 * rho0 * U * U * (np.cos(2 * k * X) + np.cos(2 * k * Y))
    st = _assemble(dim, dx, case.physics.rho0, fx, None, fluid_u=u, fluid_p=p)
    return Scene(st, np.zeros(dim), np.full(dim, n * dx), (True,) * dim, {"length": n * dx})


def flume(case, pack: bool = True) -> Scene:
    from .flume import build

    return build(case, pack)


BUILDERS = {"flume": flume, "tank": tank, "dam_break": dam_break, "channel": channel,
            "open_channel": open_channel,
            "periodic_box": periodic_box}


#: bytes per particle of a running case (fields, CSR neighbours, PPE matrix, the KSP's vectors): the
#: marginal peak RSS of benchmarks/throughput.py (2026-12-25, GMRES): the 2D dam break 1 750-1 790, the 3D
#: tank 1 725 with SSOR; 3D cases past ``linalg.AUTO_AMG_FROM_3D`` need BYTES_PER_PARTICLE_AMG_3D
BYTES_PER_PARTICLE = {2: 1800, 3: 1800}
#: the same with BoomerAMG's hierarchy, kept between solves (the 3D tank with pc_type "hypre": 3 266)
BYTES_PER_PARTICLE_AMG_3D = 3300


def extent(case) -> list[float]:
    """The box the scene's particles fill, walls and dummies included, m."""
    gp, dim, d = case.geometry.params, case.dim, case.discretisation
    t = case.geometry.type
    if t == "tank":
        top = gp.get("height") or 1.2 * gp["water_depth"]
        box = [gp["length"]] + ([gp["width"]] if dim == 3 else []) + [top]
    elif t == "dam_break":
        box = [gp["tank_length"]] + ([gp["tank_width"]] if dim == 3 else []) + [gp["tank_height"]]
    elif t == "channel":
        box = [gp["length"]] + ([gp["width"]] if dim == 3 else []) + [gp["height"]]
    elif t == "open_channel":
        box = [gp["length"]] + ([gp["width"]] if dim == 3 else []) + [1.2 * gp["water_depth"]]
    elif t == "flume":
        from .flume import wall_height

        pad = 2 * (gp["buffer_layers"] + d.wall_layers) * d.dx
        box = [gp["length"] + pad] + ([gp["width"]] if dim == 3 else []) + [wall_height(case)]
    else:
        box = [gp["length"]] * dim
    return [b + 2 * d.wall_layers * d.dx for b in box]


def estimate_particles(case) -> int:
    dx = case.discretisation.dx
    return int(math.prod(math.ceil(e / dx) for e in extent(case)))


def machine_memory() -> int:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 0


def check_size(case) -> None:
    """Refuse, before any allocation, a case whose particles cannot fit this machine's memory (every
    rank builds the scene before keeping its share)."""
    n = estimate_particles(case)
    need = n * BYTES_PER_PARTICLE[case.dim]
    have = machine_memory()
    if have and need > 0.8 * have:
        dx = case.discretisation.dx
        dx_min = dx * (need / (0.8 * have)) ** (1.0 / case.dim)
        raise CaseError(f"{case.path}: discretisation.dx = {dx:g} m gives about {n:.3g} particles "
                        f"(~{need / 2**30:.1f} GiB), more than 80 % of this machine's "
                        f"{have / 2**30:.1f} GiB; allowed here: dx >= {dx_min:.3g} m (or a smaller domain)")


def build_scene(case, pack: bool = True) -> Scene:
    """The case's particles at t = 0, after checking that they fit this machine. ``pack`` False leaves out
    the packing of the water round a flume's cylinder, which moves particles but adds none: ``pisph check``
    counts and estimates without it (the packing of the paper's 1.1 M-particle flume takes 20 s on one
    core)."""
    check_size(case)
    return build_unchecked(case, pack)


def build_unchecked(case, pack: bool = True) -> Scene:
    """``build_scene`` without the memory check: for a job that runs on another machine."""
    if case.geometry.type == "flume":  # the only builder that packs
        return flume(case, pack)
    return BUILDERS[case.geometry.type](case)
