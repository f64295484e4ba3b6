"""The MPI suite: run under ``mpirun -n 2`` (and ``-n 3``) by ``make test``; skipped on one rank."""

from pathlib import Path

import pytest

from decomposition.comm import world

COMM, MPI_COMM = world()
HERE = Path(__file__).parent


def pytest_collection_modifyitems(config, items):
    # the hook sees the whole session's items: mark only this folder's
    if MPI_COMM is None:
        skip = pytest.mark.skip(reason="needs mpirun -n 2 or more (make test runs it)")
        for item in items:
            if HERE in Path(item.fspath).parents:
                item.add_marker(skip)
