"""Issue 5's physics checks on the 2D erodible channel (``cases/erosion_channel_2d.toml``): the bed erodes
on one side of the threshold and not on the other, a slope beyond repose fails whatever the flow, and the
sediment is conserved between the bed and the turbidity water particles."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from pisph import kinds
from pisph.neighbours import build
from pisph.runner import Simulation
from pisph.sediment import bed
from pisph.sediment.erosion import Erosion
from pisph.sediment.scour import make_grid, measure

from .runs import simulation

pytestmark = pytest.mark.slow


def run(tmp_path, t_end, *overrides):
    sim = simulation("erosion_channel_2d", tmp_path, f"time.t_end={t_end}", *overrides)
    st = sim.state
    grid = make_grid(st, sim.case, sim.domain)
    while st.t < t_end - 1e-9:
        sim.stepper.step(st)
    return sim, measure(st, sim.case, grid, sim.domain)[0]


def undisturbed_stress(sim) -> float:
    """rho u*^2 of the inflow's log law: the wall function's bed stress under a developed flow."""
    return sim.case.physics.rho0 * sim.stepper.openbc.profile.u_star ** 2


@pytest.mark.parametrize("factor, erodes", [(0.75, True), (1.33, False)])
def test_log_law_threshold_both_sides(tmp_path, factor, erodes):
    """With the wall-function bed stress the undisturbed bed carries rho u*^2 (0.09 Pa here; measured
    0.084-0.090 Pa over the run): a critical stress 25 % under it erodes the bed, one 33 % over it
    leaves every particle in place."""
    probe = simulation("erosion_channel_2d", tmp_path / "probe")
    tau0 = undisturbed_stress(probe)
    sim, row = run(tmp_path, 0.5, 'sediment.bed_shear="log_law"', f"sediment.critical_stress={factor * tau0}")
    st = sim.state
    n_bed = np.count_nonzero(st.kind[: st.n_owned] == kinds.BED)
    dx = sim.case.discretisation.dx
    if erodes:
        assert row["eroded"] >= 15, row  # of 20 erodible interface particles: the first layer goes
        # whole layers, and never into the floor: 0.1 m of sediment at dx = 0.02 m, its lowest three
        # layers fixed, erode at most three layers
        layers = round(row["max_cell"] / dx)
        assert row["max_cell"] == pytest.approx(layers * dx) and 1 <= layers <= 3, row
    else:
        assert row["eroded"] == 0 and row["max_cell"] == 0.0 and n_bed > 0, row


@pytest.mark.parametrize("tau_c, erodes", [(0.18, True), (20.0, False)])
def test_eq23_threshold_both_sides(tmp_path, tau_c, erodes):
    """Eq. (23), tau_b = rho (kappa u_b)^2, reads the near-bed water at ~0.15 m/s at this spacing: 3-5 Pa.
    The paper's 0.18 Pa erodes, 20 Pa does not."""
    sim, row = run(tmp_path, 0.2, f"sediment.critical_stress={tau_c}")
    tau = sim.stepper.erosion.tau_b
    assert (row["eroded"] > 0) == erodes, row
    if not erodes:
        assert 1.0 < np.nanmax(tau[np.isfinite(tau)]) < tau_c


def test_sediment_is_conserved(tmp_path):
    """Every eroded bed particle is one TWP (none reaches the outlet in 1 s), and the volume missing from
    the bed map equals the eroded particles' volume: 2D columns sit one per cell, so exactly."""
    sim, row = run(tmp_path, 1.0, 'sediment.twp_velocity="interpolated"')
    st = sim.state
    assert row["eroded"] >= 40, row  # several layers, through the relabelling
    assert row["turbid"] == row["eroded"]
    assert row["map_volume"] == pytest.approx(row["net_volume"], rel=1e-12)
    assert st.extra["eroded"] == row["eroded"]
    # the bed keeps its layering under the new interface: every interface particle has water within the
    # kernel support (it was labelled with water within 1.5 dx, which has moved on since), and no dormant
    # one has water within 1.5 dx
    k, x = st.kind[: st.n_owned], st.x[: st.n_owned]
    water = x[kinds.mask(k, kinds.MOVING)]

    def gap(sel):
        return np.min(np.linalg.norm(x[sel][:, None] - water[None], axis=2), axis=1)

    dx = sim.case.discretisation.dx
    assert np.all(gap(k == kinds.BED) < 2.4 * dx)
    if np.any(k == kinds.DORMANT):
        assert gap(k == kinds.DORMANT).min() > 1.5 * dx


