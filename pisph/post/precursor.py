"""The periodic open-channel precursor (geometry type ``open_channel``): its developed velocity profile,
averaged over x (and y) and over the snapshots from ``t_from``, written as the CSV table that a flume's
``inflow_profile = "table"`` reads, with the depth mean and the log law of its body force for comparison."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import kinds
from ..boundaries.openbc import KAPPA, log_mean, smooth_z0
from ..io.atomic import atomic_savetxt, atomic_write_json
from ..io.snapshots import read_snapshot
from .flume import snapshots

PROFILE_CSV = "profile.csv"


def profile(run: Path, case, t_from: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Layer heights z (m above the bed) and the mean streamwise velocity of each layer."""
    dx = case.discretisation.dx
    depth = dx * round(case.geometry.params["water_depth"] / dx)
    layers = np.arange(1, round(depth / dx) + 1)
    sums, counts = np.zeros(layers.size), np.zeros(layers.size)
    files = snapshots(run, t_from)
    for f in files:
        s = read_snapshot(f)
        fl = kinds.mask(s["kind"], kinds.MOVING)
        lay = np.clip(np.round(s["x"][fl, -1] / dx).astype(np.int64), 1, layers.size) - 1
        np.add.at(sums, lay, s["u"][fl, 0])
        np.add.at(counts, lay, 1)
    if not files:
        raise ValueError(f"{run}: no snapshot at t >= {t_from:g} s")
    return layers * dx, sums / np.maximum(counts, 1), len(files)


def precursor_report(run: Path, case, t_from: float) -> dict:
    z, u, n = profile(run, case, t_from)
    gx = case.physics.body_force[0]
    depth = z[-1]
    u_star = math.sqrt(max(gx, 0.0) * depth)
    out = run / "post"
    out.mkdir(exist_ok=True)
    atomic_savetxt(out / PROFILE_CSV, ["z", "u"], np.column_stack([z, u]))
    mean = float(np.mean(u))
    summary = {"t_from": t_from, "snapshots": n, "depth": depth, "body_force_x": gx, "u_star": u_star,
               "u_mean": mean, "profile_table": str(out / PROFILE_CSV)}
    if u_star > 0:
        z0 = smooth_z0(u_star, case.physics.nu)
        summary.update(log_law_mean=log_mean(u_star, z0, depth), z0=z0,
                       u_mean_over_log_law=mean / log_mean(u_star, z0, depth),
                       bed_shear_body_force_Pa=case.physics.rho0 * gx * depth,
                       bed_shear_wall_function_Pa=case.physics.rho0
                       * (KAPPA * u[0] / math.log(z[0] / z0)) ** 2)
    atomic_write_json(out / "summary.json", summary)
    return summary
