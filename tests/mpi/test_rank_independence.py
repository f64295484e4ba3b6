"""Rank-count independence (issue "MPI domain decomposition"): a run on N ranks gives the particle
positions and pressures of the serial run of the same case after 50 steps, within a relative 1e-6.

Each rank runs the serial reference itself (``Simulation(parallel=False)``, the serial domain on
PETSc's COMM_SELF) next to the distributed run, and the distributed state is gathered by global id.
The neighbour lists are rank-independent (a global cell grid, neighbours in global-id order), so the
pair sums agree to round-off; what remains is the linear solver, run here at rtol 1e-12 so that its
stopping point does not dominate. Measured: 1e-13 (hydrostatic, dam break), 1e-11 (3D periodic).
"""

from __future__ import annotations

import numpy as np
import pytest

from pisph.case import load_case
from pisph.runner import Simulation

from .conftest import MPI_COMM

CASES = {
    "hydrostatic_2d": ("hydrostatic_2d", []),
    "dam_break_2d": ("dam_break_2d", []),
    # particles enter and leave: inlet columns turn fluid and are refilled, fluid turns outlet and is
    # deleted, with new global ids that must not depend on the split (t_end 0.3 s: 100 steps, three
    # inlet columns of the top layers cross x = 0)
    "flume_2d": ("flume_2d", []),
    # an erodible bed: interface particles turn TWP (with the water's velocity, so that a layer goes
    # every step and the relabelling crosses the rank boundary at each), the same ones on any rank count
    "erosion_2d": ("erosion_channel_2d", ['sediment.twp_velocity="interpolated"']),
    # and back: TWPs that settle (grains falling at 5 cm/s), on the same sites, one per column, on any
    # rank count (100 steps: a TWP settles once it has travelled a spacing)
    "deposition_2d": ("erosion_channel_2d", ['sediment.twp_velocity="interpolated"',
                                             "sediment.deposition=true", "sediment.settling_velocity=0.05"]),
    # a 3D vortex, periodic on all three axes; no shifting: with shifting the Taylor-Green lattice is
    # chaotic (a 1e-14 change grows to 1e-3 in 15 steps in serial too), which no rank split can match
    "periodic_3d": ("taylor_green_2d", ["case.dim=3", "physics.gravity=[0.0, 0.0, 0.0]",
                                        "discretisation.dx=0.0625", 'scheme.shifting="none"']),
}
STEPS = 50
FIELDS = ("x", "u", "p", "rho")
EXACT = ("kind", "parent_gid")  # erosion and relabelling: the same particles, the same parents


def run(name, extra, tmp, parallel):
    tag = "par" if parallel else f"ser{MPI_COMM.rank}"
    case = load_case(f"cases/{CASES[name][0]}.toml", quick=True,
                     overrides=[f"output.dir={tmp + '/' + tag!r}", "solver.rtol=1e-12", "solver.atol=1e-14",
                                *extra])
    sim = Simulation(case, overwrite=True, quiet=True, write_output=False, parallel=parallel)
    for _ in range(STEPS * (2 if name in ("flume_2d", "deposition_2d") else 1)):
        sim.stepper.step(sim.state)
    return sim


def owned(sim) -> dict:
    st = sim.state
    return {k: getattr(st, k)[: st.n_owned].copy() for k in ("gid", *FIELDS, *EXACT)}


def by_gid(parts: list[dict]) -> dict:
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.argsort(out["gid"], kind="stable")
    return {k: v[order] for k, v in out.items()}


@pytest.fixture
def shared_tmp(tmp_path):
    return MPI_COMM.bcast(str(tmp_path), root=0)


@pytest.mark.parametrize("name", list(CASES))
def test_same_result_on_any_rank_count(name, shared_tmp):
    _, extra = CASES[name]
    serial = by_gid([owned(run(name, extra, shared_tmp, parallel=False))])
    par = run(name, extra, shared_tmp, parallel=True)
    counts = MPI_COMM.allgather(par.state.n_owned)
    assert min(counts) > 0, f"a rank owns no particle: {counts}"
    dist = by_gid(MPI_COMM.allgather(owned(par)))
    np.testing.assert_array_equal(dist["gid"], serial["gid"])  # every particle once, none lost
    for k in EXACT:
        np.testing.assert_array_equal(dist[k], serial[k], err_msg=k)
    if name in ("erosion_2d", "deposition_2d"):
        eroded, deposited = par.state.extra["eroded"], par.state.extra.get("deposited", 0)
        assert eroded >= 40 and np.count_nonzero(dist["kind"] == 1) == eroded - deposited, eroded
        assert (deposited >= 10) == (name == "deposition_2d"), deposited
    lengths = par.domain.hi - par.domain.lo
    for k in FIELDS:
        diff = dist[k] - serial[k]
        if k == "x":  # a periodic wrap may fall on either side of a step
            per = par.domain.periodic
            diff[:, per] -= np.round(diff[:, per] / lengths[per]) * lengths[per]
        scale = np.abs(serial[k]).max()
        if k == "p":  # a pure-Neumann flow's pressure level is the pin's: compare with its range
            scale = max(scale, np.ptp(serial[k]))
        assert np.abs(diff).max() <= 1e-6 * scale, f"{k}: {np.abs(diff).max():.3e} of {scale:.3e}"


def test_dummies_whose_parent_is_on_another_rank(shared_tmp, monkeypatch):
    """A cut through the wall layers leaves some dummies on one rank and their parent wall particle on
    the next (corner dummies have diagonal parents): they must still take that parent's pressure. The
    load weight is bent so that the bisection cuts right beside the left wall."""
    import pisph.runner

    def near_left_wall(st):
        return np.exp(-st.x[: st.n_owned, 0] / 0.02)

    monkeypatch.setattr(pisph.runner.kinds, "load_weight", near_left_wall)
    serial = by_gid([owned(run("hydrostatic_2d", [], shared_tmp, parallel=False))])
    par = run("hydrostatic_2d", [], shared_tmp, parallel=True)
    step = par.stepper
    split = np.count_nonzero(step.parent[step.dummies] >= par.state.n_owned)
    assert MPI_COMM.allreduce(split) > 0, "no dummy has its parent on another rank: the test tests nothing"
    dist = by_gid(MPI_COMM.allgather(owned(par)))
    for k in FIELDS:
        scale = np.abs(serial[k]).max()
        assert np.abs(dist[k] - serial[k]).max() <= 1e-6 * scale, k
