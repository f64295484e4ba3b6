"""ParticleState: the struct of arrays every module works on.

Arrays hold the ``n_owned`` owned particles first and the ghosts (halo copies and periodic images)
after them. Physics loops write owned entries only; ``Domain.refresh`` fills the ghosts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: per-particle arrays, with (dtype, components): components "dim" means one column per axis
FIELDS = {
    "x": (np.float64, "dim"),
    "u": (np.float64, "dim"),
    "p": (np.float64, 1),
    "rho": (np.float64, 1),
    "mass": (np.float64, 1),
    "rho0": (np.float64, 1),
    "normal": (np.float64, "dim"),  # boundary normal into the fluid (zero for fluid)
    "kind": (np.int8, 1),
    "gid": (np.int64, 1),
    "parent_gid": (np.int64, 1),  # dummies: gid of the wall particle whose pressure they copy; else -1
}


@dataclass
class ParticleState:
    dim: int
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    rho: np.ndarray
    mass: np.ndarray
    rho0: np.ndarray
    normal: np.ndarray
    kind: np.ndarray
    gid: np.ndarray
    parent_gid: np.ndarray
    n_owned: int
    t: float = 0.0
    step: int = 0
    dt: float = 0.0
    extra: dict = field(default_factory=dict)  # scalars a module needs to carry through restarts
    # small arrays a module carries through restarts, the same on every rank (not per particle: they do
    # not migrate), e.g. where the erosion picked its TWPs up
    tables: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.x.shape[0]

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in FIELDS}

    def owned(self) -> dict[str, np.ndarray]:
        return {name: a[: self.n_owned] for name, a in self.arrays().items()}

    def resize(self, n_total: int) -> None:
        """Keep the owned particles, make room for ``n_total - n_owned`` ghosts (contents undefined)."""
        for name, a in self.arrays().items():
            shape = (n_total,) + a.shape[1:]
            b = np.empty(shape, dtype=a.dtype)
            b[: self.n_owned] = a[: self.n_owned]
            setattr(self, name, b)

    def edit_owned(self, keep: np.ndarray, added: dict[str, np.ndarray]) -> None:
        """Owned particles become ``owned[keep]`` followed by ``added`` (every field); the ghosts are
        dropped, so a ``Domain.setup`` must follow."""
        for name, a in self.owned().items():
            setattr(self, name, np.concatenate([a[keep], added[name].astype(a.dtype, copy=False)]))
        self.n_owned = self.x.shape[0]

    def in_gid_order(self, which: np.ndarray) -> np.ndarray:
        """Indices of the owned particles where ``which`` (owned-sized mask) holds, in global-id order.
        Each list rebuild sorts the particles in memory (by cell, ``ISPHStep._sort_owned``), so an index
        names a particle until the next step only; in gid order the same particle keeps its place."""
        idx = np.flatnonzero(which)
        return idx[np.argsort(self.gid[idx], kind="stable")]

    def permute_owned(self, order: np.ndarray) -> None:
        """Owned particle k becomes owned[order[k]], in every field; the ghosts are left stale, so a
        ``Domain.setup`` must follow."""
        n = self.n_owned
        for a in self.arrays().values():
            a[:n] = a[:n][order]

    def without_particles(self) -> ParticleState:
        """The same time, step, extras and tables with no particle: what ranks other than the one that built
        a scene start from (``decomposition.build_on_root``)."""
        arrays = {k: v[:0].copy() for k, v in self.arrays().items()}
        return ParticleState(dim=self.dim, n_owned=0, t=self.t, step=self.step, dt=self.dt,
                             extra=dict(self.extra), tables={k: v.copy() for k, v in self.tables.items()},
                             **arrays)

    def copy(self) -> ParticleState:
        arrays = {k: v.copy() for k, v in self.arrays().items()}
        return ParticleState(dim=self.dim, n_owned=self.n_owned, t=self.t, step=self.step, dt=self.dt,
                             extra=dict(self.extra), tables={k: v.copy() for k, v in self.tables.items()},
                             **arrays)

    def check(self) -> None:
        n = self.n
        for name, (dtype, comp) in FIELDS.items():
            a = getattr(self, name)
            want = (n, self.dim) if comp == "dim" else (n,)
            if a.shape != want or a.dtype != dtype:
                raise ValueError(f"state field {name}: shape {a.shape} {a.dtype}, "
                                 f"expected {want} {np.dtype(dtype)}")


def new_state(dim: int, x: np.ndarray, kind: np.ndarray, mass: np.ndarray, rho0: np.ndarray,
              normal: np.ndarray | None = None, parent_gid: np.ndarray | None = None,
              u: np.ndarray | None = None, p: np.ndarray | None = None) -> ParticleState:
    n = x.shape[0]
    z = lambda *s: np.zeros((n,) + s)  # noqa: E731
    st = ParticleState(
        dim=dim,
        x=np.ascontiguousarray(x, dtype=np.float64),
        u=z(dim) if u is None else np.ascontiguousarray(u, dtype=np.float64),
        p=z() if p is None else np.ascontiguousarray(p, dtype=np.float64),
        rho=np.asarray(rho0, dtype=np.float64).copy(),
        mass=np.asarray(mass, dtype=np.float64).copy(),
        rho0=np.asarray(rho0, dtype=np.float64).copy(),
        normal=z(dim) if normal is None else np.ascontiguousarray(normal, dtype=np.float64),
        kind=np.asarray(kind, dtype=np.int8).copy(),
        gid=np.arange(n, dtype=np.int64),
        parent_gid=np.full(n, -1, np.int64) if parent_gid is None else np.asarray(parent_gid, np.int64),
        n_owned=n,
    )
    st.check()
    return st
