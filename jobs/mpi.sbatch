#!/usr/bin/env bash
#SBATCH --job-name=pisph-mpi
#SBATCH --nodes=2
#SBATCH --ntasks=64
#SBATCH --cpus-per-task=1
#SBATCH --time=12:00:00
#SBATCH --signal=B:USR1@300
#SBATCH --requeue
# One case on 64 MPI ranks (one core each), restarting from its newest checkpoint when there is one,
# on any rank count. Submit from the project root:
#   sbatch --export=ALL,CASE=cases/hydrostatic_3d.toml jobs/mpi.sbatch
# More ranks: sbatch --ntasks=128 --nodes=4 ... (the checkpoint does not care how many wrote it).
# Five minutes before the time limit SLURM signals this script (USR1), which passes it to the ranks: they
# finish the step, checkpoint together and exit 0; the job then requeues itself and continues from there.
set -euo pipefail
# module load python openmpi petsc hypre hdf5   # <- your site's modules (petsc4py/mpi4py/h5py built on them)
: "${CASE:?set CASE=path/to/case.toml}"
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
name=$(basename "$CASE" .toml)
if [ -f "runs/$name/checkpoints/latest" ]; then RESTART=(--restart latest); fi
stopped=0
srun --cpu-bind=cores .venv/bin/pisph run "$CASE" "${RESTART[@]}" ${EXTRA_ARGS:-} &
pid=$!
trap 'kill -USR1 "$pid" 2>/dev/null; stopped=1' USR1
status=0
wait "$pid" || status=$?
if [ "$stopped" = 1 ]; then  # the first wait returned on the signal: wait for the checkpoint and exit
  status=0
  wait "$pid" || status=$?
  [ "$status" = 0 ] && [ -n "${SLURM_JOB_ID:-}" ] && scontrol requeue "$SLURM_JOB_ID"
fi
exit "$status"
