"""The erosion step (Wang et al. 2018 sec. 2.2, SPEC 9.5): interface bed particles (IWP) whose bed shear
stress reaches the slope-corrected critical stress become turbidity water particles (TWP), and the bed's
layers are relabelled around them. The scheme calls ``erode`` at the end of a step and rebuilds its lists
when it returns True; only the interface is ever looked at, so dormant layers cost nothing."""

from __future__ import annotations

import logging
import math

import numpy as np

from .. import kinds, neighbours
from ..kernel import factors
from ..viscosity import KAPPA
from . import bed, threshold

log = logging.getLogger("pisph")

SHEAR_LAWS = {"eq23": 0, "log_law": 1}
SLOPE_LAWS = {"dey": 0, "dey_gamma0": 1, "none": 2}
#: SPEC 9.5's relabelling radii, in dx: an interface particle has water within 1.5 D, a bed dummy an
#: interface particle within 2.4 D (two layers under a flat interface, as the walls have)
WET_RADIUS = 1.5
DUMMY_RADIUS = 2.4
#: an interface particle more than this (in dx) under the mean height of the interface round it lies in a
#: pit: its normal is vertical
PIT_SAG = 0.5
#: the ``st.tables`` keys of the TWPs' pick-up memory (``Erosion.born``)
BORN_GID, BORN_X = "twp_born_gid", "twp_born_x"


def twp_density(sed, dx: float, rho_w: float) -> float:
    """Wang et al. 2018 eqs. (24)-(25) as corrected in SPEC 9.5: a TWP of size D = dx holds the bed-load
    layer delta_b at the mean concentration C_b/2, rho = c rho_s + (1 - c) rho_w with c = (C_b/2)(delta_b/D)
    (1061.875 kg/m^3 for the paper's C_b = 0.3, delta_b = 5 mm, D = 2 cm)."""
    c = min(1.0, 0.5 * sed.concentration * sed.bed_layer_thickness / dx)
    return c * sed.grain_density + (1.0 - c) * rho_w


def critical_stress(case) -> float:
    """The horizontal bed's tau_c: the case's value, 0.18 Pa by default, or a Shields fit (SPEC 9.1)."""
    sed = case.sediment
    if sed.shields_fit != "none":
        nu = threshold.water_viscosity(sed.water_temperature)
        return threshold.critical_stress(sed.shields_fit, sed.d50, sed.grain_density, case.physics.rho0, nu,
                                         abs(case.physics.gravity[-1]))
    return sed.critical_stress if sed.critical_stress is not None else 0.18


