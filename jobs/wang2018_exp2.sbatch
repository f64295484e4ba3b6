#!/usr/bin/env bash
#SBATCH --job-name=pisph-wang2018_exp2
#SBATCH --nodes=2
#SBATCH --ntasks=64
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --mem=64G
#SBATCH --signal=B:USR1@300
#SBATCH --requeue
# Wang et al. 2018 exp. 2: D = 0.6 m pile, h = 0.3 m, u* = 0.0156 m/s, dx = 0.02 m
# Written by: pisph job cases/wang2018_exp2.toml --nodes 2 --ntasks-per-node 32 --time 04:00:00 --mem-per-node 64
# Estimate: 1384032 particles, 1052 steps, 00:19:45 on 64 ranks, 12.7 GiB per node.
# Submit from the project root: sbatch jobs/wang2018_exp2.sbatch. Five minutes before the
# limit SLURM signals this script (USR1), which passes it on: every rank finishes its step,
# the checkpoint is written together, and the job requeues itself to continue from it.
set -euo pipefail
# module load python openmpi petsc hypre hdf5   # <- your site's modules go here
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
if [ -f "runs/wang2018_exp2/checkpoints/latest" ]; then RESTART=(--restart latest); fi
stopped=0
srun --cpu-bind=cores .venv/bin/pisph run cases/wang2018_exp2.toml --set "output.dir='runs/wang2018_exp2'" "${RESTART[@]}" &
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
