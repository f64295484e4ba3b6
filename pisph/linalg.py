"""The only petsc4py user: the PPE matrix from CSR, and KSP + hypre BoomerAMG under the prefix ``ppe_``.

Options are layered: built-in defaults < the case's ``[solver]``/``[solver.petsc]`` < the command line
(``-ppe_ksp_type gmres``), as in DOLFINx and Firedrake.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import petsc4py
from numba import njit

petsc4py.init(["pisph", "-no_signal_handler"])  # signals are the runner's (stop requests), not PETSc's
from petsc4py import PETSc  # noqa: E402

PREFIX = "ppe_"

#: tuned BoomerAMG settings (DESIGN.md "PETSc"; measured in benchmarks/ppe_solvers.py). The smoother is
#: one forward l1-Gauss-Seidel sweep down and one backward up, not PETSc's default hybrid symmetric
#: SOR/Jacobi, which sweeps forward and backward at every level both ways: on PPE systems of real runs
#: BiCGStab takes as many iterations with it and its solve costs half (3D flume, 926 000 unknowns: 5.5 s
#: against 10.6 s; 279 000: 1.9 s against 3.4 s; 2D dam break, 56 000: 0.11 s against 0.17 s; one core),
#: and its l1 scaling keeps the hybrid smoother convergent however the rows are split across ranks
#: (Baker, Falgout, Kolev & Yang 2011, for the nearly symmetric, diagonally dominant matrices a PPE gives).
BOOMERAMG_TUNED = {
    "pc_hypre_boomeramg_coarsen_type": "HMIS",
    "pc_hypre_boomeramg_interp_type": "ext+i",
    "pc_hypre_boomeramg_P_max": "4",
    "pc_hypre_boomeramg_agg_nl": "1",
    "pc_hypre_boomeramg_relax_type_down": "l1-Gauss-Seidel",
    "pc_hypre_boomeramg_relax_type_up": "backward-l1-Gauss-Seidel",
}


#: ``pc_type = "auto"`` (benchmarks/ppe_solvers.py, PPE matrices of real runs, GMRES at rtol 1e-6, warm
#: started; CPU ms a solve, one core, 2026-12-25). In 2D ILU below AUTO_AMG_FROM unknowns, tuned BoomerAMG
#: above (dam break, 2 226: 4.9 against 6.7; 7 770: 28.3 against 22.2; 20 033: 204 against 114). In 3D
#: SSOR with omega = SSOR_OMEGA below AUTO_AMG_FROM_3D, BoomerAMG above: the matrices are diagonally
#: dominant and the warm start is good, so 13-16 iterations cost less than BoomerAMG's set-up alone
#: (cylinder channel, 29 229: 95 against 257; the paper's flume at dx = 0.03 m, 279 324: 3.37 s against
#: 3.13 s). On one rank SSOR runs as PETSc's Eisenstat trick, whose sweeps cost one mat-vec together: the
#: solve takes 0.4-0.5 of BiCGStab + Jacobi's, the code's until 2026-12-25 (tank of 42 025 unknowns: 121
#: against 241; channel: 77 against 213). PETSc 3.18 has no parallel Eisenstat, so on several ranks
#: ``auto`` takes local SSOR sweeps ("sor"), which cost twice as much a sweep: 0.55-0.65 of Jacobi's.
AUTO_AMG_FROM = 5_000
AUTO_AMG_FROM_3D = 250_000
#: over-relaxation of the SSOR sweeps: 13 and 16 iterations on the tank and the channel, against 19 and 23
#: at omega = 1 (PETSc's default); 1.6-1.8 save one more iteration in 3D, but the dam break's count
#: turns up at 1.7 (44, 34, 44 iterations at 1.5, 1.6, 1.7)
SSOR_OMEGA = "1.5"


def auto_pc(n_global: int, dim: int, ranks: int = 1) -> str:
    """The PETSc PC type that ``pc_type = "auto"`` picks (hypre means tuned BoomerAMG)."""
    if n_global >= (AUTO_AMG_FROM_3D if dim == 3 else AUTO_AMG_FROM):
        return "hypre"
    if dim == 3:
        return "eisenstat" if ranks == 1 else "sor"
    return "ilu" if ranks == 1 else "bjacobi"  # ILU is serial in PETSc: ILU blocks across ranks


#: preconditioners whose set-up is a pass over the matrix: reusing them saves nothing
CHEAP_PCS = ("jacobi", "pbjacobi", "none", "sor", "eisenstat")


def rank_problem(pc_type: str, ranks: int) -> str | None:
    """Why the PC ``pc_type`` cannot run on ``ranks`` ranks, or None (checked before a run builds its scene:
    PETSc's own error comes at the first solve)."""
    if pc_type == "eisenstat" and ranks > 1:
        return (f'"eisenstat" runs on one rank only (PETSc has no parallel Eisenstat SSOR); on {ranks} ranks '
                'use "sor" (SSOR sweeps within each rank) or "auto"')
    return None


#: KSP types preconditioned from the right, so that their convergence test reads the true residual
#: |b - A x| / |b| (with Eisenstat's SSOR, the residual of Eisenstat's transformed system, which stays
#: within 1.5 rtol of the true one in benchmarks/ppe_solvers.py): left-preconditioned, the true residual
#: reached 2-5 times rtol (BiCGStab + BoomerAMG on the dam break, GMRES + SSOR on the tank), and
#: right-preconditioned GMRES takes as many iterations or fewer (ILU on the dam break at 20 033
#: unknowns: 70 against 115)
RIGHT_PRECONDITIONED = ("gmres", "fgmres", "lgmres", "bcgs")


class SolverError(RuntimeError):
    pass


@dataclass
class SolveInfo:
    iterations: int
    residual: float
    reason: int
    setup_s: float
    solve_s: float
    n: int


@njit(cache=True)
def split_rows(indptr, cols, vals, lo, hi):
    """A rank's CSR rows (global, sorted columns) as PETSc's two blocks: the columns it owns, [lo, hi),
    numbered from lo, and the others, global. ``MatCreateMPIAIJWithSplitArrays`` takes these as they are;
    from one CSR ``MatCreateMPIAIJWithArrays`` inserts entry by entry (2 ranks, 16 000 rows a rank of the
    demo case: 10.8 ms a step, against 0.6 ms for the serial matrix)."""
    n = indptr.size - 1
    di = np.zeros(n + 1, indptr.dtype)
    oi = np.zeros(n + 1, indptr.dtype)
    for r in range(n):
        inside = 0
        for k in range(indptr[r], indptr[r + 1]):
            inside += lo <= cols[k] < hi
        di[r + 1] = di[r] + inside
        oi[r + 1] = oi[r] + indptr[r + 1] - indptr[r] - inside
    dj = np.empty(di[n], cols.dtype)
    dv = np.empty(di[n])
    oj = np.empty(oi[n], cols.dtype)
    ov = np.empty(oi[n])
    for r in range(n):
        d, o = di[r], oi[r]
        for k in range(indptr[r], indptr[r + 1]):
            c = cols[k]
            if lo <= c < hi:
                dj[d] = c - lo
                dv[d] = vals[k]
                d += 1
            else:
                oj[o] = c
                ov[o] = vals[k]
                o += 1
    return di, dj, dv, oi, oj, ov


def _mpi_comm(domain):
    comm = getattr(domain, "mpi_comm", None)
    return PETSc.COMM_SELF if comm is None else PETSc.Comm(comm)


class PressureSolver:
    """KSP for A p = b; a new operator each step (the particle graph changes), warm-started."""

    def __init__(self, solver_cfg, domain=None, dim: int = 3, cli_options: dict | None = None):
        self.comm = _mpi_comm(domain)
        self.dim = dim
        opts = PETSc.Options()
        for k in opts.getAll():  # the database is the process's: a solver made before must not leak in
            if k.startswith(PREFIX):
                opts.delValue(k)
        cli = cli_options or {}
        for k, v in cli.items():
            opts.setValue(PREFIX + k, v)
        self.auto = solver_cfg.pc_type == "auto" and "pc_type" not in cli
        pc_type = "hypre" if solver_cfg.pc_type == "auto" else solver_cfg.pc_type
        defaults = {"ksp_type": solver_cfg.ksp_type,
                    "ksp_rtol": repr(solver_cfg.rtol), "ksp_atol": repr(solver_cfg.atol),
                    "ksp_max_it": str(solver_cfg.max_it),
                    "pc_sor_omega": SSOR_OMEGA, "pc_eisenstat_omega": SSOR_OMEGA}
        if cli.get("ksp_type", solver_cfg.ksp_type) in RIGHT_PRECONDITIONED:
            defaults["ksp_pc_side"] = "right"
        if not self.auto:
            defaults["pc_type"] = pc_type
        if pc_type == "hypre":
            defaults["pc_hypre_type"] = "boomeramg"
            defaults.update(BOOMERAMG_TUNED)
            if dim == 3:
                defaults["pc_hypre_boomeramg_strong_threshold"] = "0.5"
        defaults.update(dict(solver_cfg.petsc))
        for k, v in defaults.items():
            if k not in cli:  # the command line wins
                opts.setValue(PREFIX + k, v)
        self.ksp = PETSc.KSP().create(comm=self.comm)
        self.ksp.setOptionsPrefix(PREFIX)
        self.ksp.setInitialGuessNonzero(True)
        self.ksp.setFromOptions()
        self._n = None
        self.pc_reuse = solver_cfg.pc_reuse
        self._age = 0  # solves since the preconditioner was built
        self._its_built = 0  # iterations of the first solve with it
        self._its_last = 0
        self._held = None
        # ranks must agree on every collective PETSc call: a local size change is everybody's
        serial = domain is None or domain.size == 1
        self._any = (lambda v: v) if serial else (lambda v: domain.allreduce(v, "max"))

    def _choose_pc(self, n_global: int) -> None:
        pc = self.ksp.getPC()
        pc.setType(auto_pc(n_global, self.dim, self.comm.getSize()))
        if pc.getType() == "hypre":
            pc.setHYPREType("boomeramg")
        pc.setFromOptions()

    def options(self) -> dict[str, str]:
        """The effective ``ppe_`` options (for the run log)."""
        out = {}
        opts = PETSc.Options().getAll()
        for k, v in opts.items():
            if k.startswith(PREFIX):
                out[k] = v
        return out

    def invalidate(self) -> None:
        """Build the preconditioner afresh at the next solve."""
        self._age = self.pc_reuse

    def _run(self, A, bv, xv, rebuild: bool):
        # the last AMG hierarchy or ILU factor is a good preconditioner for the next step's matrix, which
        # differs by the particles' small motion; its set-up is a third of a 3D step
        self.ksp.getPC().setReusePreconditioner(not rebuild)
        self.ksp.setOperators(A)
        self.ksp.setUp()
        t1 = time.perf_counter()
        self.ksp.solve(bv, xv)
        return t1, self.ksp.getConvergedReason()

    def _matrix(self, indptr, cols, vals, n_global: int, row_start: int):
        """The PPE matrix over the ranks' rows; PETSc adopts the arrays as they are (no copy: 30 ms and
        ~0.5 kB a particle in 3D), so they are kept until the KSP lets go of the matrix."""
        n = indptr.size - 1
        csr = (np.ascontiguousarray(indptr, PETSc.IntType), np.ascontiguousarray(cols, PETSc.IntType),
               np.ascontiguousarray(vals, PETSc.ScalarType))
        if self.comm.getSize() > 1:
            blocks = split_rows(*csr, row_start, row_start + n)
            csr = (blocks[:3], blocks[3:])
        A = PETSc.Mat().createAIJWithArrays(size=((n, n_global), (n, n_global)), csr=csr, comm=self.comm)
        A.assemble()
        return A, csr

    def solve(self, indptr, cols, vals, b, x0, n_global: int, row_start: int = 0) -> tuple:
        """``row_start``: the global number of this rank's first row (its unknowns' exclusive prefix sum)."""
        n = b.size
        t0 = time.perf_counter()
        A, csr = self._matrix(indptr, cols, vals, n_global, row_start)
        bv = A.createVecLeft()
        xv = A.createVecRight()
        bv.setArray(b)
        xv.setArray(x0)
        rebuild = bool(self._any(int(self._n != (n, n_global))))
        if rebuild:  # PETSc cannot resize a KSP's operators in place
            self.ksp.reset()
            self._n = (n, n_global)
            if self.auto:
                self._choose_pc(n_global)
        rebuild = rebuild or self._age >= self.pc_reuse or self._its_last > 2 * self._its_built + 2
        t1, reason = self._run(A, bv, xv, rebuild)
        if reason < 0 and not rebuild:  # a stale preconditioner is no reason to stop the run
            rebuild = True
            xv.setArray(x0)
            t1, reason = self._run(A, bv, xv, True)  # the failed try counts as set-up time
        its = self.ksp.getIterationNumber()
        res = self.ksp.getResidualNorm()
        self._age = 1 if rebuild else self._age + 1
        self._its_last = its
        if rebuild:
            self._its_built = its
        # the preconditioned residual can look converged while the true one is not (near-singular
        # operators, BiCGStab breakdown): report the true one, it costs one mat-vec
        r = bv.duplicate()
        A.mult(xv, r)
        r.aypx(-1.0, bv)
        true_res = r.norm() / max(bv.norm(), 1e-300)
        r.destroy()
        x = xv.getArray().copy()
        A.destroy()
        bv.destroy()
        xv.destroy()
        if self.ksp.getPC().getType() in CHEAP_PCS or self.pc_reuse <= 1:
            # nothing worth keeping, and the KSP still holds A: released now, it is not alive next to the
            # next step's matrix (0.75 kB a particle in 3D)
            self.ksp.reset()
            self._n = None
            csr = None
        self._held = csr  # the arrays under the matrix the KSP holds (the last one's are let go)
        # the true residual and the hand-back count as solve: the step's phases add up to its wall time
        info = SolveInfo(its, float(true_res), int(reason), t1 - t0, time.perf_counter() - t1, n_global)
        if reason < 0:
            names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
            raise SolverError(f"PPE solve diverged: reason {names.get(reason, reason)} ({reason}) after "
                              f"{its} iterations, residual {res:.3e}, {n_global} unknowns")
        if self._any(int(not np.all(np.isfinite(x)))):  # every rank raises, or none
            raise SolverError(f"PPE solve returned non-finite pressures ({n_global} unknowns)")
        return x, info


def split_petsc_args(argv: list[str]) -> tuple[list[str], dict[str, str]]:
    """Separate ``-ppe_<option> [value]`` tokens (PETSc's) from the rest of a command line."""
    rest, opts = [], {}
    k = 0
    while k < len(argv):
        a = argv[k]
        if a.startswith("-" + PREFIX):
            name = a[1 + len(PREFIX):]
            if k + 1 < len(argv) and not argv[k + 1].startswith("-"):
                opts[name] = argv[k + 1]
                k += 1
            else:
                opts[name] = ""
        else:
            rest.append(a)
        k += 1
    return rest, opts
