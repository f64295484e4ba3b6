#!/bin/sh
# PySPH 1.0b2 in its own venv (../shared/PEERS.md), for benchmarks/peers/: idempotent.
set -e
VENV=${PEERS_VENV:-.peers-venv}
if "$VENV/bin/python" -c "import pysph" 2>/dev/null; then
    echo "PySPH is already in $VENV"
    exit 0
fi
# PySPH compiles its kernels with Cython at the first run of each example
command -v cc >/dev/null || { echo "benchmarks/peers/setup.sh: PySPH needs a C compiler (apt install build-essential)" >&2; exit 1; }
python3 -m venv "$VENV"
"$VENV/bin/pip" install --quiet --upgrade pip setuptools wheel
"$VENV/bin/pip" install --quiet pysph==1.0b2 matplotlib scipy
"$VENV/bin/python" -c "import pysph; print('PySPH', pysph.__version__, 'in $VENV')"
