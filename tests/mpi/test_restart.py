"""Checkpoints written on one rank count restart on another and continue the same run (issue "MPI
domain decomposition", item 6): 2 -> 1, 3 -> 1, 1 -> 2, 1 -> 3, and 2 -> 3 on a sub-communicator.
Agreement after the restart as in test_rank_independence (relative 1e-6, solver at rtol 1e-12)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pisph.case import load_case
from pisph.runner import Simulation

from .conftest import MPI_COMM
from .test_rank_independence import by_gid, owned

K = 10  # steps before and after the checkpoint


def simulation(out: Path, restart=None, parallel=True, mpi_comm=None) -> Simulation:
    case = load_case("cases/dam_break_2d.toml", quick=True,
                     overrides=[f"output.dir={str(out)!r}", "solver.rtol=1e-12", "solver.atol=1e-14"])
    if restart is not None:
        out.mkdir(parents=True, exist_ok=True)
    return Simulation(case, overwrite=True, quiet=True, write_output=False, restart=restart,
                      parallel=parallel, mpi_comm=mpi_comm)


def advance(sim, steps=K):
    for _ in range(steps):
        sim.stepper.step(sim.state)


def assert_close(a: dict, b: dict):
    np.testing.assert_array_equal(a["gid"], b["gid"])
    for k in ("x", "u", "p", "rho"):
        scale = np.abs(b[k]).max()
        assert np.abs(a[k] - b[k]).max() <= 1e-6 * scale, k


@pytest.fixture
def tmp(tmp_path):
    return Path(MPI_COMM.bcast(str(tmp_path), root=0))


def test_distributed_checkpoint_restarts_serially(tmp):
    a = simulation(tmp / "a")
    advance(a)
    ckpt = a.checkpoint()
    advance(a)
    want = by_gid(MPI_COMM.allgather(owned(a)))
    b = simulation(tmp / f"serial{MPI_COMM.rank}", restart=str(ckpt), parallel=False)
    assert b.state.step == K and b.state.n_owned == want["gid"].size
    advance(b)
    assert_close(by_gid([owned(b)]), want)


def test_distributed_checkpoint_keeps_the_tables(tmp):
    """``st.tables`` (the same on every rank; the erosion's pick-up memory) written by rank 0 of the
    collective file read back whole on a serial restart, on every rank."""
    a = simulation(tmp / "tables")
    advance(a, 2)
    a.state.tables["ids"] = np.arange(7, dtype=np.int64) * 3
    a.state.tables["where"] = np.linspace(0.0, 1.0, 14).reshape(7, 2)
    ckpt = a.checkpoint()
    b = simulation(tmp / f"tables_serial{MPI_COMM.rank}", restart=str(ckpt), parallel=False)
    assert sorted(b.state.tables) == ["ids", "where"]
    np.testing.assert_array_equal(b.state.tables["ids"], a.state.tables["ids"])
    np.testing.assert_array_equal(b.state.tables["where"], a.state.tables["where"])


def test_tables_that_differ_between_ranks_are_refused(tmp):
    a = simulation(tmp / "tables_differ")
    a.state.tables["ids"] = np.arange(3 + MPI_COMM.rank, dtype=np.int64)
    with pytest.raises(ValueError, match="differ between ranks"):
        a.checkpoint()


def test_serial_checkpoint_restarts_distributed(tmp):
    ckpt, want = None, None
    if MPI_COMM.rank == 0:
        s = simulation(tmp / "serial", parallel=False)
        advance(s)
        ckpt = str(s.checkpoint())
        advance(s)
        want = by_gid([owned(s)])
    ckpt, want = MPI_COMM.bcast((ckpt, want), root=0)
    b = simulation(tmp / "b", restart=ckpt)
    advance(b)
    assert_close(by_gid(MPI_COMM.allgather(owned(b))), want)


@pytest.mark.skipif(MPI_COMM is None or MPI_COMM.size != 3, reason="2 -> 3 ranks needs mpirun -n 3")
def test_two_rank_checkpoint_restarts_on_three(tmp):
    sub = MPI_COMM.Split(0 if MPI_COMM.rank < 2 else 1, MPI_COMM.rank)
    ckpt, want = None, None
    if MPI_COMM.rank < 2:
        a = simulation(tmp / "two", mpi_comm=sub)
        assert a.domain.size == 2
        advance(a)
        ckpt = str(a.checkpoint())
        advance(a)
        parts = sub.gather(owned(a), root=0)
        if sub.rank == 0:
            want = by_gid(parts)
    sub.Free()
    ckpt, want = MPI_COMM.bcast((ckpt, want), root=0)
    b = simulation(tmp / "three", restart=ckpt)
    assert b.domain.size == 3
    advance(b)
    assert_close(by_gid(MPI_COMM.allgather(owned(b))), want)


def test_only_rank_zero_reads_the_checkpoint(tmp, monkeypatch):
    """A distributed restart reads the file once, on rank 0, which sends the shares (64 ranks reading the
    whole file each would move 64 times its size through the file system); the run still continues as
    the uninterrupted one."""
    import pisph.runner

    a = simulation(tmp / "once")
    advance(a)
    ckpt = a.checkpoint()
    advance(a)
    want = by_gid(MPI_COMM.allgather(owned(a)))
    reads = []
    read = pisph.runner.read_checkpoint

    def counted(src):
        reads.append(src)
        return read(src)

    monkeypatch.setattr(pisph.runner, "read_checkpoint", counted)
    b = simulation(tmp / "once_again", restart=str(ckpt))
    assert len(reads) == (1 if MPI_COMM.rank == 0 else 0)
    assert b.state.step == K and MPI_COMM.allreduce(b.state.n_owned) == want["gid"].size
    advance(b)
    assert_close(by_gid(MPI_COMM.allgather(owned(b))), want)
