"""Strong scaling of the MPI step: a 3D tank of about 105 000 particles on 1, 2, ... ranks.

Each rank runs one numba thread (and one OpenMP thread), so N ranks use N cores and the parallel
efficiency T_1 / (N T_N) measures the decomposition, not threads against processes. Per rank count:
wall time per step (the slowest rank's), efficiency, and the shares of halo exchange + migration, PPE
assembly and PETSc (set-up + solve) in the step. Writes benchmarks/results/scaling.json and .png.

    .venv/bin/python benchmarks/scaling.py [--ranks 1,2] [--steps 10] [--repeat 2] [--quick] [--out DIR]

On a larger machine: --ranks 1,2,4,8,16. The run is the still tank (cases/hydrostatic_3d.toml, enlarged),
whose PPE converges in a few iterations, so the SPH loops dominate.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
TANK = ["geometry.length=1.2", "geometry.width=1.0", "geometry.water_depth=0.5", "geometry.height=0.56",
        "discretisation.dx=0.02"]
#: --quick: a tank of ~3 000 particles, for a smoke test whose timings mean nothing
SMALL_TANK = ["geometry.length=0.3", "geometry.width=0.3", "geometry.water_depth=0.2", "geometry.height=0.25",
              "discretisation.dx=0.03"]


def worker(steps: int, out: str, tank: list[str]) -> None:
    sys.path.insert(0, str(ROOT))
    from pisph.case import load_case
    from pisph.runner import Simulation

    with tempfile.TemporaryDirectory() as tmp:
        from decomposition.comm import world

        comm, mpi = world()
        tmp = mpi.bcast(tmp, root=0) if mpi is not None else tmp
        case = load_case(ROOT / "cases/hydrostatic_3d.toml",
                         overrides=[f"output.dir={tmp + '/run'!r}", "output.log_every=100000", *tank])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
        st, dom = sim.state, sim.domain
        sim.stepper.step(st)  # compilation and PETSc start-up stay out of the figures
        sim.stepper.timings.clear()
        for k in dom.__dict__.get("timings", {}):
            dom.timings[k] = 0.0
        dom.allreduce(0)
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.stepper.step(st)
        wall = time.perf_counter() - t0
        t = dict(sim.stepper.timings)
        halo = sum(getattr(dom, "timings", {}).values())
        mine = {"wall": wall, "halo": halo, "assembly": t.get("ppe_assembly", 0.0),
                "petsc": t.get("petsc_setup", 0.0) + t.get("petsc_solve", 0.0), "owned": st.n_owned,
                "ghosts": dom.n_ghost}
        rows = dom.allgather(mine)
        n_all = dom.allreduce(st.n_owned)
        if dom.rank == 0:
            slow = max(rows, key=lambda r: r["wall"])
            res = {"ranks": dom.size, "particles": int(n_all), "steps": steps,
                   "wall_per_step_s": slow["wall"] / steps,
                   "halo_share": max(r["halo"] for r in rows) / slow["wall"],
                   "assembly_share": max(r["assembly"] for r in rows) / slow["wall"],
                   "petsc_share": max(r["petsc"] for r in rows) / slow["wall"],
                   "owned": [r["owned"] for r in rows], "ghosts": [r["ghosts"] for r in rows]}
            Path(out).write_text(json.dumps(res))


def launch(n: int, steps: int, quick: bool) -> dict:
    # a caller that is itself an MPI process (a singleton: pytest after petsc4py's import) passes its
    # OMPI_/PMIX_ variables on, and the nested mpirun then fails without a word: start from a clean slate
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", OMPI_ALLOW_RUN_AS_ROOT="1",
               OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.json"
        cmd = ["mpirun", "--oversubscribe", "-n", str(n), sys.executable, __file__, "--worker",
               "--steps", str(steps), "--worker-out", str(out)] + (["--quick"] if quick else [])
        subprocess.run(cmd, check=True, env=env, cwd=ROOT)
        return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=2, help="interleaved repeats; the fastest of each counts "
                    "(these machines' speed drifts by up to 2.5x within an hour)")
    ap.add_argument("--quick", action="store_true", help="a small tank, 2 steps, once: a smoke test")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        worker(a.steps, a.worker_out, SMALL_TANK if a.quick else TANK)
        return
    if a.quick:
        a.steps, a.repeat = 2, 1
    best: dict[int, dict] = {}
    for _ in range(a.repeat):
        for n in (int(v) for v in a.ranks.split(",")):
            r = launch(n, a.steps, a.quick)
            if n not in best or r["wall_per_step_s"] < best[n]["wall_per_step_s"]:
                best[n] = r
    results = [best[n] for n in sorted(best)]
    t1 = results[0]["wall_per_step_s"] * results[0]["ranks"]
    for r in results:
        r["efficiency"] = t1 / (r["ranks"] * r["wall_per_step_s"])
        print(f"{r['ranks']:3d} ranks: {r['particles']} particles, {r['wall_per_step_s']:.3f} s/step, "
              f"efficiency {100 * r['efficiency']:.0f} %, halo {100 * r['halo_share']:.0f} %, "
              f"PPE assembly {100 * r['assembly_share']:.0f} %, PETSc {100 * r['petsc_share']:.0f} %; "
              f"owned {r['owned']}")
    a.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": os.uname().nodename, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "threads_per_rank": 1, "quick": a.quick}
    (a.out / "scaling.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    plot(results, a.out / "scaling.png")


def plot(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array([r["ranks"] for r in results])
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].plot(n, [r["wall_per_step_s"] for r in results], "o-", label="measured")
    ax[0].plot(n, results[0]["wall_per_step_s"] * n[0] / n, "k--", label="ideal")
    ax[0].set_xlabel("ranks")
    ax[0].set_ylabel("wall time per step, s")
    ax[0].legend()
    width = 0.25
    for k, (key, lab) in enumerate((("halo_share", "halo + migration"), ("assembly_share", "PPE assembly"),
                                    ("petsc_share", "PETSc"))):
        ax[1].bar(np.arange(n.size) + (k - 1) * width, [100 * r[key] for r in results], width, label=lab)
    ax[1].set_xticks(range(n.size), [f"{r['ranks']} ({100 * r['efficiency']:.0f} %)" for r in results])
    ax[1].set_xlabel("ranks (parallel efficiency)")
    ax[1].set_ylabel("share of the step, %")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"3D tank, {results[0]['particles']} particles, 1 thread per rank")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