def criterion(normal_tilt_deg: float, flow: float, tau_c: float):
    """The erosion criterion on a lone interface particle of a bed tilted by ``normal_tilt_deg`` about y,
    under a near-bed flow of ``flow`` m/s along x (eq. (23) stress)."""
    b = math.radians(normal_tilt_deg)
    x = np.zeros((1, 3))
    n = np.array([[math.sin(b), 0.0, math.cos(b)]])
    u = np.array([[flow, 0.0, 0.0]])
    tau, ratio, tdir = np.zeros(1), np.zeros(1), np.zeros((1, 3))
    bed.erosion_criterion(x, np.array([kinds.BED], np.int8), n, u, np.zeros(1), np.arange(1),
                          np.zeros(2), 1.0, -1.0, 1000.0, 0.4, 1e-6, 0.0, math.tan(math.radians(35.0)), 0.85,
                          0, 0, tau, ratio, tdir)
    return tau[0] >= tau_c * ratio[0], tau[0], ratio[0]


def test_slope_beyond_repose_fails():
    """Still water: a flat bed and a 30 degree slope stay, a 40 degree slope (phi = 35) fails; and a
    flow just under the flat-bed threshold erodes the downslope face of a 20 degree bed (Dey 0.5)."""
    assert not criterion(0.0, 0.0, 0.18)[0]
    assert not criterion(30.0, 0.0, 0.18)[0]
    assert criterion(40.0, 0.0, 0.18)[0]
    u_c = math.sqrt(0.18 / 1000.0) / 0.4  # eq. (23) at tau_b = tau_c
    assert not criterion(0.0, 0.95 * u_c, 0.18)[0]
    ok, tau, ratio = criterion(20.0, 0.95 * u_c, 0.18)  # n tilted towards +x: the flow goes downslope
    assert ok and ratio < 0.9


def test_relabel_search_sees_the_new_interface():
    """The relabelling's nearest-interface search: the nearer of two wins, a tie goes to the lower global
    id whatever the order, and a particle with none within 2.4 dx finds none."""
    x = np.array([[0.0, 0.0], [0.0, -0.04], [0.0, -0.06], [0.02, -0.04], [0.0, -0.12], [-0.02, -0.04]])
    kind = np.array([kinds.BED, kinds.DORMANT, kinds.DORMANT, kinds.BED, kinds.DORMANT, kinds.BED], np.int8)
    gid = np.array([0, 1, 2, 9, 4, 7])
    rows = np.array([1, 2, 4])
    nl = build(x, rows, np.arange(6), 0.048)
    out = np.full(3, -7, np.int64)
    bed.nearest_of_kind(x, kind, gid, rows, nl.offsets, nl.indices, kinds.BED, 0.048**2, out)
    # row 1: particles 3 and 5 both 0.02 away: gid 7 (index 5) beats gid 9; row 2: 5 and 3 at 0.028
    # again tie, 5 wins; row 4 at -0.12: the nearest interface is 0.08 away, beyond 2.4 dx
    assert out.tolist() == [5, 5, -1]


#: the wall function's bed shear and a threshold it exceeds, TWPs moving with the water round them
ERODING = ['sediment.bed_shear="log_law"', "sediment.critical_stress=0.06",
           'sediment.twp_velocity="interpolated"']


def deposition_run(tmp_path, *extra):
    sim, row = run(tmp_path, 1.5, *ERODING, *extra)
    return sim, row, sim.state.extra.get("deposited", 0)


def test_deposition_follows_the_settling_velocity(tmp_path):
    """Off by default: nothing settles. On, a TWP that has travelled a spacing settles where the bed shear
    velocity under it is below the settling velocity: grains falling at 5 cm/s settle more than ones
    falling at 0.1 mm/s, which settle only in the pits' still water (tau_b ~ 1e-6 Pa there). Either way
    eroded - deposited = TWPs, and the bed map misses that many particles, to a column per deposit (a
    settled particle stays where it stopped, off the lattice)."""
    _, row0, dep0 = deposition_run(tmp_path / "off")
    assert row0["eroded"] > 0 and dep0 == 0
    counts = {}
    for w_s in (1e-4, 0.05):
        sim, row, dep = deposition_run(tmp_path / f"w{w_s}", "sediment.deposition=true",
                                       f"sediment.settling_velocity={w_s}")
        net = row["eroded"] - dep
        assert row["turbid"] == net
        dx = sim.case.discretisation.dx
        assert abs(row["map_volume"] - net * dx**2) <= dep * dx**2 + 1e-12, row
        counts[w_s] = dep
    assert counts[0.05] > max(counts[1e-4], 0) and counts[0.05] > 0.2 * row["eroded"], counts


