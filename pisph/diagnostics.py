"""Blow-up guards and conserved-quantity diagnostics."""

from __future__ import annotations

import numpy as np

from .integrate import all_finite


class SimulationError(RuntimeError):
    """A run that cannot continue: the message says what, where and when."""


def _ids(st, idx, limit=8) -> str:
    g = st.gid[idx[:limit]]
    more = f" (+{idx.size - limit} more)" if idx.size > limit else ""
    return ", ".join(str(int(v)) for v in g) + more


def raise_on_any_rank(domain, message: str | None, error: type[Exception] = SimulationError) -> None:
    """Raise ``error`` on every rank if any rank found a problem (a rank raising alone would leave the
    others waiting in the next exchange); the message is the first rank's that has one."""
    if domain.size == 1:
        if message:
            raise error(message)
        return
    if domain.allreduce(int(message is not None), "max"):  # the messages travel only on failure
        raise error(next(m for m in domain.allgather(message) if m))


def check_finite(st, rows: np.ndarray, domain) -> None:
    message = None
    if all_finite(rows, st.x, st.u, st.p):  # one pass; numpy below only to name what went wrong
        raise_on_any_rank(domain, None)
        return
    for name in ("x", "u", "p"):
        a = getattr(st, name)[rows]
        bad = ~np.isfinite(a) if a.ndim == 1 else ~np.all(np.isfinite(a), axis=1)
        if np.any(bad):
            idx = rows[np.flatnonzero(bad)]
            message = f"non-finite {name} at step {st.step}, t = {st.t:.6g} s, particle ids {_ids(st, idx)}"
            break
    raise_on_any_rank(domain, message)


def check_inside(st, domain, margin: float) -> None:
    idx = domain.outside(st.x[: st.n_owned], margin)
    message = None
    if idx.size:
        x = st.x[idx[0]]
        message = (f"{idx.size} particle(s) left the domain at step {st.step}, t = {st.t:.6g} s: "
                   f"ids {_ids(st, idx)}; first at x = {np.array2string(x, precision=4)}, "
                   f"domain {domain.lo} .. {domain.hi}")
    raise_on_any_rank(domain, message)


def kinetic_energy(st, rows) -> float:
    return float(0.5 * np.sum(st.mass[rows] * np.sum(st.u[rows] ** 2, axis=1)))
