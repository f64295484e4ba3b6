"""PETSc solver study of the pressure Poisson equation (issue 6): KSP x preconditioner x tolerance on PPE
systems taken from real runs, reuse of the preconditioner over consecutive steps, and the tolerance's
effect on the physics.

1. Capture. Each matrix set runs a shipped case through ``pisph.runner.Simulation`` to the violent or
   developed phase and records, for a few consecutive steps, what the stepper hands to
   ``PressureSolver.solve`` (the CSR matrix, the right-hand side, the previous pressure that warm-starts
   the solve) and whether the unknowns were renumbered since the last solve (``invalidate``, a
   neighbour-list rebuild, which forces a new preconditioner). The run itself is not changed: the
   solver's methods are wrapped on the instance, in this script only.
   Sets: the 2D dam break (cases/dam_break_2d.toml, dx = 0.03 m, and 0.016 m near linalg.AUTO_AMG_FROM)
   at t = 0.3 s, and the 3D cylinder
   channel (cases/roulund2005_coarse.toml) after 30 steps at dx = 0.05 m (29 000 unknowns) and at
   dx = 0.075 m (9 000).
2. Grid. On each set: KSP (bcgs, gmres, cg; bcgs and gmres preconditioned from the right, as the code
   runs them: linalg.RIGHT_PRECONDITIONED) x PC (BoomerAMG with PETSc's defaults, the code's tuned set
   BOOMERAMG_TUNED (+ strong threshold 0.5 in 3D), a lean set, GAMG, Jacobi, SSOR sweeps at omega 1
   (PETSc's default) and at the code's linalg.SSOR_OMEGA, the same SSOR by Eisenstat's trick, ILU(0)) x rtol,
   warm-started as in the run, each solve from a fresh KSP: set-up (PCSetUp) and solve time, iterations,
   converged reason, the true relative residual |b - A x| / |b| (the worst), on a few matrices of the
   sequence, the matrices in the outer loop so that a combination's samples lie minutes apart; the same
   again from a zero initial guess. CG is tried although the matrices are not symmetric
   (reported): it is capped at ten times the iterations BiCGStab needs with the same PC, plus 20, and a
   pair (KSP, PC) that fails at one tolerance is not tried at the tighter ones.
   Times are CPU seconds of this thread (PETSc and hypre run serially in it: checked, process and thread
   CPU time agree) and wall seconds, medians and the best sample; the ranking is by the best sample's
   CPU time, which another job on the machine inflates less than the wall time (both drifted by up to
   1.5x for the same work while this study was written: other jobs only ever add time).
3. Reuse. The sequence replayed through ``pisph.linalg.PressureSolver`` itself with pc_reuse = k
   (1, 3, 5, 10): "as run" calls ``invalidate`` where the run renumbered (what the code does); "across
   renumbering" does not, so a preconditioner outlives a renumbering that keeps the size (the solver still
   rebuilds on a size change, on doubled iterations and on a failure). Set-up here includes the matrix
   creation, as in the code's SolveInfo. Beside it, the bound of perfect reuse: set-up / k + solve from
   the grid's best samples, and the combination that wins under it for each k.
4. Tolerance and physics. The dam break at dx = 0.05 m to T = t sqrt(2g/L) = 2.5 (surge front against
   Koshizuka & Oka's experiment, and against the tightest tolerance's front) and the 2D resting tank to
   t = 1 s (pressure against rho g (H - z), max over the last 10 % of the run), with solver.rtol varied;
   error, the PETSc calls' CPU time, the run's wall time and the mean iterations per step, per rtol.

Writes DIR/ppe_solvers.json and DIR/ppe_solvers.png (DIR: benchmarks/results) and prints the summary:
the fastest combination at each size against the code's defaults (GMRES; ``auto``: linalg.auto_pc,
which this study set; solver.pc_reuse).

    .venv/bin/python benchmarks/ppe_solvers.py [--quick] [--sets dam_break_2d,channel_3d] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pisph import kinds
from pisph.case import load_case
from pisph.diagnostics import SimulationError
from pisph.linalg import (
    AUTO_AMG_FROM,
    AUTO_AMG_FROM_3D,
    BOOMERAMG_TUNED,
    PREFIX,
    RIGHT_PRECONDITIONED,
    SSOR_OMEGA,
    PETSc,
    PressureSolver,
    SolverError,
    auto_pc,
)
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
G = 9.81
BENCH = "bench_"  # options prefix of the grid's KSPs
MAX_IT = 1000  # the grid's iteration limit (the code's solver.max_it is 2000)
KSPS = ("bcgs", "gmres", "cg")  # CG last: its cap comes from BiCGStab's iterations
KS = (1, 3, 5, 10)

#: matrix sets: name -> (case file, overrides, capture from t, capture after steps, full, quick)
#: full and quick: (extra overrides, solves captured, solves in the grid)
SETS = {
    "dam_break_2d": ("cases/dam_break_2d.toml", ["time.t_end=0.6"], 0.3, 0,
                     ([], 10, 3), (["discretisation.dx=0.1"], 3, 1)),
    # 7 770 unknowns: where 2D ILU and BoomerAMG cross (linalg.AUTO_AMG_FROM)
    "dam_break_2d_mid": ("cases/dam_break_2d.toml", ["time.t_end=0.6", "discretisation.dx=0.016"], 0.3, 0,
                         ([], 5, 2), None),
    "channel_3d": ("cases/roulund2005_coarse.toml", [], 0.0, 30,
                   ([], 10, 3), (["discretisation.dx=0.1"], 3, 1)),
    "channel_3d_coarse": ("cases/roulund2005_coarse.toml", ["discretisation.dx=0.075"], 0.0, 30,
                          ([], 10, 3), None),
    # the paper's flume at dx = 0.03 m (279 000 unknowns, past AUTO_AMG_FROM_3D): where BoomerAMG runs.
    # Not among the default sets (about ten minutes): --sets flume_3d_fine
    "flume_3d_fine": ("cases/roulund2005_fixed_bed.toml", ["discretisation.dx=0.03"], 0.0, 2,
                      ([], 3, 1), None),
}
DEFAULT_SETS = ("dam_break_2d", "dam_break_2d_mid", "channel_3d", "channel_3d_coarse")
QUICK_T_CAPTURE, QUICK_STEPS = 0.05, 2


def pc_sets(dim: int) -> dict[str, dict[str, str]]:
    """PETSc options (no prefix) of each preconditioner of the grid."""
    strong = {"pc_hypre_boomeramg_strong_threshold": "0.5"} if dim == 3 else {}
    amg = {"pc_type": "hypre", "pc_hypre_type": "boomeramg"}
    return {
        "boomeramg defaults": dict(amg),
        "boomeramg tuned": {**amg, **BOOMERAMG_TUNED, **strong},  # what the code sets (linalg.py)
        # the tuned set with PETSc's default smoother, hybrid symmetric SOR/Jacobi (the code's until
        # 2026-12-21, when l1-Gauss-Seidel halved the solve)
        "boomeramg hybrid ssor": {**amg, **BOOMERAMG_TUNED, **strong,
                                  "pc_hypre_boomeramg_relax_type_down": "symmetric-SOR/Jacobi",
                                  "pc_hypre_boomeramg_relax_type_up": "symmetric-SOR/Jacobi"},
        "boomeramg lean": {**amg, "pc_hypre_boomeramg_coarsen_type": "PMIS",
                           "pc_hypre_boomeramg_interp_type": "ext+i", "pc_hypre_boomeramg_P_max": "2",
                           "pc_hypre_boomeramg_agg_nl": "2", "pc_hypre_boomeramg_strong_threshold":
                           "0.5" if dim == 3 else "0.25"},
        "gamg": {"pc_type": "gamg", "pc_gamg_sym_graph": "true"},  # the matrices are not symmetric
        "jacobi": {"pc_type": "jacobi"},
        "sor omega 1": {"pc_type": "sor", "pc_sor_omega": "1"},  # PETSc's default: SSOR sweeps, omega 1
        "sor": {"pc_type": "sor", "pc_sor_omega": SSOR_OMEGA},  # auto in 3D on several ranks
        "eisenstat": {"pc_type": "eisenstat", "pc_eisenstat_omega": SSOR_OMEGA},  # auto in 3D on one rank
        "ilu": {"pc_type": "ilu"},  # ILU(0); on several ranks the code uses bjacobi with ILU blocks
    }


# -- capture -----------------------------------------------------------------------------------------
def capture(name: str, quick: bool) -> dict:
    case_file, overrides, t_cap, n_before, full, small = SETS[name]
    extra, n_seq, _ = small if quick else full
    if quick:
        t_cap, n_before = min(t_cap, QUICK_T_CAPTURE), min(n_before, QUICK_STEPS)
    with tempfile.TemporaryDirectory() as tmp:
        out = [f"output.dir={tmp + '/run'!r}", "output.log_every=1000000"]
        case = load_case(ROOT / case_file, overrides=[*out, *overrides, *extra])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st, solver = sim.state, sim.solver
    seq, renumbered, recording = [], [0], [False]
    solve, invalidate = solver.solve, solver.invalidate

    def counted_invalidate():
        renumbered[0] += 1
        invalidate()

    def recorded_solve(indptr, cols, vals, b, x0, n_global, row_start=0):
        x, info = solve(indptr, cols, vals, b, x0, n_global, row_start)
        if recording[0]:
            seq.append({"indptr": indptr.copy(), "cols": cols.copy(), "vals": vals.copy(), "b": b.copy(),
                        "x0": x0.copy(), "n": int(n_global), "renumbered": renumbered[0] > 0,
                        "run": dataclasses.asdict(info), "t": st.t})
        renumbered[0] = 0
        return x, info

    solver.solve, solver.invalidate = recorded_solve, counted_invalidate
    t0 = time.perf_counter()
    steps = 0
    while st.t < t_cap - 1e-12 or steps < n_before:
        sim.stepper.step(st)
        steps += 1
    recording[0] = True
    while len(seq) < n_seq:
        sim.stepper.step(st)
        steps += 1
    fluid = int(np.count_nonzero(st.kind[: st.n_owned] == kinds.FLUID))
    return {"name": name, "case": case_file, "overrides": [*overrides, *extra], "dim": case.dim,
            "dx": case.discretisation.dx, "particles": int(st.n_owned), "fluid": fluid,
            "steps_before": steps - n_seq, "t_first": seq[0]["t"], "capture_wall_s": time.perf_counter() - t0,
            "solver_cfg": case.solver, "seq": seq}


def matrix_props(rec: dict) -> dict:
    """Symmetry (|A - A^T|_max / |A|_max, and of the pattern), sign pattern and diagonal dominance."""
    A = _mat(rec)
    At = A.transpose(PETSc.Mat())  # transpose() alone transposes in place
    At.axpy(-1.0, A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    asym = At.norm(PETSc.NormType.INFINITY) / A.norm(PETSc.NormType.INFINITY)
    Ab = A.duplicate(copy=True)
    Ab.setValuesCSR(rec["indptr"].astype(PETSc.IntType), rec["cols"].astype(PETSc.IntType),
                    np.ones_like(rec["vals"]))
    Ab.assemble()
    Abt = Ab.transpose(PETSc.Mat())
    Abt.axpy(-1.0, Ab, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    pattern_symmetric = Abt.norm(PETSc.NormType.INFINITY) == 0.0
    for m in (A, At, Ab, Abt):
        m.destroy()
    n = rec["n"]
    row = np.repeat(np.arange(n), np.diff(rec["indptr"]))
    diag = np.zeros(n)
    on = rec["cols"] == row
    np.add.at(diag, row[on], rec["vals"][on])
    offsum = np.zeros(n)
    np.add.at(offsum, row[~on], np.abs(rec["vals"][~on]))
    return {"n": n, "nnz_per_row": float(rec["vals"].size / n), "asymmetry": float(asym),
            "pattern_symmetric": bool(pattern_symmetric), "diagonal_positive": bool(np.all(diag > 0)),
            "offdiagonal_nonpositive_share": float(np.mean(rec["vals"][~on] <= 0)),
            "diagonally_dominant_rows": float(np.mean(diag >= offsum)),
            "warm_start_residual": _residual(rec, rec["x0"])}


def _mat(rec: dict):
    n = rec["n"]
    A = PETSc.Mat().createAIJ(size=((n, n), (n, n)), csr=(rec["indptr"].astype(PETSc.IntType),
                              rec["cols"].astype(PETSc.IntType), rec["vals"]), comm=PETSc.COMM_SELF)
    A.assemble()
    return A


def _residual(rec: dict, x: np.ndarray) -> float:
    n = rec["n"]
    row = np.repeat(np.arange(n), np.diff(rec["indptr"]))
    ax = np.bincount(row, rec["vals"] * x[rec["cols"]], minlength=n)
    return float(np.linalg.norm(rec["b"] - ax) / max(np.linalg.norm(rec["b"]), 1e-300))


# -- the grid ----------------------------------------------------------------------------------------
_REASONS = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}


def _clear_options(prefix: str) -> None:
    opts = PETSc.Options()
    for k in list(opts.getAll()):
        if k.startswith(prefix):
            opts.delValue(k)


def solve_once(A, rec: dict, ksp_type: str, pc_opts: dict, rtol: float, atol: float, max_it: int,
               cold: bool = False) -> dict:
    """One solve of ``rec``'s system with a fresh KSP, warm-started from the run's previous pressure
    (``cold``: from zero). Wall and CPU time (this thread's: PETSc and hypre run serially in it) of the
    PC set-up and of the solve."""
    _clear_options(BENCH)
    opts = PETSc.Options()
    side = {"ksp_pc_side": "right"} if ksp_type in RIGHT_PRECONDITIONED else {}
    for k, v in {"ksp_type": ksp_type, **side, **pc_opts}.items():
        opts.setValue(BENCH + k, v)
    ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
    ksp.setOptionsPrefix(BENCH)
    ksp.setTolerances(rtol=rtol, atol=atol, max_it=max_it)
    ksp.setInitialGuessNonzero(True)
    ksp.setFromOptions()
    bv, xv = A.createVecLeft(), A.createVecRight()
    bv.setArray(rec["b"])
    xv.setArray(np.zeros_like(rec["x0"]) if cold else rec["x0"])
    ksp.setOperators(A)
    w0, c0 = time.perf_counter(), time.thread_time()
    try:
        ksp.setUp()
        w1, c1 = time.perf_counter(), time.thread_time()
        ksp.solve(bv, xv)
        w2, c2 = time.perf_counter(), time.thread_time()
        reason, its = int(ksp.getConvergedReason()), int(ksp.getIterationNumber())
    except PETSc.Error as e:  # a PC that cannot be built for this matrix
        w1 = w2 = time.perf_counter()
        c1 = c2 = time.thread_time()
        reason, its = -1000 - int(getattr(e, "ierr", 0)), 0
    x = xv.getArray().copy()
    ksp.destroy()
    bv.destroy()
    xv.destroy()
    _clear_options(BENCH)
    res = _residual(rec, x) if np.all(np.isfinite(x)) else math.inf
    return {"setup_s": w1 - w0, "solve_s": w2 - w1, "setup_cpu_s": c1 - c0, "solve_cpu_s": c2 - c1,
            "iterations": its, "reason": reason, "reason_name": _REASONS.get(reason, str(reason)),
            "true_residual": res, "max_it": max_it}


def _cap(ksp: str, bcgs: dict | None) -> int:
    """CG is tried although the matrices are not symmetric: at most 10 x BiCGStab's iterations + 20."""
    if ksp != "cg":
        return MAX_IT
    return min(MAX_IT, 10 * bcgs["iterations"] + 20) if bcgs and bcgs["reason"] > 0 else 200


def grid(cap: dict, n_grid: int, rtols: tuple[float, ...], cold_rtol: float, only_pcs: tuple[str, ...] = (),
         ksps: tuple[str, ...] = KSPS) -> tuple[list[dict], list[dict]]:
    """Every (KSP, PC, rtol) on the first ``n_grid`` matrices, warm-started, and every (KSP, PC) from a zero
    guess at ``cold_rtol``; the matrices in the outer loop so that each combination's samples lie minutes
    apart (this machine's speed drifts). ``only_pcs``: these preconditioners of ``pc_sets`` (all if empty).
    Returns the rows of both."""
    seq = cap["seq"][:n_grid]
    atol = cap["solver_cfg"].atol
    mats = [_mat(r) for r in seq]
    pcs = {k: v for k, v in pc_sets(cap["dim"]).items() if not only_pcs or k in only_pcs}
    for opts in pcs.values():  # library start-up (hypre's first call) stays out of the figures
        solve_once(mats[0], seq[0], "bcgs", opts, 1e-2, atol, 5)
    runs: dict[tuple, list[dict]] = {}
    failed: dict[tuple, float] = {}  # (pc, ksp, cold) -> the loosest rtol it failed at: tighter are skipped
    tasks = [(False, rtol) for rtol in rtols] + [(True, cold_rtol)]  # loose to tight, then the zero guess
    for A, rec in zip(mats, seq, strict=True):
        for pc, opts in pcs.items():
            bcgs: dict[tuple, dict] = {}  # this matrix's BiCGStab runs: CG's cap
            for ksp in ksps:
                for cold, rtol in tasks:
                    if (pc, ksp, cold) in failed and rtol <= failed[(pc, ksp, cold)]:
                        continue
                    r = solve_once(A, rec, ksp, opts, rtol, atol, _cap(ksp, bcgs.get((cold, rtol))), cold)
                    if ksp == "bcgs":
                        bcgs[(cold, rtol)] = r
                    runs.setdefault((pc, ksp, cold, rtol), []).append(r)
                    if r["reason"] <= 0:
                        failed[(pc, ksp, cold)] = max(rtol, failed.get((pc, ksp, cold), 0.0))
    rows, cold_rows = [], []
    for pc, opts in pcs.items():
        for ksp in ksps:
            for cold, rtol in tasks:
                row = {"ksp": ksp, "pc": pc, "rtol": rtol, "options": opts,
                       "start": "zero" if cold else "warm"}
                rr = runs.get((pc, ksp, cold, rtol))
                if not rr:
                    row.update({"skipped": f"failed at rtol {failed[(pc, ksp, cold)]:g}", "converged": False})
                else:
                    row.update(_median_row(rr))
                    row["converged"] = len(rr) == len(seq) and all(r["reason"] > 0 for r in rr)
                    print(f"  {pc:19s} {ksp:5s} rtol {rtol:.0e} {row['start']:4s}: set-up "
                          f"{row['best_setup_cpu_s'] * 1e3:8.2f} ms, solve "
                          f"{row['best_solve_cpu_s'] * 1e3:8.2f} ms CPU (wall {row['total_s'] * 1e3:8.2f}), "
                          f"{row['iterations']:5.0f} its, "
                          f"{'converged' if row['converged'] else 'FAILED ' + rr[-1]['reason_name']}, true "
                          f"residual {row['true_residual']:.1e}", flush=True)
                (cold_rows if cold else rows).append(row)
    for m in mats:
        m.destroy()
    return rows, cold_rows


def _median_row(runs: list[dict]) -> dict:
    keys = ("setup_s", "solve_s", "setup_cpu_s", "solve_cpu_s", "iterations")
    med = {k: statistics.median(r[k] for r in runs if k in r) for k in keys if any(k in r for r in runs)}
    med["total_s"] = med["setup_s"] + med["solve_s"]
    if "setup_cpu_s" in med:
        med["total_cpu_s"] = med["setup_cpu_s"] + med["solve_cpu_s"]
        # the least CPU time of the samples: other jobs only ever add to it (the ranking uses this)
        best = min(runs, key=lambda r: r["setup_cpu_s"] + r["solve_cpu_s"])
        med["best_setup_cpu_s"], med["best_solve_cpu_s"] = best["setup_cpu_s"], best["solve_cpu_s"]
        med["best_total_cpu_s"] = best["setup_cpu_s"] + best["solve_cpu_s"]
    med["true_residual"] = max(r["true_residual"] for r in runs)
    med["runs"] = runs
    return med


def default_combo(cap: dict) -> tuple[str, str, float]:
    """What the code picks for these matrices (linalg.PressureSolver with the case's [solver])."""
    cfg = cap["solver_cfg"]
    if cfg.pc_type == "auto":
        pc = auto_pc(cap["seq"][0]["n"], cap["dim"])
        pc = "boomeramg tuned" if pc == "hypre" else pc
    else:
        pc = cfg.pc_type
    return cfg.ksp_type, pc, cfg.rtol


def code_default(cap: dict, n_grid: int) -> dict:
    """The case's own solver, fresh for each matrix: the PC that ``auto`` chose and its cost (set-up
    includes the matrix creation here, as in the code's SolveInfo; CPU: the whole call)."""
    runs, pc_type = [], None
    for rec in cap["seq"][:n_grid]:
        _clear_options(PREFIX)
        s = PressureSolver(cap["solver_cfg"], None, cap["dim"])
        c0 = time.thread_time()
        _, info = s.solve(rec["indptr"], rec["cols"], rec["vals"], rec["b"], rec["x0"], rec["n"])
        cpu = time.thread_time() - c0
        pc_type = s.ksp.getPC().getType()
        runs.append({"setup_s": info.setup_s, "solve_s": info.solve_s, "iterations": info.iterations,
                     "true_residual": info.residual, "call_cpu_s": cpu})
        s.ksp.destroy()
    _clear_options(PREFIX)
    out = {"ksp": cap["solver_cfg"].ksp_type, "pc_type": pc_type, **_median_row(runs)}
    out["call_cpu_s"] = statistics.median(r["call_cpu_s"] for r in runs)
    return out


def amortised(rows: list[dict], rtol: float, ks: tuple[int, ...]) -> list[dict]:
    """If the preconditioner could be kept for k solves at no loss (the same matrix): CPU set-up / k +
    solve, from the grid's medians; the fastest combination for each k. An upper bound on what reuse
    could buy."""
    ok = [r for r in rows if r.get("converged") and r["rtol"] == rtol]
    out = []
    for k in ks:
        per = {f"{r['ksp']} + {r['pc']}": r["best_setup_cpu_s"] / k + r["best_solve_cpu_s"] for r in ok}
        best = min(per, key=per.get) if per else None
        out.append({"k": k, "fastest": best, "per_solve_cpu_s": per.get(best, math.nan), "all": per})
    return out


# -- reuse -------------------------------------------------------------------------------------------
def reuse(cap: dict, variants: dict[str, dict], ks: tuple[int, ...]) -> list[dict]:
    out = []
    for label, cfg_changes in variants.items():
        for mode in ("as run", "across renumbering"):
            for k in ks:
                cfg = dataclasses.replace(cap["solver_cfg"], pc_reuse=k, **cfg_changes)
                _clear_options(PREFIX)
                s = PressureSolver(cfg, None, cap["dim"])
                setup = solve = cpu = 0.0
                its, rebuilds, failure = [], 0, None
                for rec in cap["seq"]:
                    if mode == "as run" and rec["renumbered"]:
                        s.invalidate()
                    c0 = time.thread_time()
                    try:
                        _, info = s.solve(rec["indptr"], rec["cols"], rec["vals"], rec["b"], rec["x0"],
                                          rec["n"])
                    except SolverError as e:
                        failure = str(e)[:200]
                        break
                    cpu += time.thread_time() - c0
                    setup += info.setup_s
                    solve += info.solve_s
                    its.append(info.iterations)
                    rebuilds += int(s._age == 1)  # the solver's own count: 1 right after a (re)build
                s.ksp.destroy()
                n = max(len(its), 1)
                row = {"variant": label, "mode": mode, "k": k, "solves": len(its), "rebuilds": rebuilds,
                       "setup_s": setup, "solve_s": solve, "per_solve_s": (setup + solve) / n,
                       "setup_per_solve_s": setup / n, "solve_per_solve_s": solve / n,
                       "cpu_per_solve_s": cpu / n,
                       "iterations": its, "mean_iterations": float(np.mean(its)) if its else math.nan,
                       "failure": failure}
                out.append(row)
                print(f"  reuse {label:22s} {mode:18s} k {k:2d}: {row['rebuilds']:2d} builds in {len(its)} "
                      f"solves, {1e3 * row['cpu_per_solve_s']:8.2f} ms CPU per solve (wall "
                      f"{1e3 * row['per_solve_s']:.2f}, set-up {1e3 * row['setup_per_solve_s']:.2f}), "
                      f"{row['mean_iterations']:.1f} its",
                      flush=True)
    _clear_options(PREFIX)
    return out


def reuse_variants(cap: dict, best: dict | None) -> dict[str, dict]:
    """The case's default, tuned BoomerAMG, and the grid's fastest where it differs from both."""
    out = {"default (auto)": {}}
    dflt = default_combo(cap)
    if dflt[1] != "boomeramg tuned":
        out["boomeramg tuned"] = {"pc_type": "hypre"}
    if best is not None and (best["ksp"], best["pc"]) not in {(dflt[0], dflt[1]),
                                                             (cap["solver_cfg"].ksp_type, "boomeramg tuned")}:
        opts = dict(best["options"])
        pc_type = opts.pop("pc_type")
        if pc_type == "hypre":  # PressureSolver adds the tuned set under hypre: state every option
            base = {"pc_hypre_boomeramg_coarsen_type": "Falgout",
                    "pc_hypre_boomeramg_interp_type": "classical", "pc_hypre_boomeramg_P_max": "0",
                    "pc_hypre_boomeramg_agg_nl": "0", "pc_hypre_boomeramg_strong_threshold": "0.25"}
            opts = {**base, **opts}
        out[f"fastest: {best['ksp']} + {best['pc']}"] = {
            "ksp_type": best["ksp"], "pc_type": pc_type, "petsc": tuple(opts.items())}
    return out


# -- tolerance and physics ---------------------------------------------------------------------------
def _reference(name: str) -> np.ndarray:
    lines = [ln for ln in (DATA / name).read_text().splitlines() if ln and not ln.startswith("#")]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def physics_run(name: str, overrides: list[str]) -> dict:
    """One run of a case; the dam break's front curve or the tank's pressure error."""
    with tempfile.TemporaryDirectory() as tmp:
        extra = [f"output.dir={tmp + '/run'!r}", "output.log_every=1000000"]
        case = load_case(ROOT / "cases" / f"{name}.toml", overrides=[*extra, *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    ppe_cpu = [0.0]
    solve = sim.solver.solve

    def timed_solve(*a):  # the PETSc call's CPU time: what the tolerance costs, whatever else runs here
        c0 = time.thread_time()
        try:
            return solve(*a)
        finally:
            ppe_cpu[0] += time.thread_time() - c0

    sim.solver.solve = timed_solve
    fl = np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)
    L = sim.scene.info.get("column_width", 1.0)
    H = sim.scene.info.get("water_depth", 0.0)
    rho0 = case.physics.rho0
    T, Z, p_err = [0.0], [st.x[fl, 0].max() / L], []
    steps, its, wall, failure = 0, 0, 0.0, None
    while st.t < case.time.t_end - 1e-12:
        t0 = time.perf_counter()
        try:
            info = sim.stepper.step(st)
        except (SimulationError, SolverError) as e:
            failure = str(e)[:200]
            break
        if steps:  # the first step (numba's cache load, PETSc's start) stays out
            wall += time.perf_counter() - t0
        steps += 1
        its += info.iterations
        if name == "dam_break_2d":
            T.append(st.t * np.sqrt(2 * G / L))
            Z.append(st.x[np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID), 0].max() / L)
        elif st.t > 0.9 * case.time.t_end:
            fl = np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)  # the rebuilds sort the particles
            p_ref = rho0 * G * (H - st.x[fl, -1])
            p_err.append(float(np.sqrt(np.mean((st.p[fl] - p_ref) ** 2)) / (rho0 * G * H)))
    out = {"steps": steps, "t_end": st.t, "wall_s": wall, "mean_iterations": its / max(steps, 1),
           "ppe_cpu_s": ppe_cpu[0], "failure": failure}
    if name == "dam_break_2d":
        out["T"], out["Z"] = T, Z
        ref = _reference("koshizuka_oka_1996_exp.csv")
        ref = ref[(ref[:, 0] > 0) & (ref[:, 0] <= min(2.5, T[-1]))]
        out["error"] = float(np.max(np.abs(np.interp(ref[:, 0], T, Z) / ref[:, 1] - 1.0))) if len(ref) else \
            math.nan
    else:
        out["error"] = max(p_err) if p_err else math.nan
    if failure:
        out["error"] = math.nan
    return out