def test_settling_kernel_both_sides():
    """The settling test on one TWP over one interface particle: it settles under tau_max, not over it,
    not when level with the bed particle or further than 1.5 dx."""
    dx = 0.02

    def settles(dz, tau, lateral=0.0):
        x = np.array([[lateral, dz], [0.0, 0.0]])
        kind = np.array([kinds.TURBID, kinds.BED], np.int8)
        out = np.full(1, -7, np.int64)
        bed.settling(x, kind, np.array([0.0, tau]), np.array([0]), np.array([0, 2]), np.array([0, 1]), dx,
                     1e-3, out)
        return out[0] == 1

    assert settles(dx, 5e-4) and not settles(dx, 2e-3)
    assert not settles(0.1 * dx, 5e-4) and not settles(dx, 5e-4, lateral=1.2 * dx)


def test_settling_needs_a_calm_site():
    """A deposit joins the bed beside its site: a TWP over a sheltered interface particle (the bottom of a
    hole) does not settle while an interface particle beside the site, on the surface, is over tau_max
    (it would be eroded again at once), and settles once that one is calm too."""
    dx = 0.02

    def settles(tau_beside):
        # TWP 0 over the hole bottom 1; particle 2 on the surface, level with the site, a spacing off it
        x = np.array([[0.0, 1.1 * dx], [0.0, 0.0], [dx, dx]])
        kind = np.array([kinds.TURBID, kinds.BED, kinds.BED], np.int8)
        out = np.full(1, -7, np.int64)
        bed.settling(x, kind, np.array([0.0, 1e-4, tau_beside]), np.array([0]), np.array([0, 2]),
                     np.array([1, 2]), dx, 1e-3, out)
        return out[0] == 1

    assert settles(5e-4) and not settles(2e-3)


def test_settling_never_buries_water():
    """A site held by another particle is not free: a deposit on water or a TWP would bury it in the bed,
    on a wall it would overlap the pile; a particle a spacing off the site does not matter."""
    dx = 0.02

    def settles(other, off=0.0):
        # TWP 0 over bed particle 1, particle 2 of kind ``other`` on the site one spacing over 1 (or off it)
        x = np.array([[0.3 * dx, 1.2 * dx], [0.0, 0.0], [off, 1.05 * dx]])
        kind = np.array([kinds.TURBID, kinds.BED, other], np.int8)
        out = np.full(1, -7, np.int64)
        bed.settling(x, kind, np.array([0.0, 1e-4, 0.0]), np.array([0]), np.array([0, 2]), np.array([1, 2]),
                     dx, 1e-3, out)
        return out[0] == 1

    assert not settles(kinds.FLUID) and not settles(kinds.TURBID) and not settles(kinds.WALL)
    assert settles(kinds.FLUID, off=-dx)


def test_a_re_eroded_deposit_forgets_its_first_pick_up():
    """A deposit eroded again settles only after travelling a spacing from where it was picked up the
    second time: its first pick-up, far away, is forgotten (kept, it let the particle settle straight back
    on every check)."""
    ero = Erosion.__new__(Erosion)
    ero.dim = 2
    st = SimpleNamespace(tables={})
    ero._remember(st, np.array([5, 3]), np.array([[0.0, 0.0], [1.0, 0.0]]))
    ero._remember(st, np.array([5]), np.array([[2.0, 0.0]]))
    born_gid, born_x = ero.born(st)
    assert born_gid.tolist() == [3, 5]
    assert born_x[:, 0].tolist() == [1.0, 2.0]


def test_a_restart_remembers_the_pick_ups(tmp_path):
    """A checkpoint carries the TWPs' pick-up memory (``st.tables``): restarted at t = 0.8 s, the run with
    deposition continues bit for bit. Without it, TWPs picked up just before the checkpoint settle straight
    back (measured over the 100 steps after: 11 deposits continuing, 47 when the memory is dropped)."""
    a = simulation("erosion_channel_2d", tmp_path, *ERODING, "sediment.deposition=true",
                   "sediment.settling_velocity=0.05")
    st = a.state
    while st.t < 0.8:
        a.stepper.step(st)
    ckpt = a.checkpoint()
    assert st.tables["twp_born_gid"].size > 0
    d0 = st.extra.get("deposited", 0)
    for _ in range(100):
        a.stepper.step(st)

    def restarted(forget: bool):
        b = Simulation(a.case, quiet=True, write_output=False, restart=str(ckpt))
        if forget:
            b.state.tables.clear()
        for _ in range(100):
            b.stepper.step(b.state)
        return b.state

    b = restarted(False)
    assert b.extra.get("deposited", 0) - d0 == st.extra.get("deposited", 0) - d0 > 0
    assert b.n_owned == st.n_owned
    np.testing.assert_array_equal(b.x[: b.n_owned], st.x[: st.n_owned])
    np.testing.assert_array_equal(b.kind[: b.n_owned], st.kind[: st.n_owned])
    forgot = restarted(True)  # the memory matters here: without it the run goes another way
    assert forgot.extra.get("deposited", 0) > b.extra.get("deposited", 0)
