"""Resting-tank stability: spurious kinetic energy, pressure error and particle drift over time, for each
PPE source. The hydrostatic tank is the first stress test of issue "Fast and accurate, shown"; this is
its short version (the long 20 000-step run takes --t-end 40).

    .venv/bin/python benchmarks/stability.py [--case cases/hydrostatic_2d.toml] [--t-end 4] [--quick]
                                             [--out DIR]

Writes DIR/stability.json and stability.png (one line per source; DIR: benchmarks/results).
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
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
# SOURCE[:ALPHA]: a PPE source with the case's density relaxation, or with the one given
SOURCES = ("hs_ecs", "hs_ecs:0", "hs", "divergence_free", "density_invariant")
G = 9.81


def run(case_file: str, variant: str, t_end: float) -> dict:
    source, _, alpha = variant.partition(":")
    overrides = [f'scheme.ppe_source="{source}"'] + ([f"scheme.density_relaxation={alpha}"] if alpha else [])
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(ROOT / case_file, overrides=[f"output.dir={tmp + '/run'!r}", f"time.t_end={t_end}",
                                                      *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    fl = np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)
    x0 = st.x[fl].copy()
    H, rho0, dx = sim.scene.info["water_depth"], case.physics.rho0, case.discretisation.dx
    t, ke, perr, drift = [], [], [], []
    failure, t0 = None, time.perf_counter()
    while st.t < t_end - 1e-12:
        try:
            sim.stepper.step(st)
        except SimulationError as e:
            failure = str(e)
            break
        p_ref = rho0 * G * (H - st.x[fl, -1])
        t.append(st.t)
        ke.append(kinetic_energy(st, fl))
        perr.append(float(np.sqrt(np.mean((st.p[fl] - p_ref) ** 2)) / (rho0 * G * H)))
        drift.append(float(np.max(np.linalg.norm(st.x[fl] - x0, axis=1)) / dx))
    # kinetic energy per unit of the column's potential energy scale, so 2D and 3D compare
    scale = float(np.sum(st.mass[fl]) * G * H)
    return {"case": case.name, "source": variant, "steps": len(t), "wall_s": time.perf_counter() - t0,
            "failure": failure, "t": t, "ke_rel": [k / scale for k in ke], "p_err": perr, "drift_dx": drift}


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="cases/hydrostatic_2d.toml")
    ap.add_argument("--t-end", type=float, default=4.0)
    ap.add_argument("--sources", default=",".join(SOURCES))
    ap.add_argument("--quick", action="store_true", help="0.1 s of two sources, for a smoke test")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    t_end, sources = (0.1, "hs_ecs,hs") if a.quick else (a.t_end, a.sources)
    results = [run(a.case, s, t_end) for s in sources.split(",")]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "stability.json").write_text(json.dumps([thin(r) for r in results]))
    for r in results:
        end = "ok" if r["failure"] is None else f"STOPPED: {r['failure'][:90]}"
        if r["t"]:
            print(f"{r['source']:18s} t = {r['t'][-1]:.2f} s  KE/(M g H) {r['ke_rel'][-1]:.2e}  "
                  f"p error {100 * np.mean(r['p_err'][-50:]):.2f} %  drift {r['drift_dx'][-1]:.2f} dx  {end}")
    _plot(results, a.out / "stability.png")


def _plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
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
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
