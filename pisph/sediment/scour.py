"""Scour measurement from the bed particles (issue 5 item 7): the bed elevation z_b on a regular grid of
cells of one spacing over the sediment (the top of the bed particles in each cell), the maximum scour
depth, the depth at the front, rear and both sides of the pile, and the eroded volume. Every rank bins
its owned particles; one max-reduction combines them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import kinds
from ..io.atomic import atomic_path
from ..io.probes import ProbeWriter, fmt

SCOUR_CSV = "scour.csv"
SCOUR_COLUMNS = ("max_depth", "max_cell", "front", "rear", "left", "right", "eroded", "deposited",
                 "net_volume", "map_volume", "turbid")
BED_DIR = "bed"


@dataclass
class BedGrid:
    origin: np.ndarray  # lower corner of the cells (dim - 1 horizontal axes)
    shape: tuple[int, ...]
    dx: float

    def centres(self) -> list[np.ndarray]:
        return [self.origin[d] + self.dx * (np.arange(self.shape[d]) + 0.5) for d in range(len(self.shape))]


def make_grid(st, case, domain) -> BedGrid:
    """Cells of side dx over the sediment's extent (the floor never erodes, so the extent holds through
    restarts), centred on the bed's lattice columns."""
    dx, dim = case.discretisation.dx, case.dim
    sed = kinds.mask(st.kind[: st.n_owned], kinds.SEDIMENT)
    xh = st.x[: st.n_owned][sed, : dim - 1]
    lo = domain.allreduce_array(xh.min(axis=0) if xh.size else np.full(dim - 1, np.inf), "min")
    hi = domain.allreduce_array(xh.max(axis=0) if xh.size else np.full(dim - 1, -np.inf), "max")
    origin = lo - 0.5 * dx
    shape = tuple(int(math.ceil((hi[d] - origin[d]) / dx + 1e-9)) for d in range(dim - 1))
    return BedGrid(origin, shape, dx)


def bed_elevation(st, grid: BedGrid, domain) -> np.ndarray:
    """z_b per cell: the highest bed particle (interface, dummy or dormant) in it; NaN where none is."""
    dim = st.dim
    sed = kinds.mask(st.kind[: st.n_owned], kinds.SEDIMENT)
    x = st.x[: st.n_owned][sed]
    idx = np.floor((x[:, : dim - 1] - grid.origin) / grid.dx).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
    flat = np.ravel_multi_index(tuple(idx[inside].T), grid.shape) if dim > 1 else np.zeros(0, np.int64)
    top = np.full(int(np.prod(grid.shape)), -np.inf)
    np.maximum.at(top, flat, x[inside, -1])
    top = domain.allreduce_array(top, "max")
    top[~np.isfinite(top)] = np.nan
    return top.reshape(grid.shape)


def smoothed(depth: np.ndarray) -> np.ndarray:
    """The depth map averaged over each cell and its neighbours (3 x 3 cells, 3 in 2D) that hold bed, where
    at least half of them do. One column, a spacing wide, can drop two or three layers below the columns
    round it at this resolution (the demo's deepest cell is 0.30 m where the 3 x 3 mean is 0.16 m): the
    hole's depth is read from the smoothed map."""
    ok = np.isfinite(depth)
    d = np.pad(np.where(ok, depth, 0.0), 1)
    w = np.pad(ok.astype(float), 1)
    total, count = np.zeros_like(depth), np.zeros_like(depth)
    for off in np.ndindex(*([3] * depth.ndim)):
        sl = tuple(slice(o, o + n) for o, n in zip(off, depth.shape, strict=True))
        total += d[sl]
        count += w[sl]
    return np.where(ok & (count >= 0.5 * 3**depth.ndim), total / np.maximum(count, 1.0), np.nan)


def _point_depth(st, point, reach, domain) -> float:
    """Scour depth at a horizontal point: minus the highest bed particle within ``reach`` of it."""
    dim = st.dim
    sed = kinds.mask(st.kind[: st.n_owned], kinds.SEDIMENT)
    x = st.x[: st.n_owned][sed]
    near = np.sum((x[:, : dim - 1] - point) ** 2, axis=1) < reach**2
    top = float(x[near, -1].max()) if np.any(near) else -np.inf
    top = domain.allreduce(top, "max")
    return -top if np.isfinite(top) else math.nan


def pile_points(case) -> dict[str, np.ndarray]:
    """Where the front, rear and side depths are read: the first ring of bed round the pile (3D)."""
    if case.dim != 3 or case.geometry.params.get("cylinder_diameter") is None:
        return {}
    from ..geometry.flume import cylinder_x, cylinder_y

    r = 0.5 * case.geometry.params["cylinder_diameter"] + case.discretisation.dx
    xc, yc = cylinder_x(case), cylinder_y(case)
    return {"front": np.array([xc - r, yc]), "rear": np.array([xc + r, yc]),
            "left": np.array([xc, yc + r]), "right": np.array([xc, yc - r])}


def measure(st, case, grid: BedGrid, domain) -> tuple[dict, np.ndarray]:
    """One row of scour.csv and the bed map it came from."""
    dx, dim = case.discretisation.dx, case.dim
    zb = bed_elevation(st, grid, domain)
    depth = -zb
    sm = smoothed(depth)
    row = {"max_depth": float(np.nanmax(sm)) if np.any(np.isfinite(sm)) else math.nan,
           "max_cell": float(np.nanmax(depth)) if np.any(np.isfinite(depth)) else math.nan}
    for name in ("front", "rear", "left", "right"):
        p = pile_points(case).get(name)
        row[name] = _point_depth(st, p, 0.6 * dx, domain) if p is not None else math.nan
    eroded, deposited = int(st.extra.get("eroded", 0)), int(st.extra.get("deposited", 0))
    row["eroded"], row["deposited"] = eroded, deposited
    row["net_volume"] = (eroded - deposited) * dx**dim  # one bed particle, one unit of sediment
    row["map_volume"] = float(np.nansum(depth)) * dx ** (dim - 1)  # deposits above z = 0 count negative
    turbid = int(np.count_nonzero(st.kind[: st.n_owned] == kinds.TURBID))
    row["turbid"] = domain.allreduce(turbid)
    return row, zb


class ScourWriter(ProbeWriter):
    """``scour.csv`` (one row per output) and ``bed/bed_NNNNN.h5`` (the bed map), on rank 0."""

    def __init__(self, run_dir, resume_step: int | None = None):
        self.dim = 0
        self.points = np.zeros((0, 1))
        self.path = Path(run_dir) / SCOUR_CSV
        self.bed_dir = Path(run_dir) / BED_DIR
        self.header = ",".join(("t", "step", *SCOUR_COLUMNS))
        self.open(resume_step)
        self.bed_dir.mkdir(exist_ok=True)

    def preamble(self) -> str:
        return self.header + "\n"

    def write(self, t: float, step: int, row: dict, grid: BedGrid, zb: np.ndarray) -> None:  # noqa: D102
        self.file.write(",".join([fmt(t), str(int(step)), *(fmt(row[c]) for c in SCOUR_COLUMNS)]) + "\n")
        self.file.flush()
        import h5py

        path = self.bed_dir / f"bed_{int(step):08d}.h5"
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
            for d, c in enumerate(grid.centres()):
                f.create_dataset("xyz"[d], data=c)
            f.create_dataset("z_bed", data=zb)
            f.attrs.update(t=t, step=int(step), dx=grid.dx)
