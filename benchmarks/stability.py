"""Stability stress tests: how the schemes hold still water, survive a violent flow, and break when dt
is pushed (issue "Fast and accurate, shown").

1. Resting tank (``tank``), each PPE source: spurious kinetic energy, pressure error and particle drift
   over time (the long 20 000-step run takes --t-end 40). Writes DIR/stability.json and .png.
   dt pushed at rest (``dt``): the same tank, default source, with dt set by the body-force limit at
   gravity numbers dt sqrt(|g| / h) from 0.0625 (the default) to 0.25, for each PPE Laplacian (eq. (13)
   and the limited consistent one). Writes DIR/stability_dt.json and .png.
2. Dam break through the impact on the far wall and the overturning wave (``dam_break``, dx = 0.03 m
   to t = 1.5 s, in a tank 4.5 m tall so that the jet up the far wall stays inside), each PPE source:
   mechanical energy (kinetic + potential) relative to the start, which viscosity and the impact may only
   lower, and the pressure noise, the RMS over the fluid of a
   particle's pressure minus the mean of its neighbours', in rho g H.
3. dt pushed (``cfl``): the dam break with the default scheme at CFL numbers 0.25 (the case's), 0.5, 0.75
   and 1 (the most a case accepts; the viscous and force limits stay), to t = 0.6 s: how far each gets
   and the message it stops with.
2 and 3 write DIR/stability_violent.json and .png.
4. High-Reynolds channel past a cylinder (``cylinder``): a 3D flume, periodic across, 0.3 m of water and
   a pile of D = 0.25 m in a log-law current started impulsively, Re_D = U D / nu = 8e4 (U = 0.326 m/s,
   Roulund's) and 2.5e5 (U = 1 m/s, Froude number 0.58), with SPS, laminar (no sub-grid dissipation at
   all) and without shifting, to t = 4 s (5 D/U), dx = 0.04 m (D/dx = 6, 15 000 particles;
   --cylinder-dx for finer): the kinetic energy, the mean and the largest speed relative to U, the
   pressure noise, and the water particle count (inflow - outflow). Writes DIR/stability_cylinder.json
   and .png.
A run that breaks must stop with a message saying where and when (pisph.diagnostics): it is recorded,
never hidden.

    .venv/bin/python benchmarks/stability.py [--tests tank,dt,dam_break,cfl,cylinder]
                                             [--case cases/hydrostatic_2d.toml] [--t-end 4] [--dam-t-end 1.5]
                                             [--cylinder-t-end 4] [--cylinder-dx 0.04] [--quick] [--out DIR]
(DIR: benchmarks/results)
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pisph import kinds
from pisph.case import load_case
from pisph.diagnostics import SimulationError, kinetic_energy
from pisph.linalg import SolverError
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
# SOURCE[:ALPHA]: a PPE source with the case's density relaxation, or with the one given
SOURCES = ("hs_ecs", "hs_ecs:0", "hs", "divergence_free", "density_invariant")
G = 9.81


def _fluid(st) -> np.ndarray:
    return st.in_gid_order(st.kind[: st.n_owned] == kinds.FLUID)


def run(case_file: str, variant: str, t_end: float, extra: tuple[str, ...] = ()) -> dict:
    source, _, alpha = variant.partition(":")
    overrides = [f'scheme.ppe_source="{source}"'] + ([f"scheme.density_relaxation={alpha}"] if alpha else [])
    overrides += list(extra)
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(ROOT / case_file, overrides=[f"output.dir={tmp + '/run'!r}", f"time.t_end={t_end}",
                                                      *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    x0 = st.x[_fluid(st)].copy()
    H, rho0, dx = sim.scene.info["water_depth"], case.physics.rho0, case.discretisation.dx
    t, ke, perr, drift = [], [], [], []
    failure, t0 = None, time.perf_counter()
    while st.t < t_end - 1e-12:
        try:
            sim.stepper.step(st)
        except SimulationError as e:
            failure = str(e)
            break
        fl = _fluid(st)  # in gid order: the list rebuilds sort the particles in memory
        p_ref = rho0 * G * (H - st.x[fl, -1])
        t.append(st.t)
        ke.append(kinetic_energy(st, fl))
        perr.append(float(np.sqrt(np.mean((st.p[fl] - p_ref) ** 2)) / (rho0 * G * H)))
        drift.append(float(np.max(np.linalg.norm(st.x[fl] - x0, axis=1)) / dx))
    # kinetic energy per unit of the column's potential energy scale, so 2D and 3D compare
    scale = float(np.sum(st.mass[_fluid(st)]) * G * H)
    return {"case": case.name, "source": variant, "steps": len(t), "wall_s": time.perf_counter() - t0,
            "failure": failure, "t": t, "ke_rel": [k / scale for k in ke], "p_err": perr, "drift_dx": drift}


#: the resting tank's dt sweep: body-force numbers dt sqrt(|g| / h), each Laplacian (``dt_sweep``)
GRAVITY_NUMBERS = (0.0625, 0.09, 0.125, 0.18, 0.25)
LAPLACIANS = ("eq13", "consistent")


def dt_sweep(case_file: str, t_end: float, numbers=GRAVITY_NUMBERS) -> list[dict]:
    """The resting tank with the default source at each ``time.gravity_number`` (dt_max lifted, so that it
    sets dt) and each PPE Laplacian: how large a step still holds still water."""
    out = []
    for lap in LAPLACIANS:
        for gn in numbers:
            r = thin(run(case_file, "hs_ecs", t_end, (f"time.gravity_number={gn}", "time.dt_max=1.0",
                                                      f'scheme.laplacian="{lap}"')))
            out.append({**r, "laplacian": lap, "gravity_number": gn})
    return out


def thin(r: dict, n_max: int = 2000) -> dict:
    """Every k-th sample of the time series, at most ``n_max`` (20 000 steps of five sources are 7 MB),
    with each series' largest value over the whole run and over its second half kept exactly."""
    series = ("t", "ke_rel", "p_err", "drift_dx")
    out = {k: v for k, v in r.items() if k not in series}
    t = np.asarray(r["t"])
    half = t > t[-1] / 2 if t.size else t
    for k in series[1:]:
        v = np.asarray(r[k])
        out[f"max_{k}"] = float(v.max()) if v.size else None
        out[f"max_{k}_second_half"] = float(v[half].max()) if half.any() else None
    step = max(1, -(-t.size // n_max))
    out.update({k: list(r[k][::step]) for k in series})
    return out


def pressure_noise(sim, rows: np.ndarray, scale: float) -> float:
    """RMS over ``rows`` of P_i minus the plain mean of P over i's neighbour list, / ``scale``: zero for a
    pressure linear in x over a full support, large for a particle-scale checkerboard."""
    st, nl = sim.state, sim.stepper.nl
    counts = np.diff(nl.offsets)
    owner = np.repeat(np.arange(nl.query.size), counts)
    mean = np.bincount(owner, weights=st.p[nl.indices], minlength=nl.query.size) / np.maximum(counts, 1)
    pos = np.full(st.n, -1)
    pos[nl.query] = np.arange(nl.query.size)
    rows = rows[pos[rows] >= 0]
    return float(np.sqrt(np.mean((st.p[rows] - mean[pos[rows]]) ** 2)) / scale) if rows.size else 0.0


def advance(sim, t_end: float, sample) -> str | None:
    """Step to t_end, calling ``sample()`` after each step; a stop is returned as pisph run reports it."""
    st, steps = sim.state, 0
    while st.t < t_end - 1e-12:
        try:
            sim.stepper.step(st)
        except (SimulationError, SolverError) as e:
            return f"{e} (step {steps + 1}, t = {st.t:.6g} s)"
        steps += 1
        sample()
    return None


def violent(variant: str, dx: float, t_end: float, cfl: float | None = None) -> dict:
    """The dam break of cases/dam_break_2d.toml with one PPE source (and CFL number) until t_end or a stop."""
    source, _, alpha = variant.partition(":")
    # the tank 4.5 m tall, not the case's 3 m: the jet thrown up the far wall rises above 3 m at t ~ 0.9 s
    # and would stop every run there as a particle leaving the domain
    overrides = [f'scheme.ppe_source="{source}"', f"discretisation.dx={dx}", f"time.t_end={t_end}",
                 "geometry.tank_height=4.5"]
    overrides += [f"scheme.density_relaxation={alpha}"] if alpha else []
    overrides += [f"time.cfl={cfl}"] if cfl is not None else []
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(ROOT / "cases" / "dam_break_2d.toml",
                         overrides=[f"output.dir={tmp + '/run'!r}", *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    rho0, H = case.physics.rho0, sim.scene.info["column_height"]

    def energy() -> float:
        fl = _fluid(st)
        return kinetic_energy(st, fl) + float(np.sum(st.mass[fl] * G * st.x[fl, -1]))

    e0 = energy()
    t, e_rel, noise, dts = [], [], [], []

    def sample():
        t.append(st.t)
        dts.append(st.dt)
        e_rel.append(energy() / e0)
        noise.append(pressure_noise(sim, _fluid(st), rho0 * G * H))

    t0 = time.perf_counter()
    failure = advance(sim, t_end, sample)
    return {"case": case.name, "source": variant, "cfl": case.time.cfl, "dx": dx, "steps": len(t),
            "wall_s": time.perf_counter() - t0, "failure": failure, "t_reached": st.t, "t": t,
            "energy_rel": e_rel, "p_noise": noise, "dt": dts}


#: the cylinder stress test's variants: case overrides on top of CYLINDER_FLUME
CYLINDER_VARIANTS = {
    "sps": [],
    "laminar": ['physics.turbulence="laminar"'],
    "sps, no shifting": ['scheme.shifting="none"'],
    "sps, U = 1 m/s": ["geometry.mean_velocity=1.0"],
}
CYLINDER_FLUME = ["geometry.length=1.6", "geometry.width=1.0", "geometry.side_walls=false",
                  "geometry.water_depth=0.3", "geometry.cylinder_diameter=0.25", "geometry.cylinder_x=0.6",
                  "geometry.mean_velocity=0.326", "physics.nu=1e-6"]
# started impulsively (the case's default, the inflow profile everywhere at t = 0): the inflow ramped up
# from rest over 1 s raises a surge at the inlet that throws particles over the 0.39 m walls within
# 0.6-1.7 s in every variant, a gap of the inlet, not of the flow past the pile


def cylinder(variant: str, dx: float, t_end: float) -> dict:
    """A pile in a current at high Reynolds number (flume_3d.toml with a cylinder), one variant."""
    overrides = [*CYLINDER_FLUME, *CYLINDER_VARIANTS[variant], f"discretisation.dx={dx}",
                 f"time.t_end={t_end}"]
    with tempfile.TemporaryDirectory() as tmp:
        overrides.append(f"output.dir={tmp + '/run'!r}")
        case = load_case(ROOT / "cases" / "flume_3d.toml", overrides=overrides)
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st, info = sim.state, sim.scene.info
    U, H, D = info["mean_velocity"], info["water_depth"], info["cylinder_diameter"]
    rho0 = case.physics.rho0
    t, ke, umean, umax, noise, count = [], [], [], [], [], []

    def sample():
        fl = np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)
        speed2 = np.sum(st.u[fl] ** 2, axis=1)
        t.append(st.t)
        ke.append(float(np.mean(speed2)) / U**2)
        umean.append(float(np.mean(st.u[fl, 0])) / U)
        umax.append(float(np.sqrt(speed2.max(initial=0.0))) / U)
        noise.append(pressure_noise(sim, fl, rho0 * G * H))
        count.append(int(fl.size))

    sample()
    t0 = time.perf_counter()
    failure = advance(sim, t_end, sample)
    return {"variant": variant, "dx": dx, "Re_D": U * D / case.physics.nu, "froude": U / np.sqrt(G * H),
            "turbulence": case.physics.turbulence, "particles": int(st.n_owned), "steps": len(t) - 1,
            "wall_s": time.perf_counter() - t0, "failure": failure, "t_reached": st.t,
            "kept_out": int(sim.stepper.kept_out), "t": t, "ke_rel": ke, "u_mean_rel": umean,
            "umax_rel": umax, "p_noise": noise,
            "fluid_count": count}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tests", default="tank,dt,dam_break,cfl,cylinder")
    ap.add_argument("--case", default="cases/hydrostatic_2d.toml")
    ap.add_argument("--t-end", type=float, default=4.0)
    ap.add_argument("--dam-t-end", type=float, default=1.5)
    ap.add_argument("--cylinder-t-end", type=float, default=4.0)
    ap.add_argument("--cylinder-dx", type=float, default=0.04)
    ap.add_argument("--sources", default=",".join(SOURCES))
    ap.add_argument("--quick", action="store_true", help="short runs of two sources, for a smoke test")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    tests = a.tests.split(",")
    t_end, sources = (0.1, "hs_ecs,hs") if a.quick else (a.t_end, a.sources)
    a.out.mkdir(parents=True, exist_ok=True)
    if "tank" in tests:
        results = [run(a.case, s, t_end) for s in sources.split(",")]
        (a.out / "stability.json").write_text(json.dumps([thin(r) for r in results]))
        for r in results:
            end = "ok" if r["failure"] is None else f"STOPPED: {r['failure'][:90]}"
            if r["t"]:
                print(f"{r['source']:18s} t = {r['t'][-1]:.2f} s  KE/(M g H) {r['ke_rel'][-1]:.2e}  p error "
                      f"{100 * np.mean(r['p_err'][-50:]):.2f} %  drift {r['drift_dx'][-1]:.2f} dx  {end}")
        _plot(results, a.out / "stability.png")
    if "dt" in tests:
        numbers = (0.0625, 0.18) if a.quick else GRAVITY_NUMBERS
        sweep = dt_sweep(a.case, t_end, numbers)
        (a.out / "stability_dt.json").write_text(json.dumps(
            {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "case": a.case, "runs": sweep}))
        for r in sweep:
            end = "ok" if r["failure"] is None else f"STOPPED: {r['failure'][:70]}"
            print(f"tank {r['laplacian']:10s} gravity number {r['gravity_number']:.4g}: "
                  f"t = {r['t'][-1]:.2f} s in {r['steps']} steps, max KE/(M g H) over the 2nd half "
                  f"{r['max_ke_rel_second_half']:.1e}, max p error {100 * r['max_p_err']:.2f} %, "
                  f"drift {r['drift_dx'][-1]:.2f} dx  {end}")
        _plot_dt(sweep, a.out / "stability_dt.png")
    dx, dam_t, cfl_t, cfls = (0.06, 0.3, 0.2, (0.25, 1.0)) if a.quick else (0.03, a.dam_t_end, 0.6,
                                                                          (0.25, 0.5, 0.75, 1.0))
    report = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "dam_break": [], "cfl": []}
    if "dam_break" in tests:
        report["dam_break"] = [violent(s, dx, dam_t) for s in sources.split(",")]
    if "cfl" in tests:
        report["cfl"] = [violent("hs_ecs", dx, cfl_t, c) for c in cfls]
    if report["dam_break"] or report["cfl"]:
        (a.out / "stability_violent.json").write_text(json.dumps(report))
        for r in report["dam_break"] + report["cfl"]:
            end = "ok" if r["failure"] is None else f"STOPPED: {r['failure'][:110]}"
            print(f"dam break {r['source']:18s} cfl {r['cfl']:4.2f}: t = {r['t_reached']:.3f} s in "
                  f"{r['steps']} steps, E/E0 {r['energy_rel'][-1] if r['t'] else 1:.3f}, max p noise "
                  f"{max(r['p_noise'], default=0):.3f} rho g H  {end}")
        _plot_violent(report, a.out / "stability_violent.png")
    if "cylinder" in tests:
        variants, cdx, ct = ((["sps", "laminar"], 0.06, 0.3) if a.quick
                             else (list(CYLINDER_VARIANTS), a.cylinder_dx, a.cylinder_t_end))
        runs = [cylinder(v, cdx, ct) for v in variants]
        (a.out / "stability_cylinder.json").write_text(json.dumps(
            {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "runs": runs}))
        for r in runs:
            end = "ok" if r["failure"] is None else f"STOPPED: {r['failure'][:110]}"
            print(f"cylinder {r['variant']:18s} Re_D {r['Re_D']:.2g}: t = {r['t_reached']:.2f} s in "
                  f"{r['steps']} steps, {r['particles']} particles, {r['wall_s']:.0f} s; max |u|/U "
                  f"{max(r['umax_rel']):.2f}, KE/U^2 {r['ke_rel'][-1]:.3f}, max p noise "
                  f"{max(r['p_noise']):.3f} rho g H, water particles {r['fluid_count'][0]} -> "
                  f"{r['fluid_count'][-1]}, kept out {r['kept_out']}  {end}")
        _plot_cylinder(runs, a.out / "stability_cylinder.png")


def _axes(n: int):
    """A row of n panels for the stability plots (matplotlib only when plotting)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(1, n, figsize=(3 * n + 4, 3.6))


def _save(fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _plot_cylinder(runs, path):
    fig, ax = _axes(4)
    for r in runs:
        label = f"{r['variant']} (Re_D {r['Re_D']:.1e})" + (" (stopped)" if r["failure"] else "")
        ax[0].plot(r["t"], r["umax_rel"], label=label)
        ax[1].plot(r["t"], r["ke_rel"], label=label)
        ax[2].semilogy(r["t"], np.maximum(r["p_noise"], 1e-6), label=label)
        ax[3].plot(r["t"], np.asarray(r["fluid_count"]) / r["fluid_count"][0], label=label)
    for x, name in zip(ax, ("max |u| / U", "mean |u|^2 / U^2", "pressure noise / (rho g H)",
                            "water particles / initial"), strict=True):
        x.set_ylabel(name)
        x.set_xlabel("t, s")
    ax[0].legend(fontsize=7)
    fig.suptitle(f"benchmarks/stability.py: flume past a cylinder, dx = {runs[0]['dx']} m", fontsize=8)
    _save(fig, path)


def _plot_violent(report, path):
    fig, ax = _axes(3)
    for r in report["dam_break"]:
        ax[0].plot(r["t"], r["energy_rel"], label=r["source"])
        ax[1].semilogy(r["t"], np.maximum(r["p_noise"], 1e-6), label=r["source"])
    for r in report["cfl"]:
        ax[2].semilogy(r["t"], r["dt"], label=f"cfl {r['cfl']:g}" + (" (stopped)" if r["failure"] else ""))
    ax[0].set_ylabel("mechanical energy / initial")
    ax[1].set_ylabel("pressure noise / (rho g H)")
    ax[2].set_ylabel("dt, s")
    ax[0].set_title("dam break, each PPE source", fontsize=9)
    ax[2].set_title("dam break, HS-ECS, CFL pushed", fontsize=9)
    for x in ax:
        x.set_xlabel("t, s")
        x.legend(fontsize=7)
    fig.suptitle(f"benchmarks/stability.py, {report['date']}", fontsize=8)
    _save(fig, path)


def _plot_dt(sweep, path):
    fig, ax = _axes(3)
    for lap in LAPLACIANS:
        rs = [r for r in sweep if r["laplacian"] == lap]
        gn = [r["gravity_number"] for r in rs]
        ok = ["o" if r["failure"] is None else "x" for r in rs]
        for x, key in zip(ax, ("max_ke_rel_second_half", "max_p_err", "max_drift_dx"), strict=True):
            line = x.semilogy(gn, [max(r[key] or 0.0, 1e-12) for r in rs], label=lap)[0]
            for g, m, r in zip(gn, ok, rs, strict=True):
                x.plot(g, max(r[key] or 0.0, 1e-12), m, color=line.get_color())
    for x, name in zip(ax, ("max KE / (M g H), 2nd half", "max pressure error / (rho g H)",
                            "max particle drift, dx"), strict=True):
        x.set_xlabel("gravity number dt sqrt(|g| / h)")
        x.set_ylabel(name)
        x.legend(fontsize=7)
    fig.suptitle(f"benchmarks/stability.py: {sweep[0]['case']} at rest, dt pushed (x: stopped)", fontsize=8)
    _save(fig, path)


def _plot(results, path):
    fig, ax = _axes(3)
    for r in results:
        ax[0].semilogy(r["t"], np.maximum(r["ke_rel"], 1e-16), label=r["source"])
        ax[1].plot(r["t"], 100 * np.asarray(r["p_err"]), label=r["source"])
        ax[2].plot(r["t"], r["drift_dx"], label=r["source"])
    ax[0].set_ylabel("kinetic energy / (M g H)")
    ax[1].set_ylabel("pressure error, % of rho g H")
    ax[2].set_ylabel("max particle drift, dx")
    for x in ax:
        x.set_xlabel("t, s")
    ax[1].set_ylim(0, 10)  # a blown-up run leaves the axes rather than flattening the others
    ax[2].set_ylim(0, 10)
    ax[2].axhline(0.5, color="k", lw=0.5)
    ax[0].legend(fontsize=7)
    fig.suptitle(results[0]["case"])
    _save(fig, path)


if __name__ == "__main__":
    main()
