"""Throughput of the serial ISPH step: particle-steps per second and each phase's share of the step.

Cases: the 2D dam break of cases/dam_break_2d.toml at dx = 0.03 m run to t = 0.6 s (the PySPH
dam_break_2d comparison point of ../shared/PEERS.md), a 3D hydrostatic tank of about 58 000
particles for a fixed number of steps, and (not with --quick) the coarse cylinder flume of
cases/roulund2005_coarse.toml (48 000 particles: SPS, shifting, inlet and outlet) for a few steps.
Writes benchmarks/results/throughput.json and throughput.png.

Memory: each case also runs a few steps at two sizes in a fresh process, and the peak resident memory
(VmHWM) of each gives the bytes per particle, total and marginal: (peak_large - peak_small) /
(N_large - N_small), which leaves out the interpreter, numba's code and the PETSc libraries and is what a
larger run costs per particle (the neighbour list and the PPE matrix included; target 2 kB in 3D).

    .venv/bin/python benchmarks/throughput.py [--steps-3d 20] [--steps-flume 20] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pisph.case import load_case
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
PHASES = ("neighbours", "forces", "ppe_assembly", "petsc_setup", "petsc_solve", "correction")


def measure(case_file: str, overrides: list[str], max_steps: int | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = [f"output.dir={tmp + '/run'!r}", "output.log_every=100000"]
        case = load_case(ROOT / case_file, overrides=[*out, *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
        st = sim.state
        sim.stepper.step(st)  # numba compilation and PETSc start-up stay out of the figures
        sim.stepper.timings.clear()
        t_start, steps, its, ps = st.t, 0, 0, 0
        t0 = time.perf_counter()
        while st.t < case.time.t_end - 1e-12 and (max_steps is None or steps < max_steps):
            info = sim.stepper.step(st)
            steps += 1
            its += info.iterations
            ps += st.n_owned
        wall = time.perf_counter() - t0
    timings = dict(sim.stepper.timings)
    total = sum(timings.get(k, 0.0) for k in PHASES)
    return {
        "case": case.name, "dim": case.dim, "dx": case.discretisation.dx, "particles": int(st.n_owned),
        "fluid": int(len(sim.stepper.moving)), "steps": steps, "t_start": t_start, "t_end": st.t,
        "wall_s": wall, "particle_steps_per_s": ps / wall, "mean_ppe_iterations": its / max(steps, 1),
        "phase_s": {k: timings.get(k, 0.0) for k in PHASES},
        "phase_share": {k: timings.get(k, 0.0) / total for k in PHASES},
        "ppe_share": (timings.get("petsc_setup", 0) + timings.get("petsc_solve", 0)
                      + timings.get("ppe_assembly", 0)) / total,
    }


#: runs in a fresh interpreter, so that ru_maxrss is this case's own peak
MEMORY_CHILD = r"""
import json, resource, sys, tempfile
from pisph.case import load_case
from pisph.runner import Simulation
case_file, steps, overrides = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
with tempfile.TemporaryDirectory() as tmp:
    case = load_case(case_file, overrides=[f"output.dir={tmp + '/run'!r}", *overrides])
    sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    for _ in range(steps):
        sim.stepper.step(sim.state)
