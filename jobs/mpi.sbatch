#!/usr/bin/env bash
#SBATCH --job-name=pisph-mpi
#SBATCH --nodes=2
#SBATCH --ntasks=64
#SBATCH --cpus-per-task=1
#SBATCH --time=12:00:00
# One case on 64 MPI ranks (one core each), restarting from its newest checkpoint when there is one,
# on any rank count. Submit from the project root:
#   sbatch --export=ALL,CASE=cases/hydrostatic_3d.toml jobs/mpi.sbatch
# More ranks: sbatch --ntasks=128 --nodes=4 ... (the checkpoint does not care how many wrote it).
set -euo pipefail
# module load python openmpi petsc hypre hdf5   # <- your site's modules (petsc4py/mpi4py/h5py built on them)
: "${CASE:?set CASE=path/to/case.toml}"
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}
RESTART=()
name=$(basename "$CASE" .toml)
if [ -f "runs/$name/checkpoints/latest" ]; then RESTART=(--restart latest); fi
exec srun --cpu-bind=cores .venv/bin/pisph run "$CASE" "${RESTART[@]}" ${EXTRA_ARGS:-}
