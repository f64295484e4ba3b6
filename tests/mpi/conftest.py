"""The MPI suite: run under ``mpirun -n 2`` (and ``-n 3``) by ``make test``; skipped on one rank."""

import pytest

from decomposition.comm import world

COMM, MPI_COMM = world()


def pytest_collection_modifyitems(config, items):
    if MPI_COMM is None:
        skip = pytest.mark.skip(reason="needs mpirun -n 2 or more (make test runs it)")
        for item in items:
            item.add_marker(skip)
