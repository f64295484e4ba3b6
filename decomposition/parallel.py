"""The MPI domain: weighted recursive coordinate bisection, migration and ghost halos over mpi4py.

Imported only when ``comm.world()`` found more than one rank. Every rank starts from the same global
particle set, or rank 0 alone holds it (a scene or a checkpoint, ``domain.build_on_root``), and each rank
takes its share at the first ``setup``; from then on a particle belongs to the rank whose RCB box holds
it. A ghost is a copy of a particle of some rank
(periodic images included, possibly of the rank's own particles) that lies within ``halo`` of this
rank's box. All traffic is packed float64 buffers, one message per neighbouring rank and exchange
(integer fields up to 2^53 travel exactly).
"""

from __future__ import annotations

import logging
import time

import numpy as np
from mpi4py import MPI
from mpi4py.util import dtlib

from .domain import Domain
from .halo import extent, halo_sends, image_shifts
from .rcb import box_extents, box_histograms

log = logging.getLogger("pisph")

_OPS = {"sum": MPI.SUM, "min": MPI.MIN, "max": MPI.MAX}
_BINS = 256  # histogram bins per refinement pass of a cut
_PASSES = 3  # cut resolution: box extent / 256^3
#: pisph sends no other point-to-point messages, and PETSc and MPI-IO work on communicators of their own;
#: successive exchanges between two ranks match in order, as MPI does not let messages overtake
_HALO_TAG = 7


