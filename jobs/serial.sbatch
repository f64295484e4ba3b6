#!/usr/bin/env bash
#SBATCH --job-name=pisph
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=16
#SBATCH --time=04:00:00
# One case, one task, numba threads on the task's cores. Submit from the project root:
#   sbatch --export=ALL,CASE=cases/dam_break_2d.toml jobs/serial.sbatch
set -euo pipefail
# module load python petsc hypre hdf5   # <- your site's modules, if any
: "${CASE:?set CASE=path/to/case.toml}"
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
name=$(basename "$CASE" .toml)
if [ -f "runs/$name/checkpoints/latest" ]; then RESTART=(--restart latest); fi
exec .venv/bin/pisph run "$CASE" "${RESTART[@]}" ${EXTRA_ARGS:-}
