"""Verification cases of the serial core at their --quick resolution (cases/*.toml).

Each test runs a shipped case and compares with an analytic solution or a reference data set. Where the
solver does not yet meet the issue's tolerance by a wide margin, a strict xfail states the gap (it fails
loudly as soon as the gap closes, so the marker cannot go stale).
"""

import numpy as np
import pytest

from pisph.analytic import poiseuille_startup

from .runs import fluid, read_curve, simulation

G = 9.81


def pressure_error(sim, fl):
    st, rho0 = sim.state, sim.case.physics.rho0
    H = sim.scene.info["water_depth"]
    p_ref = rho0 * G * (H - st.x[fl, -1])
    return np.sqrt(np.mean((st.p[fl] - p_ref) ** 2)) / (rho0 * G * H)


def run_tank(name, tmp_path):
    """Run to t = 1 s; the pressure error is taken at every step of the last 0.1 s."""
    sim = simulation(name, tmp_path)
    st = sim.state
    fl = fluid(st)
    x0 = st.x[fl].copy()
    errors = []
    while st.t < sim.case.time.t_end - 1e-12:
        sim.stepper.step(st)
        if st.t > 0.9:
            errors.append(pressure_error(sim, fluid(st)))
    disp = np.linalg.norm(st.x[fluid(st)] - x0, axis=1) / sim.case.discretisation.dx
    return st, np.array(errors), disp


@pytest.mark.parametrize("name", ["hydrostatic_2d", "hydrostatic_3d"])
def test_hydrostatic_tank_stays_at_rest(name, tmp_path):
    """SPEC 12 test 3 / the issue: after 1 s the pressure is rho g (H - z) within 2 % of rho g H
    (relative L2) at every step of the last 0.1 s, and no particle has moved more than 0.5 dx.
    Measured at the quick resolution (2026-12-24, the consistent Laplacian): 0.04 % and 0.01 dx in 2D,
    0.04 % and 0.03 dx in 3D (0.09 % / 0.02 dx and 0.14 % / 0.02 dx with eq. (13)). Each of the
    three defaults that make this hold fails it alone: with the symmetric pressure gradient particles
    drift 2.5 dx in 1 s, with the paper's zero-offset dummies they leave through the side walls within
    0.6 s, and without the density relaxation the tank blows up after 1.2 s (benchmarks/stability.py)."""
    st, errors, disp = run_tank(name, tmp_path)
    assert st.t == pytest.approx(1.0, abs=1e-9)
    assert errors.max() < 0.02, f"pressure error up to {errors.max():.4f} of rho g H"
    assert disp.max() < 0.5, f"a particle moved {disp.max():.2f} dx"


@pytest.mark.parametrize("laplacian, holds", [("consistent", True), ("eq13", False)])
def test_resting_tank_at_three_times_the_step(laplacian, holds, tmp_path):
    """The 2D tank for 3 s at dt = 0.18 sqrt(h / g), three times the default body-force limit (dt_max
    lifted). The consistent Laplacian solves the hydrostatic pressure exactly up to the free
    surface and holds the water still: measured drift 0.08 dx, pressure error 0.03 % (0.19 dx while the
    density relaxation was a fixed fraction per step, before 2026-12-24). Eq. (13)'s
    Laplacian leaves the surface particles a residual force that the density relaxation balances with a
    compression growing as dt^2, and the tank blows up after ~1.2 s (benchmarks/stability.py, ``dt``);
    at the default 0.0625 it holds (the test above)."""
    from pisph.diagnostics import SimulationError

    sim = simulation("hydrostatic_2d", tmp_path, "time.gravity_number=0.18", "time.dt_max=1.0",
                     "time.t_end=3.0", f"scheme.laplacian={laplacian!r}")
    st = sim.state
    x0 = st.x[fluid(st)].copy()
    try:
        while st.t < 3.0 - 1e-12:
            sim.stepper.step(st)
    except SimulationError:
        assert not holds
        return
    drift = np.linalg.norm(st.x[fluid(st)] - x0, axis=1).max() / sim.case.discretisation.dx
    still = drift < 0.5 and pressure_error(sim, fluid(st)) < 0.02
    assert still == holds, (drift, pressure_error(sim, fluid(st)))