# VmHWM, not ru_maxrss: Linux carries the parent's resident size at fork into the child's ru_maxrss
hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM:")]
peak = 1024 * int(hwm[0].split()[1]) if hwm else 1024 * resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"particles": int(sim.state.n_owned), "peak_rss_bytes": peak}))
"""


def memory(case_file: str, small: list[str], large: list[str], steps: int, pc_type: str = "auto") -> dict:
    """Peak resident memory per particle at two sizes of one case: total and marginal (see the module)."""
    runs = []
    pc = [] if pc_type == "auto" else [f'solver.pc_type="{pc_type}"']
    for overrides in (small + pc, large + pc):
        cmd = [sys.executable, "-c", MEMORY_CHILD, str(ROOT / case_file), str(steps), *overrides]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    (n0, m0), (n1, m1) = ((r["particles"], r["peak_rss_bytes"]) for r in runs)
    return {"case": case_file, "pc_type": pc_type, "steps": steps, "runs": runs,
            "bytes_per_particle_total": m1 / n1,
            "bytes_per_particle_marginal": (m1 - m0) / max(n1 - n0, 1)}


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2))
    colours = dict(zip(PHASES, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for k, r in enumerate(results):
        left = 0.0
        for ph in PHASES:
            w = r["phase_share"][ph]
            ax.barh(k, w, left=left, color=colours[ph], label=ph if k == 0 else None)
            left += w
        ax.text(1.01, k, f"{r['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s", va="center")
    ax.set_yticks(range(len(results)), [f"{r['case']} ({r['particles']} particles)" for r in results])
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of the step")
    ax.legend(ncol=3, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps-3d", type=int, default=20)
    ap.add_argument("--steps-flume", type=int, default=20, help="0 leaves the flume out")
    ap.add_argument("--quick", action="store_true", help="coarse, for a smoke test of the script")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="case override for both runs, e.g. --set solver.pc_reuse=1")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    dam = (["discretisation.dx=0.05"] if a.quick else []) + a.set
    small = ["geometry.length=0.4", "geometry.width=0.4", "geometry.water_depth=0.3"]
    large = ["geometry.length=0.8", "geometry.width=0.8", "geometry.water_depth=0.5", "geometry.height=0.56"]
    tank = (small if a.quick else large) + a.set
    results = [measure("cases/dam_break_2d.toml", dam + ["time.t_end=0.6"], None),
               measure("cases/hydrostatic_3d.toml", tank, a.steps_3d)]
    if a.steps_flume > 0 and not a.quick:
        results.append(measure("cases/roulund2005_coarse.toml", a.set, a.steps_flume))
    if a.quick:
        mem = [memory("cases/hydrostatic_3d.toml", small[:2] + ["geometry.water_depth=0.2"], small, 2)]
    else:
        tank_small = large[:2] + ["geometry.water_depth=0.25"]
        tank_large = ["geometry.length=1.2", "geometry.width=1.2", *large[2:]]
        # BoomerAMG, which the 3D default takes from 250 000 unknowns: hypre keeps its own copy of the
        # matrix and its hierarchy, and the KSP the last matrix, for a preconditioner kept over steps
        mem = [memory("cases/dam_break_2d.toml", ["discretisation.dx=0.01"], ["discretisation.dx=0.005"], 5),
               memory("cases/hydrostatic_3d.toml", tank_small, tank_large, 5),
               memory("cases/hydrostatic_3d.toml", tank_small, tank_large, 5, pc_type="hypre")]
    meta = {"machine": platform.node(), "python": platform.python_version(), "numba_threads": _threads(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "throughput.json").write_text(json.dumps({"meta": meta, "results": results, "memory": mem},
                                                      indent=2))
    plot(results, a.out / "throughput.png")
    for r in results:
        sh = " ".join(f"{k} {100 * v:.0f}%" for k, v in r["phase_share"].items())
        print(f"{r['case']}: {r['particles']} particles, {r['steps']} steps, {r['wall_s']:.2f} s, "
              f"{r['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s, "
              f"PPE its {r['mean_ppe_iterations']:.1f}; {sh}")
    for m in mem:
        sizes = " -> ".join(f"{r['particles']} particles {r['peak_rss_bytes'] / 2**20:.0f} MiB"
                            for r in m["runs"])
        print(f"memory {m['case']} (pc {m['pc_type']}): {sizes}: {m['bytes_per_particle_marginal']:.0f} "
              "B/particle marginal, "
              f"{m['bytes_per_particle_total']:.0f} B/particle in all")


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


if __name__ == "__main__":
    main()
