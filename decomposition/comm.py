"""mpi4py wrapper with a serial fallback: the only place that imports mpi4py."""

from __future__ import annotations

import os


class SerialComm:
    rank = 0
    size = 1

    def allreduce(self, value, op="sum"):
        return value

    def exscan(self, value):
        return 0

    def barrier(self):
        pass

    def bcast(self, value, root=0):
        return value


def process_rank() -> int:
    """This process's rank from the launcher's environment (no MPI initialisation needed): 0 when not
    under mpirun. For messages that only rank 0 should print."""
    for k in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if k in os.environ:
            return int(os.environ[k])
    return 0


def world():
    """COMM_WORLD when launched by mpirun with more than one rank, else a SerialComm."""
    launched = any(k in os.environ for k in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"))
    if not launched:
        return SerialComm(), None
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    if comm.size == 1:
        return SerialComm(), None
    return comm, comm


def abort(code: int = 1) -> None:
    """End every rank of the job: an exception on one rank would otherwise leave the others waiting in
    their next collective call until the job's time limit."""
    _, mpi = world()
    if mpi is not None:
        mpi.Abort(code)
