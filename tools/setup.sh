#!/usr/bin/env bash
# Set up pisph: the MPI/PETSc/HDF5 stack (Debian packages, or whatever the site provides) and a venv.
# Idempotent: a second run only re-checks. On an HPC login node with site modules loaded (mpi4py,
# petsc4py with hypre, h5py) apt is skipped and the venv sees the site packages.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-}
DEBIAN_PETSC=/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real

stack_imports() {  # $1: python
  PETSC_DIR=${PETSC_DIR:-$( [ -d $DEBIAN_PETSC ] && echo $DEBIAN_PETSC )} "$1" - <<'PYEOF' 2>/dev/null
import mpi4py, h5py, numpy
from petsc4py import PETSc
PETSc.PC().create().setType("hypre")
PYEOF
}

if [ -z "$PY" ]; then
  if command -v module >/dev/null 2>&1 && stack_imports python3; then PY=$(command -v python3); else PY=/usr/bin/python3; fi
fi

if ! { [ -x "$PY" ] && stack_imports "$PY"; }; then
  if command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing the Debian MPI/PETSc/HDF5 stack (apt)"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq --no-install-recommends python3-petsc4py python3-mpi4py python3-h5py-mpi \
      openmpi-bin python3-venv python3-dev python3-matplotlib >/dev/null
    PY=/usr/bin/python3
  else
    echo "setup: no apt-get and the MPI/PETSc stack does not import with $PY." >&2
    echo "       Load your site's mpi4py, petsc4py (with hypre) and h5py modules, then run: PYTHON=\$(which python3) make setup" >&2
    exit 1
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv --system-site-packages "$VENV"
fi
NUMPY_VERSION=$("$PY" -c 'import numpy; print(numpy.__version__)')
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# Debian's petsc4py finds PETSc only through PETSC_DIR; set it for every venv process, not in the package.
if [ -d "$DEBIAN_PETSC" ] && [ -z "${PETSC_DIR:-}" ]; then
  echo "import os; os.environ.setdefault('PETSC_DIR', '$DEBIAN_PETSC')" > "$SITE/pisph_petsc_dir.pth"
fi
STAMP="$VENV/.pisph-setup"
WANT="numpy==$NUMPY_VERSION numba meshio pytest ruff hypothesis matplotlib"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  # numpy pinned to the system's: Debian's petsc4py and h5py are compiled against it.
  "$VENV/bin/pip" install -q --disable-pip-version-check $WANT
  "$VENV/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  echo "$WANT" > "$STAMP"
fi
"$VENV/bin/python" - <<'PYEOF'
from petsc4py import PETSc
PETSc.PC().create().setType("hypre")
import numba, h5py, meshio, mpi4py  # noqa: F401
import pisph, decomposition  # noqa: F401
print(f"setup: ok (numba {numba.__version__}, PETSc {'.'.join(map(str, PETSc.Sys.getVersion()))} with hypre, h5py {h5py.__version__})")
PYEOF