def tolerance_study(quick: bool) -> list[dict]:
    rtols = (1e-3, 1e-8) if quick else (1e-2, 1e-3, 1e-4, 1e-6, 1e-8, 1e-10)
    studies = {
        "dam_break_2d": (["discretisation.dx=0.1", "time.t_end=0.2"] if quick
                         else ["discretisation.dx=0.05", f"time.t_end={2.5 / math.sqrt(2 * G / 1.0):.4f}"],
                         "max |Z / Z_exp - 1| of the surge front, T <= 2.5 (Koshizuka & Oka 1996)"),
        "hydrostatic_2d": (["discretisation.dx=0.05", "time.t_end=0.1"] if quick
                           else ["discretisation.dx=0.025", "time.t_end=1.0"],
                           "relative L2 error of p against rho g (H - z), max over the last 10 % of the run"),
    }
    out = []
    for name, (overrides, error_def) in studies.items():
        physics_run(name, [*overrides, "time.t_end=0.02"])  # numba's cache loads stay out of the first rtol
        rows = []
        for rtol in rtols:
            r = physics_run(name, [*overrides, f"solver.rtol={rtol!r}"])
            r["rtol"] = rtol
            rows.append(r)
            stop = f"  STOPPED: {r['failure']}" if r["failure"] else ""
            print(f"  {name:15s} rtol {r['rtol']:.0e}: error {r['error']:.4e}, wall {r['wall_s']:6.2f} s, "
                  f"PPE solves {r['ppe_cpu_s']:.2f} s CPU, {r['steps']} steps, {r['mean_iterations']:.1f} "
                  f"its/step{stop}", flush=True)
        tight = rows[-1]
        for r in rows:  # distance to the tightest tolerance's result: what the tolerance alone changes
            if name == "dam_break_2d" and r["failure"] is None and tight["failure"] is None:
                zt = np.interp(r["T"], tight["T"], tight["Z"])
                r["deviation_from_tightest"] = float(np.max(np.abs(np.asarray(r["Z"]) / zt - 1.0)))
            elif r["failure"] is None and tight["failure"] is None:
                r["deviation_from_tightest"] = abs(r["error"] - tight["error"])
            else:
                r["deviation_from_tightest"] = math.nan
        out.append({"case": name, "overrides": overrides, "error": error_def, "rows": rows})
    return out


