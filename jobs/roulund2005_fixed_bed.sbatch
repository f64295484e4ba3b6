#!/usr/bin/env bash
#SBATCH --job-name=pisph-roulund2005_fixed_bed
#SBATCH --nodes=2
#SBATCH --ntasks=64
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --mem=64G
#SBATCH --signal=B:USR1@300
#SBATCH --requeue
# Roulund et al. 2005 fixed bed: D = 0.536 m cylinder, h = 0.54 m, U = 0.326 m/s, dx = 0.02 m
# Written by: pisph job cases/roulund2005_fixed_bed.toml --nodes 2 --ntasks-per-node 32 --time 02:00:00 --mem-per-node 64
# Estimate: 1110030 particles, 2103 steps, 00:31:40 on 64 ranks, 12.4 GiB per node.
# Submit from the project root: sbatch jobs/roulund2005_fixed_bed.sbatch. Five minutes before the
# limit SLURM signals this script (USR1), which passes it on: every rank finishes its step,
# the checkpoint is written together, and the job requeues itself to continue from it.
set -euo pipefail
# module load python openmpi petsc hypre hdf5   # <- your site's modules go here
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
if [ -f "runs/roulund2005_fixed_bed/checkpoints/latest" ]; then RESTART=(--restart latest); fi
stopped=0
srun --cpu-bind=cores .venv/bin/pisph run cases/roulund2005_fixed_bed.toml --set "output.dir='runs/roulund2005_fixed_bed'" "${RESTART[@]}" &
pid=$!
trap 'kill -USR1 "$pid" 2>/dev/null; stopped=1' USR1
status=0
wait "$pid" || status=$?
if [ "$stopped" = 1 ]; then  # the first wait returned on the signal: wait for the checkpoint
  status=0
  wait "$pid" || status=$?
  [ "$status" = 0 ] && [ -n "${SLURM_JOB_ID:-}" ] && scontrol requeue "$SLURM_JOB_ID"
fi
exit "$status"