def surge_front(name, tmp_path, column_key="column_width", quick=True, cfl=None):
    """Surge front Z/L against T = t sqrt(2 g / L), sampled every step."""
    sim = simulation(name, tmp_path, *([f"time.cfl={cfl}"] if cfl else []), quick=quick)
    st = sim.state
    L = sim.scene.info[column_key]
    T, Z = [0.0], [st.x[fluid(st), 0].max() / L]
    while st.t < sim.case.time.t_end - 1e-12:
        sim.stepper.step(st)
        T.append(st.t * np.sqrt(2 * G / L))
        Z.append(st.x[fluid(st), 0].max() / L)
    return np.array(T), np.array(Z)


def front_errors(T, Z, ref, t_max):
    ref = ref[(ref[:, 0] > 0) & (ref[:, 0] <= t_max)]
    assert T[-1] >= ref[-1, 0], "the run ended before the last reference point"
    return ref[:, 0], np.interp(ref[:, 0], T, Z) / ref[:, 1] - 1.0


@pytest.fixture(scope="module")
def koshizuka(tmp_path_factory):
    return surge_front("dam_break_2d", tmp_path_factory.mktemp("db"))


def test_dam_break_front_matches_mps(koshizuka):
    """Koshizuka & Oka's own MPS run solves the same incompressible problem: agree within 7.5 % up to
    T = 2.5 at the quick resolution (L/20: 6.8 %; 4.7 % at the case's L/33; 6.9 and 4.8 % with the plain
    symmetric gradient), a margin of the order of the spread between two digitisations of the same curves
    (~7 %, shared/data/README.md)."""
    T, Z = koshizuka
    _, rel = front_errors(T, Z, read_curve("koshizuka_oka_1996_mps.csv"), 2.5)
    assert np.max(np.abs(rel)) < 0.075, rel


def test_dam_break_front_experiment(koshizuka):
    """The experiment: within 10 % at every data point up to T = 2.5 (the issue's target) at the quick
    resolution L/20. Measured 9.7 % up to T = 2.5 with the floored gradient (9.4 % with the plain one;
    12.4 % at L/33, the test below): the front runs ahead of the experiment for T > 1.9, as Koshizuka &
    Oka's own MPS run does (the test above: we stay within 7.5 % of it). 10.6 % before the consistent
    Laplacian became the default and the density relaxation a rate per unit of time (2026-12-24)."""
    T, Z = koshizuka
    _, rel = front_errors(T, Z, read_curve("koshizuka_oka_1996_exp.csv"), 2.5)
    assert np.max(np.abs(rel)) < 0.10, rel


def test_dam_break_at_the_peer_resolution(tmp_path):
    """The case's own dx = 0.03 m (the PySPH comparison's) runs to t = 0.6 s (T = 2.66) and its front stays
    within 7.5 % of the MPS run (measured 4.7 %) and 15 % of both digitisations of the experiment (12.4 %
    against the first; 12.7 and 13.6 % with the plain symmetric gradient). The "neighbours" surface layer
    of shifting blew this run up at t = 0.41 s while it left that layer unshifted (it runs to 0.6 s since
    the layer shifts tangentially, 2026-12-21)."""
    T, Z = surge_front("dam_break_2d", tmp_path, quick=False)
    _, rel = front_errors(T, Z, read_curve("koshizuka_oka_1996_mps.csv"), 2.5)
    assert np.max(np.abs(rel)) < 0.075, rel
    _, rel = front_errors(T, Z, read_curve("koshizuka_oka_1996_exp.csv"), 2.5)
    assert np.max(np.abs(rel)) < 0.15, rel
    second = read_curve("koshizuka_oka_1996_exp_dualsphysics.csv")  # t [s], x [m], for the case's L = 1 m
    _, rel = front_errors(T, Z, np.column_stack([second[:, 0] * np.sqrt(2 * G), second[:, 1]]), 2.5)
    assert np.max(np.abs(rel)) < 0.15, rel