def near_points(x: np.ndarray, pts: np.ndarray, reach: float) -> np.ndarray:
    """Which of ``x`` may lie within ``reach`` of some point of ``pts`` (a superset: same or adjacent cell
    of a grid of side ``reach``)."""
    if pts.shape[0] == 0 or x.shape[0] == 0:
        return np.zeros(x.shape[0], bool)
    dim = x.shape[1]
    lo = np.minimum(x.min(axis=0), pts.min(axis=0)) - reach
    span = np.floor((np.maximum(x.max(axis=0), pts.max(axis=0)) - lo) / reach).astype(np.int64) + 3

    def key(c):
        k = np.zeros(c.shape[0], np.int64)
        for d in range(dim):
            k = k * span[d] + c[:, d]
        return k

    cp = np.floor((pts - lo) / reach).astype(np.int64)
    offs = np.stack(np.meshgrid(*([np.arange(-1, 2)] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
    keys = np.unique(np.concatenate([key(cp + o) for o in offs]))
    return np.isin(key(np.floor((x - lo) / reach).astype(np.int64)), keys)


class Erosion:
    def __init__(self, case, domain):
        sed = case.sediment
        self.case, self.domain, self.sed = case, domain, sed
        d = case.discretisation
        self.dim, self.dx, self.h = case.dim, d.dx, case.h
        self.wfac = factors(self.dim, self.h)[0]
        self.tau_c = critical_stress(case)
        self.tan_phi = math.tan(math.radians(sed.repose_angle))
        self.rho_w = case.physics.rho0
        self.rho_twp = twp_density(sed, self.dx, self.rho_w)
        g, s = abs(case.physics.gravity[-1]), sed.grain_density / self.rho_w
        self.w_s = sed.settling_velocity or threshold.settling_velocity(sed.d50, s, case.physics.nu, g)
        levels = int(round(sed.bed_depth / self.dx))
        # the lowest wall_layers layers never erode: the last interface keeps its wall_layers - 1 dummies
        self.z_floor = -(levels - d.wall_layers) * self.dx - 0.25 * self.dx
        self.ks = case.geometry.params.get("bed_roughness") or 0.0
        from ..geometry.flume import cylinder_x, cylinder_y

        self.axis = np.array([cylinder_x(case)] + ([cylinder_y(case)] if self.dim == 3 else []))
        self.radius = case.geometry.params["erodible_radius"]
        diameter = case.geometry.params.get("cylinder_diameter")
        self.pile_radius = 0.5 * diameter if self.dim == 3 and diameter is not None else None
        self.shear_law, self.slope_law = SHEAR_LAWS[sed.bed_shear], SLOPE_LAWS[sed.slope_correction]
        self.tau_b = self.ratio = None

    def summary(self) -> str:
        return (f"sediment: tau_c = {self.tau_c:.4g} Pa, TWP density {self.rho_twp:.4g} kg/m^3, erodible "
                f"down to z = {self.z_floor + 0.25 * self.dx:.4g} m, bed shear {self.sed.bed_shear}, slope "
                f"{self.sed.slope_correction}"
                + (f", deposition below u* = w_s = {self.w_s:.3g} m/s" if self.sed.deposition else ""))

    # -- normals ----------------------------------------------------------------------------------
    def update_normals(self, st, stepper) -> None:
        """MLS normals of the interface (SPEC 9.3) over the scheme's lists, after every rebuild that
        followed an erosion and at the start."""
        rows, off = self._bed_rows(stepper)
        bed.mls_normals(st.x, st.kind, rows, off, stepper.nl.indices, self.h, self.wfac, PIT_SAG * self.dx,
                        st.normal)
        self.domain.refresh(st, ("normal",))

    def _bed_rows(self, stepper):
        nm, ns = stepper.n_moving, stepper.solid.size
        return stepper.solid, stepper.nl.offsets[nm: nm + ns + 1]

    # -- the criterion ----------------------------------------------------------------------------
    def evaluate(self, st, stepper) -> np.ndarray:
        """Owned interface particles that erode now (tau_b >= tau_c * Dey's factor), over the scheme's
        neighbour lists; ``tau_b`` and ``ratio`` are kept for the output."""
        rows, off = self._bed_rows(stepper)
        u_bed = np.zeros((st.n, self.dim))
        zp = np.zeros(st.n)
        bed.near_bed_velocity(st.x, st.u, st.kind, st.normal, rows, off, stepper.nl.indices, self.h,
                              self.wfac, u_bed, zp)
        self.tau_b, self.ratio = np.zeros(st.n), np.full(st.n, np.inf)
        tdir = np.zeros((st.n, self.dim))
        bed.erosion_criterion(st.x, st.kind, st.normal, u_bed, zp, rows, self.axis, self.radius, self.z_floor,
                              self.rho_w, KAPPA, self.case.physics.nu, self.ks, self.tan_phi,
                              self.sed.lift_drag_ratio, self.shear_law, self.slope_law, self.tau_b,
                              self.ratio, tdir)
        self.u_bed = u_bed
        go = rows[(st.kind[rows] == kinds.BED) & (self.tau_b[rows] >= self.tau_c * self.ratio[rows])]
        return go

    def erode(self, st, stepper) -> bool:
        """One erosion check: convert, relabel; True when any rank changed a kind (the lists must be
        rebuilt). At most one layer per check, since only the interface at its start is looked at."""
        if st.step % self.sed.check_every:
            return False
        go = self.evaluate(st, stepper)
        settle = self._settling(st, stepper, go) if self.sed.deposition else np.zeros(0, np.int64)
        counts = self.domain.allreduce_array(np.array([go.size, settle.size]), "sum")
        n_go, n_settle = int(counts[0]), int(counts[1])
        if n_go + n_settle == 0:
            return False
        self._to_turbid(st, go)
        self._to_bed(st, settle)
        if self.sed.deposition:
            self._remember(st, np.concatenate(self.domain.allgather(st.gid[go].copy())),
                           np.concatenate(self.domain.allgather(st.x[go].copy())))
        changed = np.concatenate([go, settle])
        fresh = np.concatenate(self.domain.allgather(st.x[changed].copy()))
        self._relabel(st, fresh)
        st.extra["eroded"] = int(st.extra.get("eroded", 0)) + n_go
        st.extra["deposited"] = int(st.extra.get("deposited", 0)) + n_settle
        return True

    def settling_drift(self, st, dt: float) -> None:
        """With deposition on, the grains of a TWP fall through the water at w_s: the TWP drifts down by
        w_s dt a step (the slip of a drift-flux model). The paper's TWPs, which never settle, follow the
        water, and so do they with deposition off."""
        if self.sed.deposition:
            twp = np.flatnonzero(st.kind[: st.n_owned] == kinds.TURBID)
            st.x[twp, -1] -= self.w_s * dt

    def _settling(self, st, stepper, go) -> np.ndarray:
        """Owned TWPs that settle now (``sediment.deposition``): on an interface particle within 1.5 D
        under them, not eroding, whose bed shear velocity is under the settling velocity w_s, the flow
        no longer keeps the grains in suspension (the suspension criterion u* > w_s of Bagnold and Van
        Rijn 1984)."""
        tau = self.tau_b.copy()
        tau[go] = np.inf
        self.domain.refresh_array(tau, st.n_owned)
        rows, off = stepper.moving, stepper.nl.offsets[: stepper.n_moving + 1]
        on = np.full(rows.size, -1, np.int64)
        bed.settling(st.x, st.kind, tau, rows, off, stepper.nl.indices, self.dx, self.rho_w * self.w_s**2, on)
        cand, support = rows[on >= 0], on[on >= 0]
        born_gid, born_x = self.born(st)
        if born_gid.size:
            pos = np.minimum(np.searchsorted(born_gid, st.gid[cand]), born_gid.size - 1)
            known = born_gid[pos] == st.gid[cand]
            moved = np.linalg.norm(st.x[cand] - born_x[pos], axis=1) >= self.dx
            cand, support = cand[~known | moved], support[~known | moved]
        # one deposit per column and step, on any rank count: the lowest TWP id wins a contested site
        pairs = np.concatenate(self.domain.allgather(np.column_stack([st.gid[support], st.gid[cand]])))
        order = np.lexsort((pairs[:, 1], pairs[:, 0]))
        first = np.ones(order.size, bool)
        first[1:] = pairs[order[1:], 0] != pairs[order[:-1], 0]
        winners = np.isin(st.gid[cand], pairs[order[first], 1])
        cand, support = cand[winners], support[winners]
        # the deposit takes the site one spacing over its column: the bed stays a height field
        st.x[cand] = st.x[support]
        st.x[cand, -1] += self.dx
        return cand

    def born(self, st) -> tuple[np.ndarray, np.ndarray]:
        """Where each TWP of this run was picked up (global ids, sorted, and positions): one settles only
        once it has travelled a spacing, or every new TWP, which shields the interface under it, would
        settle back. Kept in ``st.tables``, the same on every rank, so that a restart remembers them."""
        return (st.tables.get(BORN_GID, np.zeros(0, np.int64)),
                st.tables.get(BORN_X, np.zeros((0, self.dim))))

    def _remember(self, st, gid, x) -> None:
        """Where the TWPs ``gid`` were picked up now; a re-eroded deposit's earlier pick-up is forgotten (a
        stale one let it settle straight back: one particle eroded and redeposited on every check)."""
        born_gid, born_x = self.born(st)
        keep = ~np.isin(born_gid, gid)
        order = np.argsort(np.concatenate([born_gid[keep], gid]), kind="stable")
        st.tables[BORN_GID] = np.concatenate([born_gid[keep], gid])[order]
        st.tables[BORN_X] = np.concatenate([born_x[keep], x])[order]

    def _to_bed(self, st, settle) -> None:
        """TWP -> interface particle where it is: the bed particle's mass and density again, at rest."""
        st.kind[settle] = kinds.BED
        st.rho0[settle] = self.rho_w
        st.rho[settle] = self.rho_w
        st.mass[settle] = self.rho_w * self.dx**self.dim
        st.u[settle] = 0.0
        st.normal[settle] = 0.0
        st.normal[settle, -1] = 1.0
        st.parent_gid[settle] = -1

    def _to_turbid(self, st, go) -> None:
        """IWP -> TWP with the mixture density, its mass rho_TWP D^dim, and the near-bed velocity at its
        place (SPEC 9.5)."""
        st.kind[go] = kinds.TURBID
        st.rho0[go] = self.rho_twp
        st.rho[go] = self.rho_twp
        st.mass[go] = self.rho_twp * self.dx**self.dim
        st.u[go] = self.u_bed[go] if self.sed.twp_velocity == "interpolated" else 0.0
        st.normal[go] = 0.0
        st.parent_gid[go] = -1

    # -- relabelling (SPEC 9.5) ---------------------------------------------------------------------
    def _relabel(self, st, fresh: np.ndarray) -> None:
        """Bed particles near the new TWPs: interface if water is within 1.5 D, else a dummy of the nearest
        interface particle within 2.4 D, else dormant. The pile under the bed likewise: its outer ring
        turns wall where water reaches it, and a buried particle within 2.4 D of a pile wall particle
        turns that one's dummy, so the water in the hole always sees a full pile."""
        dom, dx = self.domain, self.dx
        dom.refresh(st, ("x", "kind", "mass", "rho0", "rho", "u"))  # x: deposits moved onto their column
        n, k = st.n_owned, st.kind
        pile = self._pile(st)
        cand = np.flatnonzero(kinds.mask(k[:n], kinds.SEDIMENT) | pile[:n])
        rows = cand[near_points(st.x[cand], fresh, (WET_RADIUS + DUMMY_RADIUS + 0.5) * dx)]
        # DUMMY and BURIED too: pile particles that turn wall in the first pass are parents in the second
        seen = (kinds.FLUID, kinds.TURBID, kinds.WALL, kinds.DUMMY, kinds.BURIED) + kinds.SEDIMENT
        others = np.flatnonzero(kinds.mask(k, seen))
        origin = dom.grid_origin(st.x[others])
        nl = neighbours.build(st.x, rows, others, DUMMY_RADIUS * dx * (1 + 1e-9), origin, st.gid)
        wet = np.zeros(rows.size, np.bool_)
        bed.near_water(st.x, k, rows, nl.offsets, nl.indices, (WET_RADIUS * dx) ** 2, wet)
        sed = kinds.mask(k[rows], kinds.SEDIMENT)
        k[rows[sed]] = np.where(wet[sed], kinds.BED, kinds.DORMANT)
        st.parent_gid[rows[sed]] = -1
        outer = pile[rows] & (self._axis_distance(st.x[rows]) > (self.pile_radius or 0.0) - 0.25 * dx)
        woken = outer & wet
        k[rows[woken]] = kinds.WALL
        st.parent_gid[rows[woken]] = -1
        dom.refresh(st, ("kind",))
        # second pass, with every rank's new interface and pile walls: dummies and their parents
        for mask, target in ((sed & ~wet, kinds.BED), (pile[rows] & ~woken, kinds.WALL)):
            near = np.full(rows.size, -1, np.int64)
            bed.nearest_of_kind(st.x, k, st.gid, rows, nl.offsets, nl.indices, target,
                                (DUMMY_RADIUS * dx) ** 2, near)
            dummy = mask & (near >= 0)
            k[rows[dummy]] = kinds.BED_DUMMY if target == kinds.BED else kinds.DUMMY
            st.parent_gid[rows[dummy]] = st.gid[near[dummy]]
        dom.refresh(st, ("kind", "parent_gid"))

    def _axis_distance(self, x) -> np.ndarray:
        return np.linalg.norm(x[:, : self.dim - 1] - self.axis, axis=1)

    def _pile(self, st) -> np.ndarray:
        """The pile's particles under the bed surface (2D and no pile: none)."""
        if self.pile_radius is None:
            return np.zeros(st.n, bool)
        r = self._axis_distance(st.x)
        return (kinds.mask(st.kind, (kinds.BURIED, kinds.DUMMY)) & (r < self.pile_radius + 0.25 * self.dx)
                & (st.x[:, -1] < -0.5 * self.dx))
