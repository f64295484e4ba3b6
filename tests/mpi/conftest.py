"""The MPI suite: run under ``mpirun -n 2`` (and ``-n 3``) by ``make test``; skipped on one rank."""

from pathlib import Path

import pytest

from decomposition.comm import world

COMM, MPI_COMM = world()
HERE = Path(__file__).parent


def pytest_configure(config):
    # one pytest per rank: separate base temporary directories, or the ranks race to clean each other's
    if MPI_COMM is not None and not config.option.basetemp:
        import tempfile

        config.option.basetemp = str(Path(tempfile.gettempdir()) / f"pisph-mpitest-rank{MPI_COMM.rank}")


def pytest_collection_modifyitems(config, items):
    # the hook sees the whole session's items: mark only this folder's
    if MPI_COMM is None:
        skip = pytest.mark.skip(reason="needs mpirun -n 2 or more (make test runs it)")
        for item in items:
            if HERE in Path(item.fspath).parents:
                item.add_marker(skip)
