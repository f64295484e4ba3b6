"""ISPHStep: the projection step of SPEC 2.2 (variant (a): PPE at the predicted positions r*),
composed once from what the case declares (no SPS loop for laminar runs, no shifting unless asked).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import freesurface, integrate, kinds, neighbours, operators, ppe, shifting, timestep, viscosity
from .boundaries import walls
from .diagnostics import SimulationError, check_finite, check_inside, raise_on_any_rank
from .kernel import factors, lattice_distances, w_array

SKIN = 0.25  # the largest Verlet skin in dx (the halo's width allows for it); see ``next_skin``
#: the smallest skin in dx: a fluid at rest would otherwise rebuild on round-off drift
SKIN_MIN = 0.01
#: B / C in dx: a list build (B) against the cost of the pairs a skin of one dx adds to every pair loop of a
#: step (C); 3D tank of 58 212 particles, one core: B = 42 ms, C = 3 x 75 / 2.4 ms (29 ms for 0.39 of extra
#: pairs), so the optimal skin is sqrt(2 d B / C) for a displacement of d dx a step (``next_skin``)
BUILD_COST_DX = 0.45
#: a rebuild inside a step cannot move particles between ranks; the next step's start migrates them when
#: its skin is used up, or after this many steps at the latest (each particle moves at most cfl dx a step,
#: so a rank's particles stray at most MIGRATE_EVERY cfl dx from its box, 1 dx at the usual cfl = 0.25,
#: which the halo, built from their actual extent, covers). Migrating at every step start instead rebuilt
#: the lists twice a step in the dam break.
MIGRATE_EVERY = 4
#: entries a neighbour-list row may grow by between two builds before the search counts again
ROW_SLACK = 16


@dataclass
class Work:
    """Per-step scratch arrays, indexed by particle."""

    rho_n: np.ndarray  # summation density at r^n
    sig_n: np.ndarray  # HS rate at r^n (SPEC 3.5)
    eps_n: np.ndarray  # density error at r^n
    sig_s: np.ndarray  # HS rate at r*
    div_s: np.ndarray | None  # velocity divergence at r* (divergence-free source only)
    divr: np.ndarray | None  # div r at r* (the div_r free-surface criterion only)
    wet: np.ndarray  # fluid part of the summation density at r*
    x_n: np.ndarray  # r^n of the moving particles
    u_n: np.ndarray  # u^n of the moving particles
    x_star: np.ndarray  # r* of the moving particles
    dt: float
    u_src: np.ndarray | None = None  # the velocity the PPE source reads
    support: np.ndarray | None = None  # neighbours inside the kernel support at r* (sizes the PPE rows)
    moment: np.ndarray | None = None  # the consistent Laplacian's first moments at r* (ppe.first_moments)


@dataclass
class StepInfo:
    iterations: int = 0
    residual: float = 0.0
    n_unknowns: int = 0
    n_surface: int = 0
    rebuilds: int = 0


class ISPHStep:
    def __init__(self, case, domain, solver):
        self.case, self.domain, self.solver = case, domain, solver
        d = case.discretisation
        self.dim, self.dx, self.h = case.dim, d.dx, d.h_factor * d.dx
        self.wfac, self.dwfac = factors(self.dim, self.h)
        # cells for the largest skin whatever the skin: the lists' order, hence the sums, do not depend on it
        self.cell = list_cell(self.h, self.dx)
        self.built_step = self.moved_at = 0.0
        self.moved = 0.0
        self.eta2 = case.scheme.eta2_factor * self.h**2
        self.g = np.asarray(case.physics.gravity, float)
        self.accel = self.g + np.asarray(case.physics.body_force, float)
        self.body = float(np.linalg.norm(self.accel))  # |g + f|: the body-force step and the relaxation's
        self.sps = case.physics.turbulence != "laminar"  # an eddy viscosity: SPS or the mixing length
        self.wall_function = case.physics.bed_friction == "log_law"
        self.correct = case.scheme.kernel_correction
        self.consistent = case.scheme.laplacian == "consistent"
        # the correction matrix (and the consistent Laplacian's first moments) come out of the PPE
        # assembly's pass over the pairs, unless something reads L before: the corrected divergence
        self.correction_in_ppe = ((self.correct or self.consistent)
                                  and not (self.correct and case.scheme.ppe_source == "divergence_free"))
        self.hydrostatic_neumann = case.scheme.dummy_pressure == "hydrostatic"
        self.shift = case.scheme.shifting != "none"
        self.surface_nu = case.scheme.surface_damping * self.h * np.sqrt(np.linalg.norm(self.g) * self.h)
        self.symmetric = case.scheme.pressure_gradient in ("symmetric", "symmetric_floor")
        self.floored = case.scheme.pressure_gradient == "symmetric_floor"
        # the summation density of a full lattice (0.9998 rho0 in 2D, 1.0008 rho0 in 3D, SPEC 1): the
        # density error and density-invariance source are measured from it, or a resting fluid would
        # see a uniform spurious source
        self.lattice_density = lattice_sum(self.dim, d.h_factor)
        self.min_support = freesurface.min_support(self.dim, d.h_factor)
        self.openbc = None
        if case.geometry.type == "flume":  # closed boxes and periodic channels run no open-boundary code
            from .boundaries.openbc import OpenBoundaries

            self.openbc = OpenBoundaries(case, domain)
        self.erosion = None
        if case.sediment is not None:  # a scene without sediment runs no erosion code
            from .sediment.erosion import Erosion

            self.erosion = Erosion(case, domain)
        self.margin = walls.margin_of(self.erosion, self.dx)  # the wall guard's never-eroding margin
        # The skin adapts (``next_skin``) except in flumes: there the open boundaries' exchange waits for
        # the skin to be used up, so the skin sets when inlet particles turn fluid. The coarse cylinder's
        # stagnation C_p came out 1.51 with the adaptive skin against 1.41-1.43 with the fixed one (three
        # runs; ``pisph post``'s level-independent C_p), within the runs' scatter but at the test's bound,
        # and the skin sits at 0.18-0.25 dx there anyway: flumes keep the fixed skin until more runs tell.
        self.adaptive_skin = self.openbc is None
        self.skin = SKIN_MIN if self.adaptive_skin else SKIN
        self.radius = 2.0 * self.h + self.skin * self.dx
        self.nl = None
        self.kept_out = 0  # particle-steps the no-penetration guard acted on (this rank)
        self.skin_checked = False
        self.unmigrated = False
        self.migrated_at = 0
        self.nu_t = None
        self.timings: dict[str, float] = {}

    # -- neighbour lists, ghosts and index maps -------------------------------------------------
    def rebuild(self, st, migrate: bool = True) -> None:
        """Ghosts, neighbour list and index maps. ``migrate`` False inside a step: the work arrays are
        indexed by particle, so no particle may change rank until the step ends."""
        if self.adaptive_skin and self.moved_at > self.built_step:  # how far this list's particles went
            self.skin = next_skin(self.moved / self.dx, self.moved_at - self.built_step)
        self.built_step = self.moved_at = st.step + (0.0 if migrate else 0.5)  # mid-step: at r*, half-way
        radius_old, self.radius = self.radius, 2.0 * self.h + self.skin * self.dx
        # a checkpoint follows a rebuild: with the skin, a restart lists and rebuilds as the run did
        st.extra["verlet_skin"] = self.skin
        if migrate:  # inside a step the work arrays are indexed by particle
            self._sort_owned(st)
        self.domain.setup(st, migrate)
        self.unmigrated = not migrate
        if migrate:
            self.migrated_at = st.step
        self.solver.invalidate()  # the unknowns are numbered anew: the old preconditioner is permuted
        k = st.kind
        n = st.n_owned
        self.moving = np.flatnonzero(kinds.mask(k[:n], kinds.MOVING))
        self.solid = np.flatnonzero(kinds.mask(k[:n], kinds.SOLID))
        # buffer particles are rows of the density and PPE sums, like walls whose velocity is prescribed
        self.buffers = np.flatnonzero(kinds.mask(k[:n], kinds.BUFFERS))
        rows = np.concatenate([self.moving, self.solid, self.buffers])
        candidates = np.flatnonzero(~kinds.mask(k, kinds.ASLEEP))
        # one fixed, global grid: the lists' order is the same whenever they are built, on any rank count
        origin = self.domain.lo
        # the last list's longest row bounds the new one's (particles moved under half a skin since),
        # with slack for rows that gained neighbours: one search pass instead of a count and a fill
        capacity = 0
        if self.nl is not None:
            capacity = int(self.nl.longest_row * (self.radius / radius_old) ** self.dim) + ROW_SLACK
            self.nl = self.wall_rows = None  # not alive beside the new list: the largest arrays of a step
        self.nl = neighbours.build(st.x, rows, candidates, self.radius, origin, st.gid, capacity, self.cell)
        self.rows = rows
        self.n_moving = self.moving.size
        self.wall_rows = walls.wall_rows(st.kind, self.moving, self.nl.offsets, self.nl.indices)
        # only owned dummies need their parent (an owned one or a ghost: the halo reaches as far as a
        # corner dummy's parent); a ghost dummy's pressure and flags come with the refreshes
        self.dummies = np.flatnonzero(kinds.mask(k[:n], kinds.DUMMIES))
        self.parent = np.full(st.n, -1, np.int64)
        pg = st.parent_gid[self.dummies]
        lookup = np.full(int(max(st.gid.max(initial=0), pg.max(initial=0))) + 1, -1, np.int64)
        lookup[st.gid[n:][::-1]] = np.arange(st.n - 1, n - 1, -1)
        lookup[st.gid[:n]] = np.arange(n)
        self.parent[self.dummies] = np.where(pg >= 0, lookup[np.maximum(pg, 0)], -1)
        bad = self.dummies[self.parent[self.dummies] < 0]
        message = None
        if bad.size:
            message = (f"{bad.size} dummy particle(s) without their parent wall particle on rank "
                       f"{self.domain.rank} or in its halo, e.g. gid {int(st.gid[bad[0]])} "
                       f"(parent gid {int(st.parent_gid[bad[0]])})")
        raise_on_any_rank(self.domain, message, ValueError)  # its message travels only then
        self.lcorr = np.broadcast_to(np.eye(self.dim), (st.n, self.dim, self.dim)).copy()
        # laminar runs read no stress: a placeholder, not 9 doubles a particle
        self.tau = np.zeros((st.n if self.sps or self.wall_function else 1, self.dim, self.dim))
        self.rebuilds += 1

    def _sort_owned(self, st) -> None:
        """Owned particles in the order the lists visit them, by cell and then global id: a row's
        neighbours then lie close in memory, where a flow scrambles them, and the wall and dummy particles,
        which a scene lays out after the fluid, come next to the fluid they bound. The PPE assembly, the
        loop that reads most per neighbour, took 32 -> 23 ms on the 58k tank (one core)."""
        n = st.n_owned
        order = np.argsort(neighbours.visit_keys(st.x[:n], st.gid[:n], self.domain.lo, self.domain.hi,
                                                 self.cell))
        if np.any(order != np.arange(n)):
            st.permute_owned(order)

    def _moving_rows(self):
        nl = self.nl
        return self.moving, nl.offsets[: self.n_moving + 1]

    def _tic(self, name, t0):
        t1 = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + t1 - t0
        return t1

    def initialise(self, st) -> None:
        self.rebuilds = 0
        self.skin = float(st.extra.get("verlet_skin", self.skin))
        self.radius = 2.0 * self.h + self.skin * self.dx
        self.rebuild(st)
        if self.openbc is not None:  # after the first rebuild: every rank then holds only its share
            self.openbc.initialise(st)
        if self.erosion is not None:
            self.erosion.update_normals(st, self)
        if st.dt <= 0:
            # over every rank: each holds its share by now, and ranks stepping with their own dt would
            # drift apart in time and stop at different steps
            umax = self.domain.allreduce(float(np.abs(st.u[: st.n_owned]).max(initial=0)), "max")
            # no step has run yet: the body force stands in for the largest acceleration too
            st.dt = timestep.next_dt(self.case.time, self.dx, self.h, umax, self.case.physics.nu, self.body,
                                     0.0, self.body)

    # -- one step -------------------------------------------------------------------------------
    def step(self, st) -> StepInfo:
        """One projection step: SPEC 2.2 steps 0-8 and 12."""
        self.rebuilds = 0
        dt = st.dt
        t0 = time.perf_counter()
        if self.unmigrated:
            # particles that crossed into another rank's box move there when the lists are due anyway; a
            # serial run rebuilds too, so that the skin, and the open boundaries' exchanges it times, run
            # on the same clock
            if st.step - self.migrated_at >= MIGRATE_EVERY or (not self.skin_checked and self._skin_used(st)):
                self.rebuild(st)
        elif not self.skin_checked:  # the open boundaries' exchange checked it at the end of the last step
            self._maybe_rebuild(st)
        self.skin_checked = False
        t0 = self._tic("neighbours", t0)
        wk = self._predict(st, dt)
        t0 = self._tic("forces", t0)
        if self._maybe_rebuild(st, migrate=False):
            wk.x_n += st.x[self.moving] - wk.x_star  # periodic wrapping moves r^n with r*
        t0 = self._tic("neighbours", t0)
        self._density_at_star(st, wk)
        t0 = self._tic("forces", t0)
        fs, n_fs, pin = self._free_surface(st, wk)
        self._gradient_support(st, wk, fs)
        self._tic("forces", t0)  # the free surface (and L where the PPE pass does not make it)
        sinfo, n_glob, t0 = self._pressure(st, wk, fs, n_fs, pin, dt)
        self._correct(st, wk, fs, dt)
        info, t_rebuild = self._finish(st, wk, dt)
        info.iterations, info.residual, info.n_unknowns = sinfo.iterations, sinfo.residual, n_glob
        info.n_surface, info.rebuilds = n_fs, self.rebuilds
        # the lists rebuilt for the open boundaries' or the erosion's new particles are neighbour work: in
        # the demo flume they are a tenth of the step, which "correction" used to hide
        self._tic("correction", t0 + t_rebuild)
        self.timings["neighbours"] += t_rebuild
        return info

    def _skin_used(self, st, mid: bool = False) -> bool:
        """Has any particle (on any rank) moved half the Verlet skin since the lists were built? ``mid``:
        inside a step, at r*. The distance is kept for the next list's skin."""
        moved = self.domain.allreduce(neighbours.max_displacement(self.nl, st.x), "max")
        if np.isfinite(moved):
            self.moved, self.moved_at = moved, st.step + (0.5 if mid else 0.0)
        return moved > 0.5 * self.skin * self.dx

    def _maybe_rebuild(self, st, migrate: bool = True) -> bool:
        if self._skin_used(st, mid=not migrate):
            self.rebuild(st, migrate)
            return True
        return False

    def _predict(self, st, dt) -> Work:
        """Steps 1-4: density and ECS inputs at r^n, SPS stresses, viscous predictor u*, r*."""
        nl, n, dom, case = self.nl, st.n_owned, self.domain, self.case
        mv, mv_off = self._moving_rows()
        rows = self.rows
        rho_n = st.rho.copy()
        sig_n = np.zeros(st.n)
        operators.density_rate(st.x, st.u, st.mass, st.rho, st.rho0, st.kind, rows, nl.offsets, nl.indices,
                               self.h, self.wfac, self.dwfac, rho_n, sig_n)
        eps_n = rho_n / (st.rho0 * self.lattice_density) - 1.0
        st.rho[rows] = rho_n[rows]  # viscous and SPS terms at r^n read V_j = M_j / rho^n_j (SPEC 2.2)
        dom.refresh(st, ("rho",))
        acc = np.zeros((st.n, self.dim))
        u_visc = self._bed_slip(st) if self.wall_function else st.u
        if self.sps:
            grad = np.zeros((st.n, self.dim, self.dim))
            operators.velocity_gradient(st.x, u_visc, st.mass, st.rho, mv, mv_off, nl.indices, self.h,
                                        self.dwfac, grad)
            self.nu_t = np.zeros(st.n)
            viscosity.sps_stress(grad, st.rho, mv, self._length2(st), self.tau, self.nu_t)
            dom.refresh_array(self.tau, n)
            if self.wall_function:
                self._bed_stress(st)
        operators.viscous_sps_accel(st.x, u_visc, st.mass, st.rho, self.tau, mv, mv_off, nl.indices, self.h,
                                    self.dwfac, case.physics.nu, self._surface_viscosity(st, rho_n),
                                    self.eta2, self.sps, acc)
        x_n, u_n, x_star = (np.empty((mv.size, self.dim)) for _ in range(3))
        integrate.predict(st.x, st.u, acc, self.accel, mv, dt, x_n, u_n, x_star)
        if self.openbc is not None:
            self.openbc.advance(st, dt)
        dom.refresh(st, ("x", "u"))
        return Work(rho_n, sig_n, eps_n, None, None, None, None, x_n, u_n, x_star, dt)

    def _length2(self, st) -> np.ndarray:
        """l^2 of the eddy viscosity nu_t = l^2 |S|: (Cs dx)^2 (SPS) or the mixing length over the bed."""
        if self.case.physics.turbulence == "mixing_length":
            depth = self.dx * round(self.case.geometry.params["water_depth"] / self.dx)
            return viscosity.mixing_length2(st.x[:, -1], depth)
        return np.full(st.n, (self.case.physics.smagorinsky_cs * self.dx) ** 2)

    def _bed_slip(self, st) -> np.ndarray:
        """The velocities the viscous sums read with the log-law wall function: the bed's wall particles
        (and their dummies) move at the slip velocity of ``walls.log_law_bed``, and carry its stress."""
        n, nl, dom, case = st.n_owned, self.nl, self.domain, self.case
        u_visc = st.u.copy()
        self.tau[:] = 0.0
        off = nl.offsets[self.n_moving: self.n_moving + self.solid.size + 1]  # the solid rows' lists
        ks = case.geometry.params.get("bed_roughness") or 0.0
        walls.log_law_bed(st.x, st.u, st.mass, st.rho, st.kind, st.normal, self.solid, off, nl.indices,
                          self.h, self.wfac, case.physics.nu, ks, case.physics.rho0, viscosity.KAPPA, u_visc,
                          self.tau)
        dom.refresh_array(u_visc, n)
        d, p = self.dummies, self.parent[self.dummies]
        u_visc[d] = u_visc[p]
        dom.refresh_array(u_visc, n)
        return u_visc

    def _bed_stress(self, st) -> None:
        """The bed's stress once the water's is known (``walls.balance_bed_stress``), dummies as parents."""
        n, nl, dom = st.n_owned, self.nl, self.domain
        off = nl.offsets[self.n_moving: self.n_moving + self.solid.size + 1]
        walls.balance_bed_stress(st.x, st.mass, st.rho, st.kind, st.normal, self.tau, self.solid, off,
                                 nl.indices, self.h, self.wfac)
        dom.refresh_array(self.tau, n)
        d = self.dummies
        self.tau[d] = self.tau[self.parent[d]]
        dom.refresh_array(self.tau, n)

    def _surface_viscosity(self, st, rho_n) -> np.ndarray:
        """Free-surface damping: nu_s = alpha h sqrt(|g| h) on the surface particles, fading with the
        summation-density deficit to zero one kernel support inside (rho^n = 0.9 rho0 -> 1, rho0 -> 0).
        ISPH with a Dirichlet surface has no dissipation of its own at the scale of a particle: at
        nu = 1e-6 one surface particle displaced by 0.3 dx seeds an oscillation that grows until the run
        blows up (2 s in a 0.2 m tank at dx = 0.02 m); a uniform nu of 4e-4 m^2/s damps it, this band
        damps it without touching the bulk's Reynolds number."""
        if self.surface_nu == 0.0:
            return np.zeros(0)
        band = st.rho0 * (1.0 - self.case.scheme.free_surface_threshold)
        deficit = (st.rho0 * self.lattice_density - rho_n) / band
        nu_s = self.surface_nu * np.clip(deficit, 0.0, 1.0)
        nu_s[~kinds.mask(st.kind, kinds.MOVING)] = 0.0
        self.domain.refresh_array(nu_s, st.n_owned)
        return nu_s

    def _density_at_star(self, st, wk: Work) -> None:
        """Step 5: summation density, HS rate and div r at r*."""
        nl, dom = self.nl, self.domain
        rows = self.rows
        rho_s = st.rho.copy()
        wk.sig_s, wk.wet = np.zeros(st.n), np.zeros(st.n)
        # div r only for its free-surface criterion: the density criterion's pass is a tenth cheaper without
        wk.divr = np.zeros(st.n) if self.case.scheme.free_surface == "div_r" else None
        wk.support = np.zeros(st.n, np.int64)
        u_src = st.u
        if self.hydrostatic_neumann:
            # the dummies' hydrostatic offset already is the Neumann condition dP/dn = rho0 g.n; the
            # wall-normal part of g dt in u* would count it twice
            u_src = st.u.copy()
            u_src[kinds.mask(st.kind, kinds.MOVING)] -= wk.dt * self.g
        operators.density_rate(st.x, u_src, st.mass, st.rho, st.rho0, st.kind, rows, nl.offsets, nl.indices,
                               self.h, self.wfac, self.dwfac, rho_s, wk.sig_s, wk.divr, wk.wet, wk.support)
        st.rho[rows] = rho_s[rows]
        dom.refresh(st, ("rho",))
        wk.u_src = u_src

    def _gradient_support(self, st, wk: Work, fs) -> None:
        """The correction matrix at r*, without the dry and waterline wall particles (and their dummies):
        they hold P = 0, the air's pressure, so a fluid particle near the wall at the water line would
        otherwise average the hydrostatic slope below with the flat air above, as no particle in the open
        surface does, and be pushed along the wall. The divergence-free source comes after, as it reads L.
        Unless something reads L before the PPE rows (``correction_in_ppe``), the assembly's pass makes it."""
        nl, n, dom, case = self.nl, st.n_owned, self.domain, self.case
        rows = self.rows
        self.skip = np.zeros(st.n, np.bool_)
        if not self.symmetric:
            self.skip[self.solid] = fs[self.solid]
            dom.refresh_array(self.skip, n)  # a dummy's parent may be a ghost
            self.skip[self.dummies] = self.skip[self.parent[self.dummies]]
            dom.refresh_array(self.skip, n)
        if (self.correct or self.consistent) and not self.correction_in_ppe:
            # the consistent Laplacian's first moments come from the same pass over the pairs
            wk.moment = np.zeros((st.n, self.dim)) if self.consistent else None
            operators.correction_matrix(st.x, st.mass, st.rho, rows, nl.offsets, nl.indices, self.h,
                                        self.dwfac, operators.DET_MIN, self.skip, self.lcorr, self.eta2,
                                        wk.moment)
            dom.refresh_array(self.lcorr, n)
        u_src = wk.u_src
        if case.scheme.ppe_source == "divergence_free":
            if self.correct:
                wk.div_s = np.zeros(st.n)
                operators.corrected_divergence(st.x, u_src, st.mass, st.rho, self.lcorr, rows, nl.offsets,
                                               nl.indices, self.h, self.dwfac, wk.div_s)
            else:
                wk.div_s = divergence_from_sig(wk.sig_s, st.rho0, st.rho)

    def _free_surface(self, st, wk: Work):
        """Step 6: Dirichlet particles. Fluid by the case's criterion; a wall particle only when dry or at
        the water line (``freesurface.waterline_walls``): under a thin film or a jet it must push back.
        Without any, one pressure is pinned (periodic and closed boxes)."""
        nl, n, dom, case = self.nl, st.n_owned, self.domain, self.case
        rows, mv = self.rows, self.moving
        fs = freesurface.flags(case.scheme.free_surface, case.scheme.free_surface_threshold, rows,
                               st.rho, st.rho0, wk.divr, st.n)
        freesurface.sparse_supports(st.kind, rows, wk.support, self.min_support, fs)
        fs[self.solid] = wk.wet[self.solid] <= 0.0
        if np.any(self.g != 0):
            dom.refresh_array(fs, n)
            ghat = self.g / np.linalg.norm(self.g)
            freesurface.waterline_walls(st.x, st.u, st.kind, fs, ghat, rows, nl.offsets, nl.indices, self.h,
                                        fs)
        n_fs = dom.allreduce(int(np.count_nonzero(fs[mv])))
        pin = -1
        if n_fs == 0:  # the lowest global id, so that every rank count pins the same particle
            gmin = dom.allreduce(int(st.gid[mv].min(initial=np.iinfo(np.int64).max)), "min")
            mine = mv[st.gid[mv] == gmin]
            if mine.size:
                pin = int(mine[0])
                fs[pin] = True
        return fs, n_fs, pin

    def _pressure(self, st, wk: Work, fs, n_fs, pin, dt):
        """Step 7: number the unknowns, fold the dummies, assemble and solve; P on every particle. Returns
        the solve's information, the number of unknowns and the time the solve returned."""
        nl, n, dom, case = self.nl, st.n_owned, self.domain, self.case
        t0 = time.perf_counter()
        fix = np.zeros(st.n)  # Dirichlet values: 0 at the free surface, the last value at a pin
        if self.openbc is not None:
            self.openbc.dirichlet(st, fs, fix)
            dom.refresh_array(fs, n)
        # numbered by the cells the particles are in now, not when the lists were built: the matrix, hence
        # the solve's rounding, does not depend on when that was (the skin, a restart)
        key = neighbours.visit_keys(st.x[:n], st.gid[:n], self.domain.lo, self.domain.hi, self.cell)
        col, unknowns = ppe.number_unknowns(st.kind, fs, n, 0, key)
        row_start = dom.exscan(unknowns.size)
        col[unknowns] += row_start
        n_glob = dom.allreduce(unknowns.size)
        dom.refresh_array(col, n)
        off = np.zeros(st.n)
        if pin >= 0:
            fix[pin] = st.p[pin]
        ppe.fold_dummies(st.kind, st.x, st.rho0, self.parent, col, off, fix, self.g,
                         case.scheme.dummy_pressure == "hydrostatic", True, n)
        for a in (col, off, fix):
            dom.refresh_array(a, n)
        qpos = np.empty(st.n, np.int64)
        qpos[self.rows] = np.arange(self.rows.size)
        u = unknowns
        rho_ref = st.rho0[u] * self.lattice_density
        rhs = ppe.rhs(case.scheme.ppe_source, dt, st.rho[u], rho_ref, wk.sig_s[u],
                      None if wk.div_s is None else wk.div_s[u], wk.eps_n[u], wk.sig_n[u],
                      timestep.relaxation_per_step(case.scheme.density_relaxation, dt, self.h, self.body))
        # the inlet's rows keep the source, as walls do: its particles cannot give way, so their pressure
        # must push back on water that presses against them. With a zero source (Laplace rows) an inlet
        # particle's pressure stayed low while the water next to it was compressed, and the water's own
        # pressure drove it further in: at rest a row of water next to the inlet crept into the buffer and
        # accelerated (0.04 -> 0.32 m/s in 0.35 s in the coarse cylinder flume). The outlet moves with the
        # water next to it and only carries the pressure out to its Dirichlet part (Laplace rows): with
        # the source its surface rows' density deficit held the water back, and a 2D flume's particle
        # count swung by 6 % over 14 s instead of 3 %
        if self.openbc is not None:
            rhs[st.kind[u] == kinds.OUTLET] = 0.0
        if pin >= 0 or n_fs == 0:  # a pure-Neumann problem is solvable only for a mean-free source
            rhs -= dom.allreduce(float(rhs.sum())) / max(n_glob, 1)
        fused = self.correction_in_ppe
        indptr, cols, vals, b = ppe.assemble(
            st.x, st.mass, st.rho, col, off, fix, rhs, u, qpos[u], nl, self.h, self.dwfac, self.eta2,
            row_start, self.lcorr if self.consistent and not fused else None, self.skip, wk.support,
            wk.moment, self.lcorr if fused else None,
            moment_out=np.zeros((st.n, self.dim)) if self.consistent and fused else None)
        if self.correction_in_ppe:
            dom.refresh_array(self.lcorr, n)
        self._tic("ppe_assembly", t0)
        sol, sinfo = self.solver.solve(indptr, cols, vals, b, st.p[u], n_glob, row_start)
        t_solved = time.perf_counter()  # what follows, the pressure handed to the particles, is correction
        self.timings["petsc_setup"] = self.timings.get("petsc_setup", 0.0) + sinfo.setup_s
        self.timings["petsc_solve"] = self.timings.get("petsc_solve", 0.0) + sinfo.solve_s
        # the unknowns and Dirichlet particles first; a dummy's column is its parent's, which may be
        # another rank's row, so dummies take their pressure from the refreshed parent
        p_own = fix[:n].copy()
        mine = col[:n] >= 0
        mine[self.dummies] = False
        p_own[mine] = sol[col[:n][mine] - row_start] + off[:n][mine]
        st.p[:n] = p_own
        dom.refresh(st, ("p",))
        dd, w = self.dummies, self.parent[self.dummies]
        if case.scheme.dummy_pressure == "corrector_hydrostatic":
            st.p[dd] = st.p[w] + st.rho0[dd] * ((st.x[dd] - st.x[w]) @ self.g)
        else:
            st.p[dd] = np.where(col[dd] < 0, fix[dd], st.p[w] + off[dd])
        dom.refresh(st, ("p",))
        return sinfo, n_glob, t_solved

    def _correct(self, st, wk: Work, fs, dt) -> None:
        """Step 8 (and 10): u^{n+1} = u* - dt grad P / rho, then the position update and shifting."""
        nl, case = self.nl, self.case
        mv, mv_off = self._moving_rows()
        acc_p = np.zeros((st.n, self.dim))
        floor = None
        if self.floored:
            floor = np.zeros(st.n)
            operators.pressure_floor(st.x, st.p, self.skip, mv, mv_off, nl.indices, self.h, floor)
        operators.pressure_accel(st.x, st.p, st.mass, st.rho, st.rho0, self.lcorr, fs, self.skip, mv, mv_off,
                                 nl.indices, self.h, self.dwfac, self.correct, self.symmetric, acc_p, floor)
        # centred: Shao & Lo 2003; else MPS-style, first order
        integrate.correct(st.x, st.u, acc_p, mv, dt, wk.x_n, wk.u_n, case.scheme.position_update == "centred")
        if self.erosion is not None:
            self.erosion.settling_drift(st, dt)
        moved = np.zeros(st.n)
        erodible = self.erosion is not None
        walls.keep_out(st.x, st.u, st.normal, st.kind, *self.wall_rows, self.dx, erodible, moved, self.margin)
        self.kept_out += int(np.count_nonzero(moved[mv] > 0))  # a run that needs it often is under-resolved
        if self.shift:
            self.domain.refresh(st, ("x", "u"))
            shifting.shift(self, st, fs)

    def _finish(self, st, wk: Work, dt) -> tuple[StepInfo, float]:
        """Guards and the next dt (step 12), then erosion and the open boundaries; with the time spent
        rebuilding the lists when these changed the particles."""
        dom, case, mv = self.domain, self.case, self.moving
        st.t += dt
        st.step += 1
        check_finite(st, mv, dom)
        check_inside(st, dom, 0.5 * self.dx)
        dom.refresh(st, ("x", "u"))
        umax2, du2 = integrate.extremes(st.u, wk.u_n, mv)
        umax = dom.allreduce(float(np.sqrt(umax2)), "max")
        amax = dom.allreduce(float(np.sqrt(du2)) / dt, "max")

        nu_t = dom.allreduce(float(self.nu_t.max(initial=0.0)), "max") if self.sps else 0.0
        # the applied body force limits dt even where the pressure balances it: in a fluid at rest the
        # net acceleration is ~0, and dt would grow until the projection goes unstable
        st.dt = timestep.next_dt(case.time, self.dx, self.h, umax, case.physics.nu + nu_t, amax, dt,
                                 self.body)
        if st.dt < case.time.dt_min:
            raise SimulationError(f"time step {st.dt:.3e} s fell below dt_min = {case.time.dt_min:.3e} s at "
                                  f"step {st.step}, t = {st.t:.6g} s (max |u| = {umax:.3g} m/s, "
                                  f"max |a| = {amax:.3g} m/s^2): the run is unstable")
        eroded = self.erosion is not None and self.erosion.erode(st, self)
        rebuild = eroded
        if self.openbc is not None:
            skin_used = self._skin_used(st) or eroded
            # particles entered, left or changed kind: new rows and neighbour lists
            rebuild = self.openbc.exchange(st, force=skin_used) or skin_used
            self.skin_checked = True  # the next step need not check again before it moves anything
        t_rebuild = 0.0
        if rebuild:
            t = time.perf_counter()
            self.rebuild(st)
            t_rebuild = time.perf_counter() - t
        if eroded:
            self.erosion.update_normals(st, self)
        info = StepInfo()
        info.umax = umax
        return info, t_rebuild


def list_cell(h: float, dx: float) -> float:
    """The neighbour grid's cell: for the kernel support 2h plus the largest skin, REACH cells a radius."""
    return (2.0 * h + SKIN * dx) / neighbours.REACH


def next_skin(moved: float, steps: float) -> float:
    """The Verlet skin (in dx) for the next list, from the largest displacement ``moved`` (dx) over the
    ``steps`` the last list served: a build every s / 2d steps costs B 2d / s a step, the skin's pairs C s,
    and their sum is least at s = sqrt(2 d B / C) (dynamic pair-list buffer, as in GROMACS)."""
    d = moved / max(steps, 0.5)
    return float(np.clip(np.sqrt(2.0 * d * BUILD_COST_DX), SKIN_MIN, SKIN))


def lattice_sum(dim: int, h_factor: float) -> float:
    """sum_j dx^d W_ij over a full lattice, per unit rho0."""
    return float(np.sum(w_array(lattice_distances(dim), h_factor, dim)))


def divergence_from_sig(sig, rho0, rho):
    """(div u)_i = -(1/rho_i) sum_j M_j u_ij.grad_i W_ij = -(rho0_i/rho_i) sig_i (continuity form)."""
    return -sig * rho0 / rho
