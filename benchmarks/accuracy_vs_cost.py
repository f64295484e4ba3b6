"""Accuracy against cost: error against the analytic solution or data, and wall time, over a resolution
sweep, for each PPE source and with the shifting and the kernel correction switched from the case's
default.

Cases and errors (the verification tests' definitions, tests/physics/test_verification.py):
  taylor_green_2d  max over t of |A(t) / exp(-2 nu k^2 t) - 1|, A the projection on the initial mode
  poiseuille_2d    max over t > 0.1 s of the relative L2 error against Morris et al. (1997)'s series
  hydrostatic_2d   relative L2 pressure error against rho g (H - z), max over the last 10 % of the run
  dam_break_2d     max |Z / Z_exp - 1| of the surge front against Koshizuka & Oka (1996), T <= 2.5

Writes DIR/accuracy_vs_cost.json and one DIR/accuracy_<case>.png each (error against wall time, log-log,
one line per scheme, the observed order in the legend); prints whether the default scheme is on the
Pareto front of each case (no other scheme both faster and more accurate at some resolution's cost).

    .venv/bin/python benchmarks/accuracy_vs_cost.py [--cases a,b] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pisph import kinds
from pisph.analytic import poiseuille_startup
from pisph.case import load_case
from pisph.diagnostics import SimulationError
from pisph.linalg import SolverError
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
G = 9.81
DATA = ROOT / "tests" / "data"
#: case -> spacings of the sweep (full, quick) and the quick run's end time
SWEEPS = {
    "taylor_green_2d": ((0.05, 0.0333333333, 0.025), (0.1, 0.0666666667), 0.1),
    "poiseuille_2d": ((1e-4, 6.666666667e-5, 5e-5), (1.25e-4, 1e-4), 0.05),
    "hydrostatic_2d": ((0.05, 0.0333333333, 0.025), (0.1, 0.0666666667), 0.1),
    "dam_break_2d": ((0.05, 0.04, 0.03), (0.1, 0.08), 0.3),
}
SOURCES = ("hs_ecs", "hs", "divergence_free", "density_invariant")
DEFAULT = "hs_ecs (default)"


def schemes(case_file: Path) -> dict[str, list[str]]:
    """The four sources at the case's settings, and the default with its shifting and its kernel
    correction each switched to the other setting."""
    base = load_case(case_file)
    out = {(f"{s} (default)" if s == "hs_ecs" else s): [f'scheme.ppe_source="{s}"'] for s in SOURCES}
    shifted = base.scheme.shifting != "none"
    out["hs_ecs, shifting " + ("off" if shifted else "on")] = [
        'scheme.ppe_source="hs_ecs"', f'scheme.shifting="{"none" if shifted else "fickian"}"']
    corrected = base.scheme.kernel_correction
    out["hs_ecs, kernel correction " + ("off" if corrected else "on")] = [
        'scheme.ppe_source="hs_ecs"', f"scheme.kernel_correction={str(not corrected).lower()}"]
    return out


def _fluid(st) -> np.ndarray:
    return np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)


def _reference(name: str) -> np.ndarray:
    lines = [ln for ln in (DATA / name).read_text().splitlines() if ln and not ln.startswith("#")]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def observer(name: str, sim):
    """(observe after each step, final error) for the case ``name``."""
    st, case = sim.state, sim.case
    fl = _fluid(st)
    worst = [0.0]
    if name == "taylor_green_2d":
        k = 2 * np.pi / sim.scene.info["length"]

        def observe():
            x, u = st.x[: st.n_owned], st.u[: st.n_owned]
            ex, ey = -np.cos(k * x[:, 0]) * np.sin(k * x[:, 1]), np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])
            amp = np.sum(u[:, 0] * ex + u[:, 1] * ey) / np.sum(ex * ex + ey * ey)
            worst[0] = max(worst[0], abs(amp / np.exp(-2 * case.physics.nu * k * k * st.t) - 1))
        return observe, lambda: worst[0]
    if name == "poiseuille_2d":
        H, F, nu = sim.scene.info["height"], case.physics.body_force[0], case.physics.nu

        def observe():
            if st.t > min(0.1, 0.5 * case.time.t_end):
                fl = _fluid(st)  # each step: the list rebuilds sort the particles in memory
                ue = poiseuille_startup(st.x[fl, 1], st.t, H, F, nu)
                worst[0] = max(worst[0], float(np.sqrt(np.mean((st.u[fl, 0] - ue) ** 2) / np.mean(ue**2))))
        return observe, lambda: worst[0]
    if name == "hydrostatic_2d":
        H, rho0 = sim.scene.info["water_depth"], case.physics.rho0

        def observe():
            if st.t > 0.9 * case.time.t_end:
                fl = _fluid(st)
                p_ref = rho0 * G * (H - st.x[fl, -1])
                worst[0] = max(worst[0], float(np.sqrt(np.mean((st.p[fl] - p_ref) ** 2)) / (rho0 * G * H)))
        return observe, lambda: worst[0]
    L = sim.scene.info["column_width"]
    T, Z = [0.0], [st.x[fl, 0].max() / L]

    def observe():
        T.append(st.t * np.sqrt(2 * G / L))
        Z.append(st.x[_fluid(st), 0].max() / L)

    def error():
        ref = _reference("koshizuka_oka_1996_exp.csv")
        ref = ref[(ref[:, 0] > 0) & (ref[:, 0] <= min(2.5, T[-1]))]
        return float(np.max(np.abs(np.interp(ref[:, 0], T, Z) / ref[:, 1] - 1.0)))
    return observe, error


def run(name: str, dx: float, overrides: list[str], t_end: float | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        extra = [f"output.dir={tmp + '/run'!r}", "output.log_every=1000000", f"discretisation.dx={dx}"]
        extra += [f"time.t_end={t_end}"] if t_end else []
        if name == "poiseuille_2d":  # the periodic length must hold the halo twice at every spacing
            extra.append(f"geometry.length={max(5e-4, 10 * dx)}")
        case = load_case(ROOT / "cases" / f"{name}.toml", overrides=[*extra, *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    observe, error = observer(name, sim)
    steps, its, ps, wall, failure = 0, 0, 0, 0.0, None
    while st.t < case.time.t_end - 1e-12:
        t0 = time.perf_counter()
        try:
            info = sim.stepper.step(st)
        except (SimulationError, SolverError) as e:
            failure = str(e)[:200]
            break
        if steps:  # the first step (numba's cache load, PETSc's start) stays out of the figures
            wall += time.perf_counter() - t0
            ps += st.n_owned
        steps += 1
        its += info.iterations
        observe()
    return {"dx": dx, "particles": int(st.n_owned), "steps": steps, "wall_s": wall,
            "particle_steps_per_s": ps / max(wall, 1e-300), "mean_ppe_iterations": its / max(steps, 1),
            "error": math.nan if failure else error(), "failure": failure}


def order(rows: list[dict]) -> float:
    """Observed convergence order: the slope of log(error) against log(dx) (least squares)."""
    ok = [r for r in rows if r["failure"] is None and r["error"] > 0]
    if len(ok) < 2:
        return math.nan
    return float(np.polyfit(np.log([r["dx"] for r in ok]), np.log([r["error"] for r in ok]), 1)[0])


#: a run dominates another only if it is this much faster and this much more accurate: timings here drift
#: (up to 2.5x within an hour) and schemes that differ in a digit of the error are the same scheme
MARGIN = 0.8


def pareto(results: dict[str, list[dict]]) -> dict:
    """Whether each run of the default scheme is dominated: another scheme's run (at any spacing) both
    faster and more accurate, each by more than the ``MARGIN``. ``on_front``: none of the default's runs
    is dominated, so it lies on the front or near it."""
    points = [(s, r["wall_s"], r["error"]) for s, rows in results.items() for r in rows
              if r["failure"] is None]
    dominated = {}
    for r in results[DEFAULT]:
        if r["failure"] is not None or not math.isfinite(r["error"]):
            dominated[str(r["dx"])] = ["(the default stopped: no error)"]
            continue
        by = sorted({s for s, w, e in points
                     if s != DEFAULT and w < MARGIN * r["wall_s"] and e < MARGIN * r["error"]})
        if by:
            dominated[str(r["dx"])] = by
    return {"on_front": not dominated, "dominated_by": dominated}


def plot(name: str, results: dict, orders: dict, path: Path, meta: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.6))
    for s, rows in results.items():
        ok = [r for r in rows if r["failure"] is None and r["error"] > 0]
        style = dict(lw=2.5, color="k") if s == DEFAULT else dict(lw=1.2)
        ax.loglog([r["wall_s"] for r in ok], [r["error"] for r in ok], "o-",
                  label=f"{s} (order {orders[s]:.2f})", **style)
        for r in rows:
            if r["failure"] is not None:
                ax.annotate("x (stopped)", (max(r["wall_s"], 1e-3), ax.get_ylim()[1]), fontsize=6)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("error")
    ax.set_title(f"{name}: error against cost ({meta['machine']}, {meta['date']})", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=",".join(SWEEPS))
    ap.add_argument("--quick", action="store_true", help="two coarse spacings, short runs: a smoke test")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = ap.parse_args()
    command = "benchmarks/accuracy_vs_cost.py" + (" --quick" if a.quick else "")
    if a.cases != ",".join(SWEEPS):
        command += f" --cases {a.cases}"
    meta = {"machine": platform.node(), "python": platform.python_version(), "quick": a.quick,
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "command": command}
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "accuracy_vs_cost.json"
    report = {"meta": meta, "cases": {}}
    if path.exists():  # a run of some cases keeps the others' results, each with its own meta
        old = json.loads(path.read_text())
        if old["meta"].get("quick") == a.quick:
            report["cases"] = {k: {"meta": old["meta"], **v} for k, v in old["cases"].items()}
    for name in a.cases.split(","):
        full, quick, quick_t = SWEEPS[name]
        spacings, t_end = (quick, quick_t) if a.quick else (full, None)
        results = {}
        for label, overrides in schemes(ROOT / "cases" / f"{name}.toml").items():
            results[label] = [run(name, dx, overrides, t_end) for dx in spacings]
            for r in results[label]:
                stop = f"  STOPPED: {r['failure']}" if r["failure"] else ""
                print(f"{name:16s} {label:34s} dx {r['dx']:.3g}: error {r['error']:.3e}, {r['wall_s']:7.2f} "
                      f"s, {r['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s, PPE its "
                      f"{r['mean_ppe_iterations']:.1f}{stop}", flush=True)
        orders = {s: order(rows) for s, rows in results.items()}
        front = pareto(results)
        print(f"{name}: default on the Pareto front: {front['on_front']} {front['dominated_by'] or ''}")
        report["cases"][name] = {"meta": meta, "runs": results, "order": orders, "pareto": front}
        plot(name, results, orders, a.out / f"accuracy_{name}.png", meta)
        path.with_suffix(".json.tmp").write_text(json.dumps(report, indent=2) + "\n")
        path.with_suffix(".json.tmp").replace(path)


if __name__ == "__main__":
    main()
