"""``pisph job``: a SLURM batch script for one case, with the resources checked against an estimate.

The estimate: the case's particle count (the scene builder's), its step count (t_end over the start's
dt, plus 30 % as the flow speeds up), and the cost of a particle-step on one rank measured here
(``COST_PER_RANK``: the coarse flume cases on 2 ranks, 3D, and the dam break, 2D; ``COST_PER_RANK_AMG_3D``
where the PPE goes to BoomerAMG, measured on the paper's flume), at an assumed parallel efficiency of 80 %
on one node and 60 % across nodes. Memory: ``BYTES_PER_PARTICLE`` (``BYTES_PER_PARTICLE_AMG_3D`` where
the PPE goes to BoomerAMG) plus a rank's Python/PETSc footprint, plus on rank 0's node the whole scene,
which that rank builds and hands out at start-up. A request under the estimate is allowed (the job
checkpoints at the limit and requeues itself) but warned about; an impossible one is refused."""

from __future__ import annotations

import math
import re
import shlex
from dataclasses import dataclass

#: particle-steps per second and rank, measured: roulund2005_coarse (48 270 particles, 2 ranks) 0.065 M,
#: cylinder_scour_demo 0.09 M; dam_break_2d (serial, 2 threads) 0.25 M
COST_PER_RANK = {2: 2.0e5, 3: 6.5e4}
#: 3D cases whose PPE goes to BoomerAMG (``linalg.AUTO_AMG_FROM_3D`` unknowns or more, or pc_type "hypre")
#: cost twice as much a particle-step: the paper's roulund2005_fixed_bed (1.11 M particles) on 2 ranks,
#: 2026-12-21: 0.063 M particle-steps/s, the hierarchy built at every step (the unknowns change)
COST_PER_RANK_AMG_3D = 3.2e4
#: what a scene costs the rank that builds it (``decomposition.build_on_root``), at start-up: 0.61 GB for
#: the 1.11 M particles of roulund2005_fixed_bed with its packing
BUILD_BYTES_PER_PARTICLE = 600
RANK_OVERHEAD_BYTES = 350 * 2**20  # an idle rank: Python, numba, mpi4py, petsc4py
MIN_PARTICLES_PER_RANK = 500  # below this a rank's halo is larger than what it owns
LAUNCHERS = ("srun", "mpirun")
_TIME_RE = re.compile(r"^(?:(\d+)-)?(\d{1,2}):(\d{2}):(\d{2})$")


class JobError(ValueError):
    pass


@dataclass(frozen=True)
class Request:
    nodes: int
    ntasks_per_node: int
    time: str
    partition: str | None = None
    account: str | None = None
    launcher: str = "srun"
    mem_per_node_gb: float | None = None

    @property
    def ranks(self) -> int:
        return self.nodes * self.ntasks_per_node


@dataclass(frozen=True)
class Estimate:
    particles: int
    steps: int
    wall_s: float
    mem_per_node_bytes: float


def seconds(time: str) -> int:
    m = _TIME_RE.match(time)
    if not m:
        raise JobError(f"--time {time!r} is not a SLURM time limit; allowed: HH:MM:SS or D-HH:MM:SS")
    d, h, mi, s = (int(g) if g else 0 for g in m.groups())
    if mi >= 60 or s >= 60:
        raise JobError(f"--time {time!r}: minutes and seconds must be under 60")
    return ((d * 24 + h) * 60 + mi) * 60 + s


def hms(sec: float) -> str:
    sec = int(math.ceil(sec))
    d, rem = divmod(sec, 86400)
    return (f"{d}-" if d else "") + f"{rem // 3600:02d}:{rem % 3600 // 60:02d}:{rem % 60:02d}"


def estimate(case, req: Request) -> Estimate:
    import numpy as np

    from .geometry.scenes import BYTES_PER_PARTICLE, BYTES_PER_PARTICLE_AMG_3D, build_unchecked
    from .timestep import next_dt

    # without the laptop's memory check (the job runs elsewhere), and without the packing round a pile,
    # which moves particles but adds none
    st = build_unchecked(case, pack=False).state
    vel = max(case.time.velocity_scale, float(np.abs(st.u).max(initial=0.0)))
    acc = float(np.linalg.norm(np.asarray(case.physics.gravity) + np.asarray(case.physics.body_force)))
    dt = next_dt(case.time, case.discretisation.dx, case.h, vel, case.physics.nu, acc, 0.0, acc)
    steps = int(math.ceil(1.3 * case.time.t_end / dt))
    eff = 1.0 if req.ranks == 1 else (0.8 if req.nodes == 1 else 0.6)
    amg = _takes_amg(case, st)
    rate = COST_PER_RANK_AMG_3D if amg else COST_PER_RANK[case.dim]
    wall = st.n * steps / (rate * req.ranks * eff)
    per_particle = BYTES_PER_PARTICLE_AMG_3D if amg else BYTES_PER_PARTICLE[case.dim]
    mem = (st.n * (per_particle / req.nodes + BUILD_BYTES_PER_PARTICLE)
           + req.ntasks_per_node * RANK_OVERHEAD_BYTES)
    return Estimate(st.n, steps, wall, mem)


def _takes_amg(case, st) -> bool:
    """Whether a 3D case's PPE goes to BoomerAMG (``linalg.auto_pc``), by its unknowns at the start."""
    import numpy as np

    from . import kinds
    from .linalg import auto_pc

    pc = case.solver.pc_type
    if pc == "auto":
        pc = auto_pc(int(np.count_nonzero(kinds.mask(st.kind, kinds.MOVING + kinds.SOLID + kinds.BUFFERS))),
                     case.dim)
    return case.dim == 3 and pc == "hypre"