def test_dam_break_rebuilds_its_lists_once_a_step(tmp_path):
    """Through the collapse the flow moves a fifth of a spacing a step, past the Verlet skin's half, so
    the lists are rebuilt about once a step (at r*): at least every other step, or the skin test has gone
    blind, and at most 1.25 times a step (measured: 137 rebuilds in 150 steps at the quick dx). Migrating
    particles at every step start as well made it 205 (scheme.MIGRATE_EVERY)."""
    sim = simulation("dam_break_2d", tmp_path)
    rebuilds = sum(sim.stepper.step(sim.state).rebuilds for _ in range(150))
    assert 75 <= rebuilds <= 1.25 * 150, rebuilds


def column_pressure_history(tmp_path, form, t_end):
    """The median fluid pressure of the dam break at dx = 0.01 m (100 spacings across the column, 200 up)
    at every step, over rho g 2L: the column's level, which a few particles' spike at the surge's tip does
    not move (the mean jumped by 0.3 rho g 2L for one step at t = 0.25 s)."""
    sim = simulation("dam_break_2d", tmp_path, "discretisation.dx=0.01", f"time.t_end={t_end}",
                     f"scheme.pressure_gradient={form!r}", quick=False)
    st = sim.state
    scale = sim.case.physics.rho0 * G * 2.0 * sim.scene.info["column_width"]
    history = []
    while st.t < t_end - 1e-12:
        sim.stepper.step(st)
        history.append(np.median(st.p[fluid(st)]) / scale)
    return np.array(history)


@pytest.mark.long
def test_fine_dam_break_column_holds_its_pressure(tmp_path):
    """At dx = 0.01 m the plain symmetric gradient lets the column's lowest pressure mode alternate from one
    step to the next and grow from t ~ 0.25 s (the bed pressure 2.0e4 / 1.0e4 Pa on alternate steps at
    0.30 s, +-1e5 Pa by 0.4 s; rho g 2L is 1.96e4); the floored form (the cases' own) holds it. Bound: the
    median fluid pressure (over a running window of 5 steps, which passes over the one-step spikes both
    forms show from t ~ 0.24 s) stays in (0, rho g L], the median of a column 2L high at rest, which the
    collapse only lowers, up to t = 0.45 s (before the impact on the far wall). Measured: 0.04-0.37 floored,
    -2.8 to 3.6 plain. About 4 minutes here."""
    history = column_pressure_history(tmp_path, "symmetric_floor", 0.45)
    level = np.median(np.lib.stride_tricks.sliding_window_view(history, 5), axis=1)
    assert 0.0 < level.min() and level.max() <= 0.5, (level.min(), level.max())


def test_martin_moyce_front(tmp_path):
    """Martin & Moyce (1952), a = 2.25 in: within 20 % up to T = 2.5; the early lead is the gate-opening
    time of the experiment, which the simulation does not have."""
    T, Z = surge_front("martin_moyce_2d", tmp_path)
    _, rel = front_errors(T, Z, read_curve("martin_moyce_1952_a2.25in.csv"), 2.5)
    assert np.max(np.abs(rel)) < 0.20, rel