class ParallelDomain(Domain):
    """``weight(state)`` gives each owned particle's cost (fluid more than dummies, dormant ~0)."""

    def __init__(self, lo, hi, periodic, halo: float, comm, weight=None, rebalance_threshold: float = 1.1,
                 rebalance_every: int = 50):
        super().__init__(lo, hi, periodic, halo, comm)
        self.mpi_comm = comm
        self.weight = weight or (lambda st: np.ones(st.n_owned))
        self.rebalance_threshold = float(rebalance_threshold)
        self.rebalance_every = int(rebalance_every)
        self.tree = None
        self.timings = {"halo": 0.0, "migration": 0.0}
        self._step_checked = 0
        self._send_idx = np.empty(0, np.int64)
        self._send_shift = np.empty((0, self.lo.size))
        self._send_counts = np.zeros(self.size, np.int64)
        self._recv_counts = np.zeros(self.size, np.int64)

    # -- reductions ---------------------------------------------------------------------------------
    def allreduce(self, value, op="sum"):
        return self.mpi_comm.allreduce(value, _OPS[op])

    def exscan(self, value: int) -> int:
        v = self.mpi_comm.exscan(value)
        return 0 if v is None else v  # MPI leaves rank 0's exscan undefined

    def allgather(self, value) -> list:
        return self.mpi_comm.allgather(value)

    def allreduce_array(self, a: np.ndarray, op="sum") -> np.ndarray:
        out = np.empty_like(np.asarray(a, float))
        self.mpi_comm.Allreduce(np.ascontiguousarray(a, float), out, _OPS[op])
        return out

    # -- set-up: distribute, rebalance, migrate, halo -------------------------------------------
    def setup(self, state, migrate: bool = True) -> None:
        """Wrap, (re)partition when due, migrate and rebuild the ghosts. ``migrate`` False (a rebuild
        inside a step, while per-particle work arrays are live) keeps every particle where it is; the
        halo follows the owned particles' actual extent, so it stays complete either way."""
        t0 = time.perf_counter()
        if migrate:  # a wrapped particle left unmigrated would stretch this rank's extent, and halo
            self.wrap(state.x[: state.n_owned])
        if self.tree is None:
            self.wrap(state.x[: state.n_owned])
            self._take_share(state)
            self.tree = self._bisect(state)
            migrate = True
        elif migrate and state.step - self._step_checked >= self.rebalance_every:
            self._step_checked = state.step
            self._maybe_rebalance(state)
        if migrate:
            self._migrate(state)
        t1 = time.perf_counter()
        self.timings["migration"] += t1 - t0
        self._build_halo(state)
        state.resize(state.n_owned + int(self._recv_counts.sum()))
        self.refresh(state, state.arrays().keys())
        self.timings["halo"] += time.perf_counter() - t1

    def loads(self, state) -> np.ndarray:
        return np.asarray(self.allgather(float(np.sum(self.weight(state)))))

    def counts(self, state) -> np.ndarray:
        return np.asarray(self.allgather(int(state.n_owned)))

    def _take_share(self, state) -> None:
        """Keep the r-th contiguous slice of the global state as a start. Either every rank holds that state,
        or rank 0 alone does (a scene or a checkpoint, ``build_on_root``) and sends each rank its slice, one
        ``Scatterv`` per field: the same slices either way, so the run does not depend on which."""
        held = np.asarray(self.allgather(int(state.n_owned)))
        n = int(held[0])
        if np.any(held[1:] != 0) and np.any(held != n):
            raise RuntimeError(f"ranks start from different particle sets ({held.tolist()} particles): every "
                               "rank must hold the same global state, or rank 0 alone")
        bounds = [n * r // self.size for r in range(self.size + 1)]
        a, b = bounds[self.rank], bounds[self.rank + 1]
        if np.all(held == n):
            for name, arr in state.arrays().items():
                setattr(state, name, arr[a:b].copy())
        else:
            counts = np.diff(bounds)
            for name, arr in state.arrays().items():
                row = int(np.prod(arr.shape[1:], dtype=np.int64))
                mine = np.empty((b - a,) + arr.shape[1:], arr.dtype)
                send = [np.ascontiguousarray(arr), counts * row, np.asarray(bounds[:-1]) * row,
                        dtlib.from_numpy_dtype(arr.dtype)] if self.rank == 0 else None
                self.mpi_comm.Scatterv(send, mine, root=0)
                setattr(state, name, mine)
        state.n_owned = b - a

    def _maybe_rebalance(self, state) -> None:
        loads = self.loads(state)
        before = float(loads.max() / max(loads.mean(), 1e-300))
        if before <= self.rebalance_threshold:
            return
        self.tree = self._bisect(state)
        self._migrate(state)
        loads = self.loads(state)
        after = float(loads.max() / max(loads.mean(), 1e-300))
        if self.rank == 0:
            log.info("rebalanced at step %d: load imbalance (max/mean) %.3f -> %.3f", state.step, before,
                     after)

    def _bisect(self, state) -> dict:
        """Weighted RCB: split the ranks of each box in two halves along the box's longest axis, at the
        coordinate below which the left half's share of the weight lies (histogram refinement, one
        allreduce per pass and tree level for all boxes of the level)."""
        n = state.n_owned
        x = state.x[:n]
        w = np.asarray(self.weight(state), float)
        nodes = [_node(0, self.size)]
        assign = np.zeros(n, np.int64)
        level = [0]
        while level:
            split = [k for k in level if nodes[k]["r1"] - nodes[k]["r0"] > 1]
            if not split:
                break
            sid = np.full(len(nodes), -1, np.int64)
            sid[split] = np.arange(len(split))
            box = sid[assign]  # each particle's box among those split at this level, -1 for none
            ext_lo, ext_hi = box_extents(x, box, len(split))
            ext_lo = self.allreduce_array(ext_lo, "min")
            ext_hi = self.allreduce_array(ext_hi, "max")
            span = ext_hi - ext_lo
            axes = np.argmax(np.where(np.isfinite(span), span, -1.0), axis=1)
            cuts = self._cuts(x, w, box, axes, ext_lo, ext_hi, [nodes[k] for k in split])
            kids = np.empty((len(split), 2), np.int64)
            for s, k in enumerate(split):
                nd = nodes[k]
                half = nd["r0"] + (nd["r1"] - nd["r0"]) // 2
                kids[s] = len(nodes), len(nodes) + 1
                nodes += [_node(nd["r0"], half), _node(half, nd["r1"])]
                nd.update(axis=int(axes[s]), cut=float(cuts[s]), kids=(int(kids[s, 0]), int(kids[s, 1])))
            moving = np.flatnonzero(box >= 0)
            b = box[moving]
            assign[moving] = np.where(x[moving, axes[b]] < cuts[b], kids[b, 0], kids[b, 1])
            level = kids.ravel().tolist()
        return self._tree_arrays(nodes)

    def _cuts(self, x, w, box, axes, ext_lo, ext_hi, split_nodes) -> np.ndarray:
        """Each box's cut: its weight histogram along its axis, refined ``_PASSES`` times round the bin
        where the left half's share falls (``rcb.box_histograms``, one pass over the particles each)."""
        rows = np.arange(len(split_nodes))
        lo, hi = ext_lo[rows, axes].copy(), ext_hi[rows, axes].copy()
        frac = np.array([((nd["r1"] - nd["r0"]) // 2) / (nd["r1"] - nd["r0"]) for nd in split_nodes])
        below = np.zeros(rows.size)  # weight of the box below the current bracket
        total = None
        for _ in range(_PASSES):
            hist = self.allreduce_array(box_histograms(x, w, box, axes, lo, hi, _BINS), "sum")
            if total is None:
                total = hist.sum(axis=1)
            for s in range(rows.size):
                cum = below[s] + np.cumsum(hist[s])
                b = min(int(np.searchsorted(cum, frac[s] * total[s])), _BINS - 1)
                width = (hi[s] - lo[s]) / _BINS
                below[s] = cum[b] - hist[s, b]
                lo[s], hi[s] = lo[s] + b * width, lo[s] + (b + 1) * width
        return 0.5 * (lo + hi)

    def _tree_arrays(self, nodes) -> dict:
        return {"axis": np.array([nd["axis"] for nd in nodes], np.int64),
                "cut": np.array([nd["cut"] for nd in nodes]),
                "left": np.array([nd["kids"][0] for nd in nodes], np.int64),
                "right": np.array([nd["kids"][1] for nd in nodes], np.int64),
                "rank": np.array([nd["r0"] for nd in nodes], np.int64)}

    def owner(self, x: np.ndarray) -> np.ndarray:
        """The rank whose box holds each point."""
        t = self.tree
        node = np.zeros(x.shape[0], np.int64)
        while True:
            inner = np.flatnonzero(t["left"][node] >= 0)
            if inner.size == 0:
                return t["rank"][node]
            k = node[inner]
            right = x[inner, t["axis"][k]] >= t["cut"][k]
            node[inner] = np.where(right, t["right"][k], t["left"][k])

    # -- exchanges ------------------------------------------------------------------------------
    def _exchange(self, buf: np.ndarray, send_counts: np.ndarray, recv_counts: np.ndarray) -> np.ndarray:
        """The rows of ``buf`` (grouped by destination, ``send_counts`` each) to their ranks, and this rank's
        rows from theirs, grouped by source rank: what ``Alltoallv`` does, but as messages to and from the
        ranks that have something to exchange only, so that its cost follows the number of neighbours in
        the bisection, not the number of ranks, as a collective's may."""
        ncomp = buf.shape[1] if buf.ndim == 2 else 1
        recv = np.empty((int(recv_counts.sum()), ncomp))
        if ncomp == 0:
            return recv
        send = np.ascontiguousarray(buf, np.float64).reshape(-1, ncomp)
        s_off = np.concatenate([[0], np.cumsum(send_counts)])
        r_off = np.concatenate([[0], np.cumsum(recv_counts)])
        comm = self.mpi_comm
        reqs = [comm.Irecv(recv[r_off[r]:r_off[r + 1]], source=int(r), tag=_HALO_TAG)
                for r in np.flatnonzero(recv_counts)]
        reqs += [comm.Isend(send[s_off[r]:s_off[r + 1]], dest=int(r), tag=_HALO_TAG)
                 for r in np.flatnonzero(send_counts)]
        MPI.Request.Waitall(reqs)
        return recv

    def _counts_to(self, dest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        send = np.bincount(dest, minlength=self.size).astype(np.int64)
        recv = np.empty(self.size, np.int64)
        self.mpi_comm.Alltoall(send, recv)
        return send, recv

    def _migrate(self, state) -> None:
        """Owned particles outside this rank's box go to their box's rank, with every field."""
        n = state.n_owned
        dest = self.owner(state.x[:n])
        leave = dest != self.rank
        if not self.allreduce(int(np.count_nonzero(leave))):
            return
        go = np.flatnonzero(leave)
        go = go[np.argsort(dest[go], kind="stable")]
        send, recv = self._counts_to(dest[go])
        names = list(state.arrays())
        packed = np.hstack([_as_columns(getattr(state, nm)[go]) for nm in names])
        got = self._exchange(packed, send, recv)
        stay = np.flatnonzero(~leave)
        col = 0
        for nm in names:
            a = getattr(state, nm)
            width = _width(a)
            incoming = got[:, col:col + width].reshape((got.shape[0],) + a.shape[1:]).astype(a.dtype)
            setattr(state, nm, np.concatenate([a[stay], incoming]))
            col += width
        state.n_owned = stay.size + got.shape[0]

    def _build_halo(self, state) -> None:
        n, dim = state.n_owned, state.dim
        x = state.x[:n]
        mine = np.concatenate(extent(x))  # inf and -inf on an empty rank: it gets no ghosts
        ext = np.empty((self.size, 2 * dim))
        self.mpi_comm.Allgather(mine, ext)
        dest, self._send_idx, self._send_shift = halo_sends(
            x, ext[:, :dim] - self.halo, ext[:, dim:] + self.halo, self.rank,
            image_shifts(self.periodic, self.hi - self.lo))
        self._send_counts, self._recv_counts = self._counts_to(dest)

    def refresh(self, state, names) -> None:
        t0 = time.perf_counter()
        n = state.n_owned
        names = list(names)
        arrays = [getattr(state, nm) for nm in names]
        cols = []
        for nm, a in zip(names, arrays, strict=True):
            c = _as_columns(a[self._send_idx])
            if nm == "x":
                c = c + self._send_shift
            cols.append(c)
        got = self._exchange(np.hstack(cols) if cols else np.empty((0, 0)), self._send_counts,
                              self._recv_counts)
        col = 0
        for a in arrays:
            width = _width(a)
            a[n:] = got[:, col:col + width].reshape((got.shape[0],) + a.shape[1:])
            col += width
        self.timings["halo"] += time.perf_counter() - t0

    def refresh_array(self, a: np.ndarray, n_owned: int) -> None:
        t0 = time.perf_counter()
        got = self._exchange(_as_columns(a[self._send_idx]), self._send_counts, self._recv_counts)
        a[n_owned:] = got.reshape((got.shape[0],) + a.shape[1:])
        self.timings["halo"] += time.perf_counter() - t0

    @property
    def n_ghost(self) -> int:
        return int(self._recv_counts.sum())


def _node(r0: int, r1: int) -> dict:
    """A box of the bisection tree holding ranks r0 .. r1 - 1; ``axis``/``cut``/``kids`` once split."""
    return {"r0": r0, "r1": r1, "axis": -1, "cut": 0.0, "kids": (-1, -1)}


def _width(a: np.ndarray) -> int:
    return int(np.prod(a.shape[1:], dtype=np.int64)) if a.ndim > 1 else 1


def _as_columns(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, np.float64).reshape(a.shape[0], _width(a))
