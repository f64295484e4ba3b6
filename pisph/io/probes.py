"""Point probes: Shepard-normalised SPH interpolation of velocity and pressure, logged to probes.csv."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numba import njit

from ..kinds import FLUID, TURBID
from .atomic import atomic_write_text

PROBES_CSV = "probes.csv"


@njit(cache=True)
def cubic_f(q):
    if q < 1.0:
        return 1.0 - 1.5 * q * q + 0.75 * q * q * q
    if q < 2.0:
        return 0.25 * (2.0 - q) ** 3
    return 0.0


@njit(cache=True)
def _interpolate(x, u, p, mass, rho, kind, n_owned, points, h, dim):
    m = points.shape[0]
    sigma = 10.0 / (7.0 * math.pi) if dim == 2 else 1.0 / math.pi
    norm = sigma / h**dim
    u_out = np.full((m, dim), np.nan)
    p_out = np.full(m, np.nan)
    wsum = np.zeros(m)
    acc = np.zeros(dim)
    for i in range(m):
        acc[:] = 0.0
        s = 0.0
        sp = 0.0
        for j in range(n_owned):
            if kind[j] != FLUID and kind[j] != TURBID:
                continue
            r2 = 0.0
            for d in range(dim):
                dx = points[i, d] - x[j, d]
                r2 += dx * dx
            if r2 >= 4.0 * h * h:
                continue
            w = norm * cubic_f(math.sqrt(r2) / h) * mass[j] / rho[j]
            s += w
            sp += w * p[j]
            for d in range(dim):
                acc[d] += w * u[j, d]
        wsum[i] = s
        if s > 0.0:
            for d in range(dim):
                u_out[i, d] = acc[d] / s
            p_out[i] = sp / s
    return u_out, p_out, wsum


def interpolate_probes(x, u, p, mass, rho, kind, n_owned, points, h, dim):
    """Return ``(u_probe (m, dim), p_probe (m,), shepard_sum (m,))``; NaN where no fluid lies within 2h.

    Only owned fluid/turbid particles count, so under MPI each rank's partial result combines as
    ``sum_r(where(s_r > 0, f_r, 0) * s_r) / sum_r(s_r)`` without double-counting ghosts.
    """
    if dim not in (2, 3):
        raise ValueError(f"probes support dim 2 or 3, not {dim}")
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    pts = f64(points).reshape(-1, dim)
    return _interpolate(f64(x), f64(u), f64(p), f64(mass), f64(rho),
                        np.ascontiguousarray(kind, dtype=np.int8), int(n_owned), pts, float(h), int(dim))


def header(n_probes: int, dim: int) -> str:
    cols = ["t", "step"]
    for k in range(n_probes):
        cols += [f"p{k}_u{c}" for c in "xyz"[:dim]] + [f"p{k}_p"]
    return ",".join(cols)


def fmt(v) -> str:
    return repr(float(v))  # shortest text that reads back to the same double


class ProbeWriter:
    """Appends one row per call to ``probes.csv``; an existing file with the same header is kept.

    ``resume_step``: when resuming, rows written after that step (by the run that crashed) are dropped.
    """

    def __init__(self, run_dir, points, dim: int, resume_step: int | None = None):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, dim)
        self.dim = dim
        self.path = Path(run_dir) / PROBES_CSV
        self.header = header(len(self.points), dim)
        self.open(resume_step)

    def open(self, resume_step: int | None) -> None:
        if self.path.exists():
            self.keep_existing(resume_step)
        else:
            self.path.write_text(self.preamble(), encoding="utf-8")
        self.file = open(self.path, "a", encoding="utf-8")

    def preamble(self) -> str:
        lines = [f"# probe {k}: " + " ".join(fmt(c) for c in pt) for k, pt in enumerate(self.points)]
        return "\n".join([*lines, self.header]) + "\n"

    def keep_existing(self, resume_step: int | None) -> None:
        lines = self.path.read_text(encoding="utf-8").splitlines()
        head = self.preamble().splitlines()
        if lines[: len(head)] != head:
            raise ValueError(f"{self.path} was written for other probes; remove it or start a fresh run")
        if resume_step is not None:
            rows = [ln for ln in lines[len(head):] if self.row_step(ln) is not None]
            rows = [ln for ln in rows if self.row_step(ln) <= resume_step]
            atomic_write_text(self.path, "\n".join([*head, *rows]) + "\n")

    def row_step(self, line: str) -> int | None:
        # a crash can leave a half-written last row: it has the wrong number of columns
        cols = line.split(",")
        if len(cols) != self.header.count(",") + 1:
            return None
        try:
            return int(cols[1])
        except ValueError:
            return None

    def write(self, t: float, step: int, u_probe, p_probe) -> None:
        u_probe = np.asarray(u_probe).reshape(-1, self.dim)
        vals = [fmt(t), str(int(step))]
        for uk, pk in zip(u_probe, np.asarray(p_probe).ravel(), strict=True):
            vals += [fmt(c) for c in uk] + [fmt(pk)]
        self.file.write(",".join(vals) + "\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


BALANCE_CSV = "balance.csv"
BALANCE_COLUMNS = ("stored", "inflow", "outflow", "backflow")


class BalanceWriter(ProbeWriter):
    """``balance.csv``: the open boundaries' particle counts at every output (fluid stored in the flume;
    entered, left and pushed back since t = 0), with the probes' resume rules."""

    def __init__(self, run_dir, resume_step: int | None = None):
        self.dim = 0
        self.points = np.zeros((0, 1))
        self.path = Path(run_dir) / BALANCE_CSV
        self.header = ",".join(("t", "step", *BALANCE_COLUMNS))
        self.open(resume_step)

    def preamble(self) -> str:
        return self.header + "\n"

    def write(self, t: float, step: int, counts: dict) -> None:  # noqa: D102 - one row of counts
        self.file.write(",".join([fmt(t), str(int(step)), *(str(int(counts[c])) for c in BALANCE_COLUMNS)])
                        + "\n")
        self.file.flush()
