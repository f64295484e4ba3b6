"""Halo and migration of decomposition.parallel on a random cloud, against the serial domain."""

from __future__ import annotations

import numpy as np

from decomposition.domain import Domain
from decomposition.parallel import ParallelDomain
from pisph import kinds
from pisph.neighbours import build
from pisph.state import new_state

from .conftest import MPI_COMM

LO, HI = np.zeros(3), np.array([1.0, 0.8, 0.6])
PERIODIC = np.array([True, False, True])
HALO = 0.13


def cloud(seed=3, n=3000):
    """The same random cloud on every rank, clustered so that the bisection has work to do."""
    rng = np.random.default_rng(seed)
    x = LO + (HI - LO) * rng.random((n, 3)) ** np.array([1.0, 2.0, 1.0])
    st = new_state(3, x, np.full(n, kinds.FLUID, np.int8), np.ones(n), np.full(n, 1000.0))
    st.u[:] = rng.normal(size=(n, 3))
    return st


def neighbour_sets(st, radius):
    """For each owned particle (by gid): the sorted (gid, rounded position) of its neighbours."""
    nl = build(st.x, np.arange(st.n_owned), np.arange(st.n), radius)
    out = {}
    for a in range(st.n_owned):
        js = nl.indices[nl.offsets[a]:nl.offsets[a + 1]]
        out[int(st.gid[a])] = sorted((int(st.gid[j]), *np.round(st.x[j], 9)) for j in js)
    return out


def split_as_serial(make, lo, hi, periodic):
    """The same cloud (``make()``) on the serial and the MPI domain: every owned particle of the MPI one
    has its serial neighbours within the halo. Returns (serial state, MPI state, MPI domain)."""
    serial = make()
    Domain(lo, hi, periodic, HALO).setup(serial)
    want = neighbour_sets(serial, HALO)
    par = make()
    dom = ParallelDomain(lo, hi, periodic, HALO, MPI_COMM)
    dom.setup(par)
    for g, nbrs in neighbour_sets(par, HALO).items():
        assert nbrs == want[g], f"rank {MPI_COMM.rank}: particle {g} has {len(nbrs)} neighbours, " \
                                f"serially {len(want[g])}"
    return serial, par, dom


def test_halo_gives_every_particle_its_serial_neighbours():
    serial, par, _ = split_as_serial(cloud, LO, HI, PERIODIC)
    # the ghosts carry every field: velocities equal the owners'
    n = serial.n_owned
    owner_u = {int(g): u for g, u in zip(serial.gid[:n], serial.u[:n], strict=True)}
    for g, u in zip(par.gid[par.n_owned:], par.u[par.n_owned:], strict=True):
        np.testing.assert_array_equal(u, owner_u[int(g)])


def test_ranks_far_apart_exchange_nothing():
    """A long channel cut into slabs along x: ranks two slabs apart send each other nothing (the halo
    talks to neighbours only), and every particle still has its serial neighbours. On 2 ranks the slabs
    touch, and only the neighbour sets are checked."""
    lo, hi, periodic = np.zeros(3), np.array([3.0, 0.2, 0.2]), np.zeros(3, bool)
    rng = np.random.default_rng(11)
    x = lo + (hi - lo) * rng.random((3000, 3))

    def long_cloud():
        return new_state(3, x.copy(), np.full(x.shape[0], kinds.FLUID, np.int8), np.ones(x.shape[0]),
                         np.full(x.shape[0], 1000.0))

    _, _, dom = split_as_serial(long_cloud, lo, hi, periodic)
    sends = np.array(MPI_COMM.allgather(dom._send_counts))
    if MPI_COMM.size >= 3:
        off_diagonal = sends[~np.eye(MPI_COMM.size, dtype=bool)]
        assert np.any(off_diagonal == 0) and np.any(off_diagonal > 0), sends


def test_migration_keeps_every_particle_once():
    st = cloud(seed=4)
    n_global = st.n_owned
    dom = ParallelDomain(LO, HI, PERIODIC, HALO, MPI_COMM)
    dom.setup(st)
    rng = np.random.default_rng(10 + MPI_COMM.rank)
    for _ in range(3):  # large moves: many particles change rank at each set-up
        st.x[: st.n_owned] += rng.normal(scale=0.15, size=(st.n_owned, 3))
        st.x[: st.n_owned, 1] = np.clip(st.x[: st.n_owned, 1], LO[1], HI[1])
        dom.setup(st)
        gids = np.concatenate(MPI_COMM.allgather(st.gid[: st.n_owned]))
        assert gids.size == n_global and np.unique(gids).size == n_global
        # each particle is owned where the bisection puts it
        np.testing.assert_array_equal(dom.owner(st.x[: st.n_owned]), MPI_COMM.rank)


def test_bisection_balances_the_weights():
    st = cloud(seed=5, n=6000)
    dom = ParallelDomain(LO, HI, PERIODIC, HALO, MPI_COMM)
    dom.setup(st)
    loads = dom.loads(st)
    # weighted median by histogram refinement to extent / 256^3: the split is exact to a few particles
    assert loads.max() / loads.mean() < 1.01, loads


def test_rebalances_when_the_load_drifts(caplog):
    st = cloud(seed=6, n=4000)
    dom = ParallelDomain(LO, HI, PERIODIC, HALO, MPI_COMM, rebalance_threshold=1.1, rebalance_every=10)
    dom.setup(st)
    # the flow piles everything into the lower third along x: the first rank's box gets it all
    st.x[: st.n_owned, 0] *= 0.3
    st.step = 5
    dom.setup(st)  # not yet due: ownership follows the old cuts
    before = dom.loads(st)
    assert before.max() / before.mean() > 1.5
    st.step = 10
    with caplog.at_level("INFO", logger="pisph"):
        dom.setup(st)
    after = dom.loads(st)
    assert after.max() / after.mean() < 1.01, after
    if MPI_COMM.rank == 0:
        assert any("rebalanced at step 10" in r.message for r in caplog.records)
