"""What one rank's share of the domain decomposition costs against the number of ranks, without MPI:

- the ghost selection at a list rebuild (``decomposition.halo.halo_sends``), with the selection that
  tested every rank (before 2026-12-22) beside it. The ranks' boxes are a g x g x g grid of a 3D tank
  (P = g^3 ranks, what the bisection makes of a cube), and the rank measured is the one in the middle,
  with 50 000 particles on a jittered lattice and a halo of 2.65 dx (the kernel's 2.4 dx and the Verlet
  skin). Its neighbours' extents overlap its own by a tenth of a spacing, as unmigrated particles stretch
  them. Both selections must give the same ghosts.
- the weighted bisection (``ParallelDomain._bisect``, at the start of a run and at each rebalance) of
  50 000 particles spread over the whole tank (a rank's first share), its reductions replaced by copies
  (``LocalComm``): the Python and numba work of one rank, which is what grows with the rank count.

Times are the best of ``--repeat``.

    .venv/bin/python benchmarks/many_ranks.py [--ranks 8,27,64,125,216] [--bisection-ranks 16,64,256,1024]
                                              [--particles 50000] [--quick]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"


def every_rank(x, box_lo, box_hi, rank, periodic, length):
    """The selection as it was: every periodic image against every rank's box, with numpy."""
    dests, idx, shifts = [], [], []
    per_axis = [(0.0, -1.0, 1.0) if periodic[ax] else (0.0,) for ax in range(x.shape[1])]
    for combo in itertools.product(*per_axis):
        s = np.asarray(combo) * length
        for r in range(box_lo.shape[0]):
            if r == rank and not np.any(s != 0):
                continue
            hit = np.flatnonzero(np.all((x + s > box_lo[r]) & (x + s < box_hi[r]), axis=1))
            dests.append(np.full(hit.size, r, np.int64))
            idx.append(hit)
            shifts.append(np.broadcast_to(s, (hit.size, x.shape[1])))
    dest = np.concatenate(dests)
    order = np.argsort(dest, kind="stable")
    return dest[order], np.concatenate(idx)[order], np.concatenate(shifts)[order]