def validate(req: Request) -> None:
    """Refuse a request that no case could run with, before the scene is built."""
    if req.nodes < 1 or req.ntasks_per_node < 1:
        raise JobError(f"--nodes {req.nodes} --ntasks-per-node {req.ntasks_per_node}: both must be >= 1")
    if req.launcher not in LAUNCHERS:
        raise JobError(f"--launcher {req.launcher!r}; allowed: {', '.join(LAUNCHERS)}")
    if seconds(req.time) < 600:
        raise JobError(f"--time {req.time}: under 10 minutes leaves no room for the checkpoint the job "
                       f"writes 5 minutes before its limit; allowed: --time >= 00:10:00")


def check(case, req: Request, est: Estimate) -> list[str]:
    """Refuse what this case cannot run with; return the warnings about what will not finish in one go."""
    limit = seconds(req.time)
    if est.particles < MIN_PARTICLES_PER_RANK * req.ranks:
        most = max(1, est.particles // MIN_PARTICLES_PER_RANK)
        raise JobError(f"{req.ranks} ranks for {est.particles} particles is under {MIN_PARTICLES_PER_RANK} "
                       f"particles per rank; allowed: nodes x ntasks-per-node <= {most}")
    warnings = []
    if est.wall_s > limit:
        warnings.append(f"the estimate is {hms(est.wall_s)} for {est.steps} steps, over the {req.time} "
                        f"asked: the job will checkpoint at its limit and requeue itself "
                        f"{math.ceil(est.wall_s / limit) - 1} time(s); more ranks or time avoid it")
    if req.mem_per_node_gb is not None and est.mem_per_node_bytes > 0.8 * req.mem_per_node_gb * 2**30:
        warnings.append(f"the estimate is {est.mem_per_node_bytes / 2**30:.1f} GiB per node, over 80 % of "
                        f"the {req.mem_per_node_gb:g} GiB asked: spread it over more nodes")
    return warnings


def _options_given(case, req: Request, name: str) -> str:
    """The optional ``pisph job`` arguments that shaped a script, for its header: the command rewrites it."""
    given = [("--partition", req.partition), ("--account", req.account),
             ("--mem-per-node", None if req.mem_per_node_gb is None else f"{req.mem_per_node_gb:g}"),
             ("--launcher", None if req.launcher == "srun" else req.launcher),
             ("--name", None if name == case.name else name)]
    return "".join(f" {flag} {shlex.quote(v)}" for flag, v in given if v is not None)


def render(case_path: str, case, req: Request, est: Estimate, overrides=(), name: str | None = None,
           quick: bool = False) -> str:
    name = name or case.name
    sets = " ".join(f"--set {shlex.quote(o)}" for o in overrides)
    out = f"runs/{name}"  # a case name is [A-Za-z0-9_.-]: no quoting needed
    extra = " ".join(filter(None, ["--quick" if quick else "", sets, f"--set \"output.dir='{out}'\""]))
    lines = ["#!/usr/bin/env bash", f"#SBATCH --job-name=pisph-{name}", f"#SBATCH --nodes={req.nodes}",
             f"#SBATCH --ntasks={req.ranks}", f"#SBATCH --ntasks-per-node={req.ntasks_per_node}",
             "#SBATCH --cpus-per-task=1", f"#SBATCH --time={req.time}"]
    if req.mem_per_node_gb is not None:
        lines.append(f"#SBATCH --mem={int(math.ceil(req.mem_per_node_gb))}G")
    if req.partition:
        lines.append(f"#SBATCH --partition={req.partition}")
    if req.account:
        lines.append(f"#SBATCH --account={req.account}")
    launch = ("srun --cpu-bind=cores" if req.launcher == "srun"
              else 'mpirun -n "$SLURM_NTASKS" --bind-to core')
    lines += ["#SBATCH --signal=B:USR1@300", "#SBATCH --requeue",
              f"# {case.description or case.name}",
              f"# Written by: pisph job {case_path} --nodes {req.nodes} --ntasks-per-node "
              f"{req.ntasks_per_node} --time {req.time}" + _options_given(case, req, name)
              + (" --quick" if quick else "")
              + (f" {sets}" if sets else ""),
              f"# Estimate: {est.particles} particles, {est.steps} steps, {hms(est.wall_s)} on "
              f"{req.ranks} ranks, {est.mem_per_node_bytes / 2**30:.1f} GiB per node.",
              f"# Submit from the project root: sbatch jobs/{name}.sbatch. Five minutes before the",
              "# limit SLURM signals this script (USR1), which passes it on: every rank finishes its step,",
              "# the checkpoint is written together, and the job requeues itself to continue from it.",
              "set -euo pipefail",
              "# module load python openmpi petsc hypre hdf5   # <- your site's modules go here",
              "export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}",
              "export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}",
              "export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}",
              "RESTART=()",
              f'if [ -f "{out}/checkpoints/latest" ]; then RESTART=(--restart latest); fi',
              "stopped=0",
              f'{launch} .venv/bin/pisph run {shlex.quote(case_path)} {extra} "${{RESTART[@]}}" &',
              "pid=$!",
              "trap 'kill -USR1 \"$pid\" 2>/dev/null; stopped=1' USR1",
              "status=0",
              'wait "$pid" || status=$?',
              'if [ "$stopped" = 1 ]; then  # the first wait returned on the signal: wait for the checkpoint',
              "  status=0",
              '  wait "$pid" || status=$?',
              '  [ "$status" = 0 ] && [ -n "${SLURM_JOB_ID:-}" ] && scontrol requeue "$SLURM_JOB_ID"',
              "fi",
              'exit "$status"']
    return "\n".join(lines) + "\n"
