"""Parallel HDF5: snapshots written collectively (h5py 'mpio', each rank at its exscan offset) read back
in serial and equal the serial run's snapshots, particle by particle (by global id)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from pisph.case import load_case
from pisph.io.snapshots import read_snapshot
from pisph.runner import Simulation

from .conftest import MPI_COMM


def run(out: Path, parallel: bool) -> Path:
    case = load_case("cases/dam_break_2d.toml", quick=True,
                     overrides=[f"output.dir={str(out)!r}", "solver.rtol=1e-12", "solver.atol=1e-14",
                                "output.every=0.01", "output.log_every=1000"])
    sim = Simulation(case, overwrite=True, quiet=True, parallel=parallel)
    sim.run(max_steps=12)
    return sim.run_dir


def test_parallel_snapshots_match_serial(tmp_path):
    assert h5py.get_config().mpi, "Debian's h5py picks its MPI build under mpirun"
    tmp = Path(MPI_COMM.bcast(str(tmp_path), root=0))
    par = run(tmp / "par", parallel=True)
    ser = run(tmp / "ser", parallel=False) if MPI_COMM.rank == 0 else None
    MPI_COMM.Barrier()
    if MPI_COMM.rank != 0:
        return
    snaps = sorted((par / "snapshots").glob("snap_*.h5"))
    assert len(snaps) >= 3 and (par / "particles.xdmf").is_file()
    for p_file in snaps:
        a, b = read_snapshot(p_file), read_snapshot(ser / "snapshots" / p_file.name)
        assert a["step"] == b["step"] and a["t"] == b["t"]
        oa, ob = np.argsort(a["gid"]), np.argsort(b["gid"])
        np.testing.assert_array_equal(a["gid"][oa], b["gid"][ob])
        np.testing.assert_array_equal(a["kind"][oa], b["kind"][ob])
        for k in ("x", "u", "p", "rho"):
            scale = np.abs(b[k]).max()
            assert np.abs(a[k][oa] - b[k][ob]).max() <= 1e-6 * scale, (p_file.name, k)
    # the index lists the same times and particle counts as the serial run's
    assert (par / "particles.xdmf").read_text().replace(str(par), "") == \
        (ser / "particles.xdmf").read_text().replace(str(ser), "")