def scene(g: int, particles: int, rng):
    """The middle rank's particles and every rank's halo box, in a unit cube cut into g^3 boxes."""
    side = 1.0 / g
    per_axis = max(2, round(particles ** (1 / 3)))
    dx = side / per_axis
    cells = np.array(list(itertools.product(range(g), repeat=3)), float)
    lo, hi = cells * side - 0.1 * dx, (cells + 1) * side + 0.1 * dx
    me = int(np.ravel_multi_index((g // 2,) * 3, (g,) * 3))
    grid = (np.array(list(itertools.product(range(per_axis), repeat=3))) + 0.5) * dx
    x = lo[me] + 0.1 * dx + grid + rng.uniform(-0.05, 0.05, grid.shape) * dx
    halo = 2.65 * dx
    return x, lo - halo, hi + halo, me


def measure(g: int, particles: int, repeat: int, rng) -> dict:
    from decomposition.halo import halo_sends, image_shifts

    x, lo, hi, me = scene(g, particles, rng)
    periodic, length = np.zeros(3, bool), np.ones(3)
    shifts = image_shifts(periodic, length)
    halo_sends(x[:10], lo, hi, me, shifts)  # numba's compilation stays out of the figures
    times = {"every_rank": [], "neighbours_only": []}
    for _ in range(repeat):
        t0 = time.perf_counter()
        old = every_rank(x, lo, hi, me, periodic, length)
        t1 = time.perf_counter()
        new = halo_sends(x, lo, hi, me, shifts)
        t2 = time.perf_counter()
        times["every_rank"].append(t1 - t0)
        times["neighbours_only"].append(t2 - t1)
    same = all(np.array_equal(a, b) for a, b in zip(old, new, strict=True))
    return {"ranks": g**3, "particles": int(x.shape[0]), "ghosts_sent": int(new[0].size),
            "destinations": int(np.unique(new[0]).size), "same_ghosts": same,
            **{f"{k}_s": min(v) for k, v in times.items()}}


class LocalComm:
    """A communicator of ``size`` ranks whose reductions return this rank's own values."""

    def __init__(self, size: int):
        self.size, self.rank = size, 0

    def Allreduce(self, a, out, op):  # noqa: N802 (mpi4py's name)
        out[...] = a

    def allreduce(self, value, op=None):
        return value

    def allgather(self, value):
        return [value] * self.size


def bisection(ranks: int, particles: int, repeat: int) -> dict:
    from decomposition.parallel import ParallelDomain
    from pisph import kinds
    from pisph.state import new_state

    x = np.random.default_rng(1).random((particles, 3))
    n = particles
    st = new_state(3, x, np.full(n, kinds.FLUID, np.int8), np.ones(n), np.full(n, 1e3))
    dom = ParallelDomain(np.zeros(3), np.ones(3), np.zeros(3, bool), 0.05, LocalComm(ranks))
    dom._bisect(st)  # numba's compilation stays out of the figures
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        tree = dom._bisect(st)
        times.append(time.perf_counter() - t0)
    return {"ranks": ranks, "particles": particles, "leaves": int(np.count_nonzero(tree["left"] < 0)),
            "bisection_s": min(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", default="8,27,64,125,216", help="cubes g^3, comma-separated")
    ap.add_argument("--bisection-ranks", default="16,64,256,1024", help="comma-separated")
    ap.add_argument("--particles", type=int, default=50_000, help="owned by the rank measured")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="8 and 27 ranks, 5 000 particles, one repeat")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    if a.quick:
        a.ranks, a.bisection_ranks, a.particles, a.repeat = "8,27", "4,16", 5000, 1
    rng = np.random.default_rng(0)
    results = []
    for p in (int(v) for v in a.ranks.split(",")):
        g = round(p ** (1 / 3))
        if g**3 != p or g < 2:
            raise SystemExit(f"--ranks: {p} is not a cube of at least 8 (8, 27, 64, 125, 216, ...)")
        r = measure(g, a.particles, a.repeat, rng)
        results.append(r)
        print(f"{r['ranks']:4d} ranks: {r['particles']} particles, {r['ghosts_sent']} ghosts to "
              f"{r['destinations']} ranks; every rank {1e3 * r['every_rank_s']:.1f} ms, neighbours only "
              f"{1e3 * r['neighbours_only_s']:.2f} ms, same ghosts: {r['same_ghosts']}")
    cuts = []
    for p in (int(v) for v in a.bisection_ranks.split(",")):
        r = bisection(p, a.particles, a.repeat)
        cuts.append(r)
        print(f"{r['ranks']:4d} ranks: bisection of {r['particles']} particles "
              f"{1e3 * r['bisection_s']:.1f} ms")
    a.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": os.uname().nodename, "date": time.strftime("%Y-%m-%d %H:%M:%S"), "quick": a.quick,
            "command": f"benchmarks/many_ranks.py --ranks {a.ranks} --bisection-ranks {a.bisection_ranks} "
                       f"--particles {a.particles}"}
    (a.out / "many_ranks.json").write_text(json.dumps({"meta": meta, "halo_selection": results,
                                                       "bisection": cuts}, indent=2))
    plot(results, cuts, a.out / "many_ranks.png")


def plot(results, cuts, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["ranks"] for r in results]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax.loglog(n, [1e3 * r["every_rank_s"] for r in results], "o-", label="every rank (before)")
    ax.loglog(n, [1e3 * r["neighbours_only_s"] for r in results], "s-", label="neighbours only")
    ax.set_xlabel("ranks")
    ax.set_ylabel("ghost selection per rebuild, ms")
    ax.set_title(f"one rank's {results[0]['particles']} particles", fontsize=9)
    ax.legend(fontsize=8)
    bx.loglog([r["ranks"] for r in cuts], [1e3 * r["bisection_s"] for r in cuts], "s-")
    bx.set_xlabel("ranks")
    bx.set_ylabel("bisection, one rank's work, ms")
    bx.set_title(f"{cuts[0]['particles']} particles spread over the tank", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
