"""Particle packing before t = 0: a few pure Fickian shifting sweeps (no velocity, no time) that even out
the water particles where a cut lattice meets a curved wall. Walls and buffers stay put; at and next to
the free surface nothing moves (``pisph.shifting``'s ``freeze_surface``), so the water level does not
move."""

from __future__ import annotations

import numpy as np

from .. import kinds, neighbours, operators, shifting
from ..kernel import factors
from ..scheme import lattice_sum

#: each sweep moves a particle by at most shifting.MAX_SHIFT dx; gaps and overlaps of a cut lattice are
#: under a spacing, so this many sweeps close them with room to spare
SWEEPS = 40


def pack(st, dx: float, h: float, threshold: float, sweeps: int = SWEEPS,
         near: np.ndarray | None = None) -> float:
    """Move the fluid particles of ``st`` (owned = all, before the run) to a more even distribution;
    returns the largest displacement, in dx. ``near`` (a mask, default everything): only its fluid
    particles move; their neighbours are sought among the particles in its bounding box widened by 2h and
    the most the sweeps can move a particle (``sweeps * shifting.MAX_SHIFT`` dx), not in the whole scene."""
    dim = st.dim
    wfac, dwfac = factors(dim, h)
    near = np.ones(st.n, np.bool_) if near is None else near
    rows = np.flatnonzero((st.kind == kinds.FLUID) & near)
    if rows.size == 0:
        return 0.0
    reach = 2.0 * h + sweeps * shifting.MAX_SHIFT * dx
    cand = np.flatnonzero(~kinds.mask(st.kind, kinds.ASLEEP) & _within(st.x, near, reach))
    x0 = st.x[rows].copy()
    ones = np.ones_like(st.x)
    rho_full = st.rho0 * lattice_sum(dim, h / dx)
    for _ in range(sweeps):
        nl = neighbours.build(st.x, rows, cand, 2.0 * h)
        rho, sig = np.zeros(st.n), np.zeros(st.n)
        operators.density_rate(st.x, st.u, st.mass, st.rho, st.rho0, st.kind, rows, nl.offsets, nl.indices, h,
                               wfac, dwfac, rho, sig)
        st.rho[rows] = rho[rows]
        fs = np.zeros(st.n, np.bool_)
        fs[rows] = rho[rows] < threshold * rho_full[rows]
        dr = np.zeros_like(st.x)
        du = np.zeros_like(st.x)
        # D = min(A h |u| dt, MAX_DIFFUSION h^2) with |u| dt = h sqrt(dim) >> h: the cap, Lind's A = 0.5
        shifting._shift(st.x, ones, st.mass, st.rho, fs, rows, nl.offsets, nl.indices, h, wfac, dwfac, dx,
                        1.0, h, True, True, dr, du)
        st.x[rows] += dr[rows]
    st.rho[:] = st.rho0
    return float(np.linalg.norm(st.x[rows] - x0, axis=1).max(initial=0.0) / dx)


def _within(x: np.ndarray, near: np.ndarray, reach: float) -> np.ndarray:
    """The particles inside the bounding box of ``near``'s widened by ``reach`` on every side."""
    lo, hi = x[near].min(axis=0) - reach, x[near].max(axis=0) + reach
    return np.all((x >= lo) & (x <= hi), axis=1)