def test_martin_moyce_front_does_not_depend_on_the_step(tmp_path):
    """Halving the step (CFL 0.25 -> 0.125) moves the front by under 1.5 % of its position at every data
    point: measured 0.3 % with the density relaxation's rate held per unit of time (timestep.
    relaxation_per_step). While it was alpha per step it moved it by 5.6 % (14.0 % ahead of the
    experiment at CFL 0.25, 19.8 % at 0.125, 34 % at 0.0625): alpha eps / dt^2 moves a particle by about
    alpha eps h per step whatever dt is."""
    ref = read_curve("martin_moyce_1952_a2.25in.csv")
    fronts = []
    for cfl in (0.25, 0.125):
        sim_T, sim_Z = surge_front("martin_moyce_2d", tmp_path / str(cfl), cfl=cfl)
        fronts.append(front_errors(sim_T, sim_Z, ref, 2.5)[1] + 1.0)
    assert np.max(np.abs(fronts[1] / fronts[0] - 1.0)) < 0.015, fronts


def test_poiseuille(tmp_path):
    """Transient within 5 % (relative L2, t > 0.1 s) of the series, steady profile within 3 %."""
    sim = simulation("poiseuille_2d", tmp_path)
    st, case = sim.state, sim.case
    H, F, nu = sim.scene.info["height"], case.physics.body_force[0], case.physics.nu
    worst = 0.0
    while st.t < case.time.t_end - 1e-12:
        sim.stepper.step(st)
        fl = fluid(st)
        ue = poiseuille_startup(st.x[fl, 1], st.t, H, F, nu)
        err = np.sqrt(np.mean((st.u[fl, 0] - ue) ** 2) / np.mean(ue**2))
        if st.t > 0.1:
            worst = max(worst, err)
    assert worst < 0.05
    steady = F / (2 * nu) * st.x[fl, 1] * (H - st.x[fl, 1])
    assert np.sqrt(np.mean((st.u[fl, 0] - steady) ** 2) / np.mean(steady**2)) < 0.03


def test_taylor_green(tmp_path):
    """Velocity amplitude (projection on the initial mode) within 5 % of exp(-2 nu k^2 t) on [0, 1]."""
    sim = simulation("taylor_green_2d", tmp_path)
    st, case = sim.state, sim.case
    n, k = st.n_owned, 2 * np.pi / sim.scene.info["length"]
    worst = 0.0
    while st.t < case.time.t_end - 1e-12:
        sim.stepper.step(st)
        x, u = st.x[:n], st.u[:n]
        ex = -np.cos(k * x[:, 0]) * np.sin(k * x[:, 1])
        ey = np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])
        amp = np.sum(u[:, 0] * ex + u[:, 1] * ey) / np.sum(ex * ex + ey * ey)
        worst = max(worst, abs(amp / np.exp(-2 * case.physics.nu * k * k * st.t) - 1))
    assert worst < 0.05, worst


def test_open_channel_start_up(tmp_path):
    """Laminar open-channel flow (bed, free surface, periodic in x, body force): half of a plane
    Poiseuille flow of height 2H, so the Morris et al. series with 2H gives u(z, t). Within 5 % (relative
    L2) at every step for t > 0.1 s up to t = 8 s; measured 2.2 % at most. The lattice must not turn
    over: |w| below 10 % of the steady surface velocity F H^2 / (2 nu) (without shifting it reaches 70 %
    of u after 4 s)."""
    sim = simulation("open_channel_2d", tmp_path)
    st, case = sim.state, sim.case
    H, F, nu = sim.scene.info["water_depth"], case.physics.body_force[0], case.physics.nu
    worst, w_max = 0.0, 0.0
    while st.t < case.time.t_end - 1e-12:
        sim.stepper.step(st)
        fl = fluid(st)
        ue = poiseuille_startup(st.x[fl, 1], st.t, 2 * H, F, nu)
        if st.t > 0.1:
            worst = max(worst, float(np.sqrt(np.mean((st.u[fl, 0] - ue) ** 2) / np.mean(ue**2))))
            w_max = max(w_max, float(np.abs(st.u[fl, 1]).max()) / (F * H * H / (2 * nu)))
    assert worst < 0.05, worst
    assert w_max < 0.1, w_max