# -- report ------------------------------------------------------------------------------------------
#: KSPs made for nonsymmetric operators (CG's convergence here is luck, not theory)
NONSYMMETRIC_KSPS = ("bcgs", "gmres")


def fastest(rows: list[dict], rtol: float, ksps: tuple[str, ...] = KSPS) -> dict | None:
    """The converged combination of least CPU time (set-up + solve, the best of its samples) at ``rtol``."""
    ok = [r for r in rows if r.get("converged") and r["rtol"] == rtol and r["ksp"] in ksps]
    return min(ok, key=lambda r: r["best_total_cpu_s"]) if ok else None


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = report["sets"]
    ncol = max(len(sets), len(report["tolerance"]), 1)
    fig, axes = plt.subplots(3, ncol, figsize=(5.6 * ncol, 15), squeeze=False)
    pcs = list(pc_sets(3))
    colours = dict(zip(pcs, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    markers = {"bcgs": "o", "gmres": "s", "cg": "^"}
    for j, s in enumerate(sets):
        ax = axes[0, j]
        rtol = s["default"]["rtol"]
        best = (s["fastest"]["ksp"], s["fastest"]["pc"]) if s["fastest"] else None
        for r in s["grid"]:
            if r.get("converged") and r["rtol"] == rtol:
                ax.scatter(max(r["iterations"], 0.8), 1e3 * r["best_total_cpu_s"], color=colours[r["pc"]],
                           marker=markers[r["ksp"]], s=40,
                           edgecolor="k" if (r["ksp"], r["pc"]) == best else "none")
        for r in s["cold_start"]:
            if r["converged"]:
                ax.scatter(max(r["iterations"], 0.8), 1e3 * r["best_total_cpu_s"], facecolor="none",
                           edgecolor=colours[r["pc"]], marker=markers[r["ksp"]], s=40)
        d = s["default_row"]
        if d is not None and d.get("converged"):
            ax.scatter(max(d["iterations"], 0.8), 1e3 * d["best_total_cpu_s"], s=220, facecolor="none",
                       edgecolor="r", label="code default")
        for pc in pcs:
            ax.scatter([], [], color=colours[pc], label=pc)
        for k, m in markers.items():
            ax.scatter([], [], color="0.5", marker=m, label=k)
        ax.scatter([], [], facecolor="none", edgecolor="0.5", label="from a zero guess")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("iterations (median)")
        ax.set_ylabel("CPU ms per solve, set-up + solve (best sample)")
        ax.set_title(f"{s['name']}: {s['matrix']['n']} unknowns, rtol {rtol:g}; filled: warm start",
                     fontsize=9)
        ax.legend(fontsize=6, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.14))
        ax = axes[1, j]
        variants = list(dict.fromkeys(r["variant"] for r in s["reuse"]))
        ks = sorted({r["k"] for r in s["reuse"]})
        width = 0.8 / (2 * len(variants))
        for v, variant in enumerate(variants):
            for m, mode in enumerate(("as run", "across renumbering")):
                rows = {r["k"]: r for r in s["reuse"] if r["variant"] == variant and r["mode"] == mode}
                x = np.arange(len(ks)) + (2 * v + m) * width - 0.4
                y = [1e3 * rows[k]["cpu_per_solve_s"] if k in rows and rows[k]["failure"] is None else 0
                     for k in ks]
                ax.bar(x, y, width, align="edge", color=f"C{v}", hatch="//" if m else None, alpha=0.8,
                       label=f"{variant}, {mode}")
        bound = [1e3 * r["per_solve_cpu_s"] for r in s["amortised"]]
        ax.plot(np.arange(len(ks)), bound[: len(ks)], "k_", ms=30, mew=2,
                label="bound: fastest with set-up / k (grid)")
        ax.set_xticks(np.arange(len(ks)), [f"k = {k}" for k in ks])
        ax.set_ylabel("CPU ms per solve over the sequence")
        ax.set_title(f"{s['name']}: pc_reuse = k, replayed", fontsize=9)
        ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2)
    for j in range(len(sets), ncol):
        axes[0, j].axis("off")
        axes[1, j].axis("off")
    for j, t in enumerate(report["tolerance"]):
        ax = axes[2, j]
        ok = [r for r in t["rows"] if r["failure"] is None]
        ax.loglog([r["rtol"] for r in ok], [r["error"] for r in ok], "o-", label="error")
        dev = [(r["rtol"], r["deviation_from_tightest"]) for r in ok if r["deviation_from_tightest"] > 0]
        if dev:
            ax.loglog(*zip(*dev, strict=True), "s--", label="change from the tightest rtol")
        ax.set_xlabel("solver.rtol")
        ax.set_ylabel("error")
        tw = ax.twinx()
        tw.semilogx([r["rtol"] for r in ok], [r["mean_iterations"] for r in ok], "k^:", label="its per step")
        tw.set_ylabel("PPE iterations per step")
        ax.set_title(f"{t['case']} ({', '.join(t['overrides'])})", fontsize=8)
        ax.legend(fontsize=7, loc="upper left")
        tw.legend(fontsize=7, loc="upper right")
    for j in range(len(report["tolerance"]), ncol):
        axes[2, j].axis("off")
    m = report["meta"]
    fig.suptitle(f"{m['machine']}, {m['date']}, PETSc {m['petsc']}: {m['command']}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _clean(obj):
    """JSON-safe: no numpy scalars, NaN/inf as null."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse, few steps: a smoke test of the script")
    ap.add_argument("--sets", default=None, help=f"comma-separated matrix sets, of {', '.join(SETS)} "
                    f"(default: {', '.join(DEFAULT_SETS)})")
    ap.add_argument("--pcs", default=None, help="comma-separated preconditioners of the grid, of "
                    f"{', '.join(pc_sets(3))} (default: all)")
    ap.add_argument("--ksps", default=",".join(KSPS), help="comma-separated KSPs of the grid, of "
                    f"{', '.join(KSPS)} (default: all)")
    ap.add_argument("--no-physics", action="store_true", help="skip the tolerance-vs-physics runs")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = ap.parse_args()
    names = (a.sets.split(",") if a.sets else
             [n for n in DEFAULT_SETS if not a.quick or SETS[n][5] is not None])
    for n in names:
        if n not in SETS or (a.quick and SETS[n][5] is None):
            ap.error(f"matrix set {n!r}: not one of {', '.join(SETS)}" if n not in SETS else
                     f"matrix set {n!r} has no --quick variant")
    only_pcs = tuple(a.pcs.split(",")) if a.pcs else ()
    ksps = tuple(a.ksps.split(","))
    for what, given, allowed in (("--pcs", only_pcs, tuple(pc_sets(3))), ("--ksps", ksps, KSPS)):
        bad = [v for v in given if v not in allowed]
        if bad:
            ap.error(f"{what}: {', '.join(map(repr, bad))} not among {', '.join(allowed)}")
    import numba

    meta = {"machine": platform.node(), "python": platform.python_version(),
            "petsc": ".".join(map(str, PETSc.Sys.getVersion())),
            "numba_threads": int(numba.get_num_threads()),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "quick": a.quick,
            "command": " ".join(["benchmarks/ppe_solvers.py", *sys.argv[1:]]),
            "auto_amg_from": {"2d": AUTO_AMG_FROM, "3d": AUTO_AMG_FROM_3D}, "grid_max_it": MAX_IT}
    report = {"meta": meta, "sets": [], "tolerance": []}
    for name in names:
        cap = capture(name, a.quick)
        n_grid = (SETS[name][5] if a.quick else SETS[name][4])[2]
        props = matrix_props(cap["seq"][0])
        print(f"{name}: {props['n']} unknowns ({cap['particles']} particles), {props['nnz_per_row']:.1f} "
              f"nonzeros per row, |A - A^T| / |A| = {props['asymmetry']:.2e} (pattern symmetric: "
              f"{props['pattern_symmetric']}), captured from t = {cap['t_first']:.3f} s after "
              f"{cap['steps_before']} steps; renumbered before {sum(r['renumbered'] for r in cap['seq'])} "
              f"of {len(cap['seq'])} solves", flush=True)
        ksp, pc, rtol = default_combo(cap)
        rtols = tuple(sorted({1e-4, 1e-6, 1e-8, rtol}, reverse=True))
        rows, cold = grid(cap, n_grid, rtols, rtol, only_pcs, ksps)
        dflt = next((r for r in rows if (r["ksp"], r["pc"], r["rtol"]) == (ksp, pc, rtol)), None)
        best = fastest(rows, rtol)
        code = code_default(cap, n_grid)
        ks = KS[:2] if a.quick else KS
        reuse_rows = reuse(cap, reuse_variants(cap, best), ks)
        cold_ok = [r for r in cold if r["converged"]]
        entry = {k: v for k, v in cap.items() if k not in ("seq", "solver_cfg")}
        entry.update({
            "solver_cfg": dataclasses.asdict(cap["solver_cfg"]), "matrix": props,
            "sequence": [{"n": r["n"], "renumbered": r["renumbered"], "t": r["t"], "run": r["run"]}
                         for r in cap["seq"]],
            "default": {"ksp": ksp, "pc": pc, "rtol": rtol}, "default_row": dflt, "code_default": code,
            "fastest": best, "fastest_nonsymmetric_ksp": fastest(rows, rtol, NONSYMMETRIC_KSPS),
            "fastest_per_rtol": {repr(t): fastest(rows, t) for t in rtols},
            "grid": rows, "cold_start": cold,
            "cold_fastest": min(cold_ok, key=lambda r: r["best_total_cpu_s"]) if cold_ok else None,
            "cold_default": next((r for r in cold if (r["ksp"], r["pc"]) == (ksp, pc)), None),
            "amortised": amortised(rows, rtol, ks), "reuse": reuse_rows})
        report["sets"].append(entry)
    if not a.no_physics:
        print("tolerance against physics:", flush=True)
        report["tolerance"] = tolerance_study(a.quick)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "ppe_solvers.json").write_text(json.dumps(_clean(report), indent=2) + "\n")
    plot(report, a.out / "ppe_solvers.png")
    summary(report)


def summary(report: dict) -> None:
    print(f"\n{'CPU ms (best sample; medians, wall: JSON)':42s} {'set-up':>9s} {'solve':>9s} {'total':>9s} "
          f"{'its':>5s} {'true res':>8s}")

    def line(label, r):
        return (f"  {label:40s} {1e3 * r['best_setup_cpu_s']:9.2f} {1e3 * r['best_solve_cpu_s']:9.2f} "
                f"{1e3 * r['best_total_cpu_s']:9.2f} {r['iterations']:5.0f} {r['true_residual']:8.1e}")

    for s in report["sets"]:
        d = s["default_row"]
        print(f"{s['name']}: {s['matrix']['n']} unknowns, rtol {s['default']['rtol']:g}, "
              f"{len(s['code_default']['runs'])} warm-started matrices")
        for label, r in (("fastest", s["fastest"]), ("fastest bcgs/gmres", s["fastest_nonsymmetric_ksp"]),
                         ("default", d)):
            if r is not None and r.get("converged"):
                print(line(f"{label}: {r['ksp']} + {r['pc']}", r))
        c = s["code_default"]
        print(f"  code path: {c['ksp']} + {c['pc_type']}: {1e3 * c['call_cpu_s']:.2f} ms CPU per call "
              f"(matrix creation and true residual included), {c['iterations']:.0f} its")
        b = s["fastest"]
        if b and d and d.get("converged"):
            print("  the default is the fastest" if (b["ksp"], b["pc"]) == (d["ksp"], d["pc"]) else
                  f"  the fastest takes {b['best_total_cpu_s'] / d['best_total_cpu_s']:.2f} of the default's "
                  "CPU time")
        cf, cd = s["cold_fastest"], s["cold_default"]
        if cf:
            print(f"  from a zero guess: fastest {cf['ksp']} + {cf['pc']} "
                  f"{1e3 * cf['best_total_cpu_s']:.2f} ms, "
                  f"{cf['iterations']:.0f} its"
                  + (f"; default {1e3 * cd['best_total_cpu_s']:.2f} ms, {cd['iterations']:.0f} its" if cd
                     and cd["converged"] else ""))
        for r in s["amortised"]:
            print(f"  bound if a PC were kept for k = {r['k']:2d} solves: {r['fastest']} "
                  f"{1e3 * r['per_solve_cpu_s']:.2f} ms per solve")
        for r in s["reuse"]:
            if r["variant"] == "default (auto)":
                print(f"  replayed with pc_reuse = {r['k']:2d} ({r['mode']}): {r['rebuilds']} builds / "
                      f"{r['solves']} solves, {1e3 * r['cpu_per_solve_s']:.2f} ms CPU per solve, "
                      f"{r['mean_iterations']:.1f} its")
    for t in report["tolerance"]:
        print(f"{t['case']} ({t['error']}):")
        for r in t["rows"]:
            print(f"  rtol {r['rtol']:.0e}: error {r['error']:.4e}, change from the tightest "
                  f"{r['deviation_from_tightest']:.2e}, PPE solves {r['ppe_cpu_s']:.2f} s CPU, run "
                  f"{r['wall_s']:.2f} s wall, {r['mean_iterations']:.1f} its/step")


if __name__ == "__main__":
    main()
