"""Command line: ``pisph run | check | info | export | post | job``.

Exit codes: 0 success, 2 bad input (case file, run directory), 3 the run stopped on a guard.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from . import kinds
from .case import CaseError, load_case


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pisph", description="Incompressible SPH with sediment erosion. "
                                "PETSc options for the pressure solver go through as -ppe_<option> <value>.")
    sub = p.add_subparsers(dest="command", required=True)
    for name, hlp in (("run", "run a case"), ("check", "validate a case and print a summary")):
        s = sub.add_parser(name, help=hlp)
        s.add_argument("case", help="TOML case file")
        s.add_argument("--quick", action="store_true", help="apply the case's [quick] overrides (coarse)")
        s.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a case key (repeatable)")
        if name == "run":
            s.add_argument("--overwrite", action="store_true", help="replace pisph's outputs in output.dir")
            s.add_argument("--restart", metavar="latest|CHECKPOINT", help="continue from a checkpoint")
            s.add_argument("--max-steps", type=int, default=None)
            s.add_argument("--quiet", action="store_true")
            s.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
            s.add_argument("--log-all-ranks", action="store_true", help="one log file per MPI rank")
    info = sub.add_parser("info", help="what a run directory holds: case, snapshots, checkpoints, progress")
    info.add_argument("run_dir")
    exp = sub.add_parser("export", help="convert a run's snapshots (VTU point clouds with a .pvd index)")
    exp.add_argument("run_dir")
    exp.add_argument("--vtu", action="store_true", required=True, help="VTU via meshio, into RUN/vtu/")
    exp.add_argument("--overwrite", action="store_true", help="replace an earlier export")
    post = sub.add_parser("post", help="measurements of a flume run into RUN/post/: gauges, C_p, bed shear "
                          "map, vorticity slices (PNG, CSV, summary.json)")
    post.add_argument("run_dir")
    post.add_argument("--from", dest="t_from", type=float, default=None, metavar="T",
                      help="start of the time averages, s (default: half of t_end)")
    post.add_argument("--bed-times", type=_times, default=None, metavar="T1,T2,...",
                      help="times of the bed-elevation maps of a scour run, s (default: a quarter, half, "
                      "three quarters and the end of the run; each the nearest output)")
    post.add_argument("--slice-heights", type=_heights, default=None, metavar="Z1,Z2,...",
                      help="heights above the bed of the vorticity and streamline slices, m (default: "
                      "0.25 m, or mid-depth in water up to 0.3 m deep, and one spacing)")
    job = sub.add_parser("job", help="write a SLURM batch script for a case, its resources checked against "
                         "an estimate of its memory and run time")
    job.add_argument("case", help="TOML case file")
    job.add_argument("--nodes", type=int, required=True)
    job.add_argument("--ntasks-per-node", type=int, required=True, help="MPI ranks per node (one core each)")
    job.add_argument("--time", required=True, metavar="HH:MM:SS", help="SLURM time limit (or D-HH:MM:SS)")
    job.add_argument("--partition")
    job.add_argument("--account")
    job.add_argument("--mem-per-node", type=float, metavar="GB", help="memory to ask for per node")
    job.add_argument("--launcher", default="srun", help="srun (default) or mpirun")
    job.add_argument("--quick", action="store_true", help="apply the case's [quick] overrides")
    job.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override a case key (repeatable); the script passes it on")
    job.add_argument("--name", help="job and run name (default: the case's); the script is jobs/NAME.sbatch")
    job.add_argument("--output", help="where to write the script (default: jobs/NAME.sbatch; - for stdout)")
    job.add_argument("--overwrite", action="store_true", help="replace an existing script")
    return p


def _job(args) -> int:
    from pathlib import Path

    from .io.atomic import atomic_write_text
    from .jobs import JobError, Request, check, estimate, render, validate

    try:
        case = load_case(args.case, quick=args.quick, overrides=args.set)
        req = Request(args.nodes, args.ntasks_per_node, args.time, args.partition, args.account,
                      args.launcher, args.mem_per_node)
        validate(req)
        est = estimate(case, req)
        warnings = check(case, req, est)
    except (CaseError, JobError) as e:
        print(f"pisph: error: {e}", file=sys.stderr)
        return 2
    name = args.name or case.name
    text = render(args.case, case, req, est, args.set, name, args.quick)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        path = Path(args.output or f"jobs/{name}.sbatch")
        if path.exists() and not args.overwrite:
            print(f"pisph: error: {path} exists; --overwrite replaces it", file=sys.stderr)
            return 2
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
        print(f"pisph: wrote {path}: {est.particles} particles, about {est.steps} steps; submit with "
              f"sbatch {path}")
    for w in warnings:
        print(f"pisph: warning: {w}", file=sys.stderr)
    return 0


def _comma_floats(text: str, what: str, unit: str, positive: bool) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what} in {unit} separated by commas, "
                                         f"got {text!r}") from None
    if not values or any(not math.isfinite(v) or v < 0 or (positive and v == 0) for v in values):
        raise argparse.ArgumentTypeError(f"{what} must be finite and {'> 0' if positive else '>= 0'}, "
                                         f"got {text!r}")
    return values


def _times(text: str) -> list[float]:
    return _comma_floats(text, "times", "s", positive=False)


def _heights(text: str) -> list[float]:
    return _comma_floats(text, "heights", "m", positive=True)


#: the scour summary's headline, as the table ``pisph post`` prints: (key, label, format)
SCOUR_TABLE = (("max_scour_m", "max scour depth (3 x 3 mean)", "{:.3f} m"),
               ("max_scour_cell_m", "deepest cell", "{:.3f} m"),
               ("time_to_90pct_s", "time to 90 % of the max", "{:.2f} s"),
               ("net_eroded_volume_m3", "eroded volume (net of deposits)", "{:.4f} m^3"),
               ("max_deposit_m", "highest deposit", "{:.3f} m"),
               ("particle_steps_per_s", "particle-steps per second", "{:.3g}"),
               ("ppe_share", "PPE share of the step", "{:.0%}"))


def _post(args) -> int:
    import json

    from .post.flume import report

    try:
        summary = report(args.run_dir, args.t_from, args.bed_times, args.slice_heights)
    except (FileNotFoundError, ValueError, CaseError) as e:
        _say(f"pisph: error: {e}", file=sys.stderr)
        return 2
    summary.pop("flume", None)
    if "max_scour_m" in summary:
        rows = [(label, fmt.format(summary[k])) for k, label, fmt in SCOUR_TABLE if k in summary]
        if "table1" in summary:
            t1 = summary["table1"]
            rows.append((f"Table 1 exp. {t1['experiment']}: measured / paper's ISPH",
                         f"{t1['measured_m']:.3f} / {t1['paper_isph_m']:.3f} m "
                         f"(pisph {t1['pisph_vs_measured']:+.0%})"))
        width = max(len(r[0]) for r in rows)
        _say("\n".join(f"  {label:<{width}}  {value}" for label, value in rows))
    else:
        _say(json.dumps(summary, indent=2))
    _say(f"pisph: report in {args.run_dir}/post/ (summary.json, *.csv, *.png)")
    return 0


def summary(case) -> str:
    from .geometry import build_scene
    from .geometry.scenes import BYTES_PER_PARTICLE
    from .timestep import next_dt

    scene = build_scene(case, pack=False)
    st = scene.state
    lines = [f"case {case.name} ({case.path}): {case.dim}D {case.geometry.type}",
             f"  dx = {case.discretisation.dx:g} m, h = {case.h:g} m ({case.discretisation.h_factor:g} dx)"]
    for k, name in kinds.NAMES.items():
        c = int((st.kind == k).sum())
        if c:
            lines.append(f"  {name:10s} {c:10d}")
    lines.append(f"  {'total':10s} {st.n:10d}")
    mem = st.n * BYTES_PER_PARTICLE[case.dim] / 2**20
    lines.append(f"  estimated memory {mem:.1f} MiB")
    import numpy as np

    vel = max(case.time.velocity_scale, float(np.abs(st.u).max(initial=0)))
    acc = float(np.linalg.norm(np.asarray(case.physics.gravity) + np.asarray(case.physics.body_force)))
    dt = next_dt(case.time, case.discretisation.dx, case.h, vel, case.physics.nu, acc, 0.0, acc)
    lines.append(f"  estimated dt {dt:.3e} s (start), about {case.time.t_end / dt:.0f} steps to "
                 f"t_end = {case.time.t_end:g} s (more once the flow speeds up)")
    lines.append(f"  PPE source {case.scheme.ppe_source}, free surface {case.scheme.free_surface} "
                 f"< {case.scheme.free_surface_threshold:g}, turbulence {case.physics.turbulence}")
    lines.append(f"  output every {case.output.every:g} s to {case.output.dir}")
    from . import neighbours
    from .scheme import list_cell

    span = neighbours.key_span(scene.lo, scene.hi, list_cell(case.h, case.discretisation.dx))
    problem = neighbours.key_overflow(span, int(st.gid.max(initial=0)))
    if problem:
        raise CaseError(f"{case.path}: the domain is too large for one run at discretisation.dx = "
                        f"{case.discretisation.dx:g}: {problem}")
    return "\n".join(lines)


def _say(*args, **kw) -> None:
    """Print on rank 0 only: under mpirun every rank runs this same code."""
    from decomposition.comm import process_rank

    if process_rank() == 0:
        print(*args, **kw)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from .linalg import split_petsc_args

    argv, petsc_opts = split_petsc_args(argv)
    args = _parser().parse_args(argv)
    if args.command == "export":
        from .io.export import export_vtu

        try:
            files = export_vtu(args.run_dir, overwrite=args.overwrite)
        except (FileNotFoundError, FileExistsError) as e:
            _say(f"pisph: error: {e}", file=sys.stderr)
            return 2
        _say(f"pisph: {len(files)} VTU files in {files[0].parent}/ (open particles.pvd for the time series)")
        return 0
    if args.command == "post":
        return _post(args)
    if args.command == "job":
        return _job(args)
    if args.command == "info":
        from .io.info import run_info

        try:
            _say(run_info(args.run_dir))
        except FileNotFoundError as e:
            _say(f"pisph: error: {e}", file=sys.stderr)
            return 2
        return 0
    try:
        case = load_case(args.case, quick=args.quick, overrides=args.set)
    except CaseError as e:
        _say(f"pisph: error: {e}", file=sys.stderr)
        return 2
    if args.command == "check":
        try:
            _say(summary(case))
        except CaseError as e:
            _say(f"pisph: error: {e}", file=sys.stderr)
            return 2
        return 0
    from .io.checkpoint import CheckpointError
    from .io.rundir import RunDirError
    from .runner import RunFailed, Simulation

    try:
        sim = Simulation(case, overwrite=args.overwrite, restart=args.restart, petsc_options=petsc_opts,
                         quiet=args.quiet, log_level=args.log_level, log_all_ranks=args.log_all_ranks)
    except (RunDirError, CheckpointError, CaseError) as e:
        _say(f"pisph: error: {e}", file=sys.stderr)
        return 2
    try:
        res = sim.run(max_steps=args.max_steps)
    except RunFailed as e:
        _say(f"pisph: run failed: {e}", file=sys.stderr)
        return 3
    if res.stopped_by:
        _say(f"pisph: stopped by signal {res.stopped_by} after {res.steps} steps, t = {res.state.t:.6g} s; "
             f"continue with: pisph run {args.case} --restart latest", file=sys.stderr)
        return 0
    if not args.quiet:
        _say(f"\npisph: done, {res.steps} steps in {res.wall_s:.1f} s. Output in {res.run_dir}/:\n"
              f"  particles.xdmf   open in ParaView (File > Open, choose 'Xdmf3ReaderS'), then Apply\n"
              f"  snapshots/*.h5   one HDF5 file per output time (h5py, h5dump)\n"
              f"  run.log          the run log; case.toml the resolved case; checkpoints/ for --restart")
        if case.sediment is not None:
            _say(f"  scour.csv        scour depth (max, front, rear, sides), eroded volume at each output\n"
                 f"  bed/*.h5         the bed elevation map at each output\n"
                 f"  pisph post {res.run_dir}   for the scour plots, the bed maps and the 3D bed (post/),\n"
                 f"                   and the flow round the pile over the moving bed (post/flow/)")
    return 0


def entry() -> int:
    """The console script: ``main`` with an MPI-wide stop on an unexpected error (a traceback, then
    every rank ends, instead of the others hanging in their next exchange)."""
    try:
        return main()
    except BrokenPipeError:  # `pisph check CASE | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception:
        import traceback

        from decomposition.comm import abort

        traceback.print_exc()
        sys.stderr.flush()
        abort(1)
        raise


if __name__ == "__main__":
    sys.exit(entry())
