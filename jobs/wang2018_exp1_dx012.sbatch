#!/usr/bin/env bash
#SBATCH --job-name=pisph-wang2018_exp1_dx012
#SBATCH --nodes=8
#SBATCH --ntasks=256
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=12:00:00
#SBATCH --mem=64G
#SBATCH --signal=B:USR1@300
#SBATCH --requeue
# Wang et al. 2018 exp. 1: D = 0.6 m pile, h = 0.3 m, u* = 0.0125 m/s, dx = 0.02 m
# Written by: pisph job cases/wang2018_exp1.toml --nodes 8 --ntasks-per-node 32 --time 12:00:00 --mem-per-node 64 --name wang2018_exp1_dx012 --set discretisation.dx=0.012
# Estimate: 5866188 particles, 1358 steps, 00:27:01 on 256 ranks, 15.3 GiB per node.
# Submit from the project root: sbatch jobs/wang2018_exp1_dx012.sbatch. Five minutes before the
# limit SLURM signals this script (USR1), which passes it on: every rank finishes its step,
# the checkpoint is written together, and the job requeues itself to continue from it.
set -euo pipefail
# module load python openmpi petsc hypre hdf5   # <- your site's modules go here
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
if [ -f "runs/wang2018_exp1_dx012/checkpoints/latest" ]; then RESTART=(--restart latest); fi
stopped=0
srun --cpu-bind=cores .venv/bin/pisph run cases/wang2018_exp1.toml --set discretisation.dx=0.012 --set "output.dir='runs/wang2018_exp1_dx012'" "${RESTART[@]}" &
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
