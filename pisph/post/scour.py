"""The scour report of an erosion run (``pisph post RUN``): the scour depth against time at the front, rear
and sides of the pile (the paper's Fig. 14), bed-elevation contour maps (Fig. 17) and a 3D view of the bed,
the bed surface as a VTU mesh (meshio), and a summary beside the paper's Table 1."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path, atomic_savefig, atomic_write_json
from ..sediment.scour import BED_DIR, SCOUR_COLUMNS, SCOUR_CSV, smoothed

#: Wang et al. (2018) Table 1: flow depth h (m), friction velocity u* (m/s), measured and ISPH maximum
#: scour depth (m)
TABLE1 = {1: (0.3, 0.013, 0.191, 0.240), 2: (0.3, 0.016, 0.285, 0.299), 3: (0.3, 0.017, 0.360, 0.395),
          4: (0.4, 0.016, 0.293, 0.341), 5: (0.5, 0.016, 0.304, 0.345)}


def read_scour(run: Path) -> dict[str, np.ndarray]:
    path = run / SCOUR_CSV
    if not path.exists():
        raise ValueError(f"{run}: no {SCOUR_CSV}: not an erosion run, or it wrote no output yet")
    names = path.read_text(encoding="utf-8").split("\n", 1)[0].split(",")
    data = np.atleast_2d(np.loadtxt(path, delimiter=",", skiprows=1))
    cols = dict(zip(names, data.T, strict=True))
    for c in SCOUR_COLUMNS:  # a run of an earlier version lacks the newer columns
        cols.setdefault(c, np.zeros(data.shape[0]))
    return cols


def read_bed(path: Path) -> tuple[list[np.ndarray], np.ndarray, float]:
    import h5py

    with h5py.File(path, "r") as f:
        axes = [f[a][:] for a in "xy" if a in f]
        return axes, f["z_bed"][:], float(f.attrs["t"])


def bed_maps(run: Path) -> list[Path]:
    return sorted((run / BED_DIR).glob("bed_*.h5"))


def bed_mesh(axes, z_bed, path: Path) -> None:
    """The bed surface z = z_b(x, y) as quads over the cells that hold bed (meshio, VTU)."""
    import meshio

    x, y = axes
    X, Y = np.meshgrid(x, y, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), np.nan_to_num(z_bed).ravel()])
    nx, ny = z_bed.shape
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    quads = np.stack([i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1], -1).reshape(-1, 4)
    ok = np.all(np.isfinite(z_bed.ravel()[quads]), axis=1)
    depth = -np.nan_to_num(z_bed).ravel()
    with atomic_path(path) as tmp:  # meshio picks the writer by the suffix, which the temporary name lacks
        meshio.write(tmp, meshio.Mesh(pts, [("quad", quads[ok])], point_data={"scour_depth": depth}),
                     file_format=meshio.extension_to_filetypes[path.suffix][0])


def scour_report(run: Path, case, flow: dict | None = None, bed_times: list[float] | None = None) -> dict:
    """Scour depth series, bed maps (at the outputs nearest ``bed_times``), the bed surface mesh and the
    summary (with ``flow``, the flow report's summary, when there is one) into RUN/post/."""
    s = read_scour(run)
    maps = bed_maps(run)
    out = run / "post"
    out.mkdir(exist_ok=True)
    d_max = float(s["max_depth"][-1])
    if maps:  # the last map's smoothed maximum (what the run writes; read again for runs of before)
        d_max = float(np.nanmax(smoothed(-read_bed(maps[-1])[1])))
    reached = np.flatnonzero(s["max_depth"] >= 0.9 * d_max) if d_max > 0 else np.zeros(0, int)
    summary = {
        "t_end": float(s["t"][-1]), "max_scour_m": d_max, "max_scour_cell_m": float(s["max_cell"][-1]),
        "front_m": float(s["front"][-1]), "rear_m": float(s["rear"][-1]),
        "left_m": float(s["left"][-1]), "right_m": float(s["right"][-1]),
        "time_to_90pct_s": float(s["t"][reached[0]]) if reached.size else math.nan,
        "eroded_particles": int(s["eroded"][-1]), "deposited_particles": int(s["deposited"][-1]),
        "net_eroded_volume_m3": float(s["net_volume"][-1]), "bed_map_volume_m3": float(s["map_volume"][-1]),
        "turbid": int(s["turbid"][-1]),
    }
    # the deepest of the upstream and downstream halves round the pile (from the last bed map)
    if maps and case.dim == 3:
        axes, zb, _ = read_bed(maps[-1])
        from ..geometry.flume import cylinder_x

        X, Y = np.meshgrid(*axes, indexing="ij")
        depth = smoothed(-zb)
        summary["max_scour_cell_m"] = float(np.nanmax(-zb))
        summary["max_scour_upstream_m"] = float(np.nanmax(np.where(X < cylinder_x(case), depth, np.nan)))
        summary["max_scour_downstream_m"] = float(np.nanmax(np.where(X > cylinder_x(case), depth, np.nan)))
        summary.update(near_pile_depths(X, Y, zb, case))
        summary.update(deposits(X, Y, zb, case))
        bed_mesh(axes, zb, out / "bed_surface.vtu")
    exp = case.sediment.table1_experiment
    if exp is not None:
        h, u_star, measured, isph = TABLE1[exp]
        summary["table1"] = {"experiment": exp, "h_m": h, "u_star": u_star, "measured_m": measured,
                             "paper_isph_m": isph, "pisph_m": d_max,
                             "pisph_vs_measured": d_max / measured - 1.0}
    summary.update(performance(run))
    if flow is not None:
        summary["flow"] = flow
    atomic_write_json(out / "summary.json", summary)
    _plots(out, s, pick_maps(maps, bed_times), case, summary, maps[-1] if maps else None)
    return summary


def pick_maps(maps: list[Path], times: list[float] | None) -> list[Path]:
    """The bed maps nearest ``times`` (in their order), or four from a quarter of the run to its end."""
    if not maps:
        return []
    if times is None:
        return [maps[int(round(f * (len(maps) - 1)))] for f in (0.25, 0.5, 0.75, 1.0)]
    written = np.array([read_bed(p)[2] for p in maps])
    return [maps[int(np.argmin(np.abs(written - t)))] for t in times]


def performance(run: Path) -> dict:
    """The run's wall time, particle-steps per second and PPE share (its last segment, after a restart),
    from ``performance.json``; nothing for a run that has not finished."""
    path = run / "performance.json"
    if not path.exists():
        return {}
    p = json.loads(path.read_text(encoding="utf-8"))
    return {"wall_s": p["wall_s"], "ranks": p["ranks"], "particle_steps_per_s": p["particle_steps_per_s"],
            "ppe_share": p["ppe_share"]}


def near_pile_depths(X, Y, zb, case) -> dict:
    """The mean scour depth of the bed within half a diameter of the pile, in its upstream and downstream
    halves (deposits count negative). The deepest cell lies beside the pile (48-120 degrees from the front in
    the demo) and changes halves from one output to the next; the mean says which half the hole is in."""
    from ..geometry.flume import cylinder_x, cylinder_y

    r = 0.5 * case.geometry.params["cylinder_diameter"]
    xc, yc = cylinder_x(case), cylinder_y(case)
    near = (np.hypot(X - xc, Y - yc) < 2 * r) & np.isfinite(zb)
    mean = lambda m: float(np.mean(-zb[m])) if np.any(m) else math.nan  # noqa: E731
    return {"mean_scour_upstream_m": mean(near & (X < xc)), "mean_scour_downstream_m": mean(near & (X > xc))}


def deposits(X, Y, zb, case) -> dict:
    """The highest deposit (bed over its initial level) anywhere, in the pile's shadow (one diameter behind
    it, within a radius of the centreline) and on the centreline behind it (the cells either side of it):
    where the paper's experiments found sediment deposited at first (sec. 4)."""
    from ..geometry.flume import cylinder_x, cylinder_y

    r = 0.5 * case.geometry.params["cylinder_diameter"]
    xc, yc, dx = cylinder_x(case), cylinder_y(case), case.discretisation.dx
    behind = (X > xc + r) & (X < xc + 3 * r)

    def top(mask):
        z = np.where(mask & np.isfinite(zb), zb, -np.inf)
        return max(float(np.max(z)), 0.0) if z.size else 0.0

    return {"max_deposit_m": top(np.ones(zb.shape, bool)),
            "deposit_behind_pile_m": top(behind & (np.abs(Y - yc) < r)),
            "deposit_rear_centreline_m": top(behind & (np.abs(Y - yc) < dx))}


def _plots(out: Path, s, pick, case, summary, last) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for c in ("max_depth", "front", "rear", "left", "right"):
        if np.any(np.isfinite(s[c])):
            ax.plot(s["t"], s[c], label=c.replace("_depth", ""))
    if "table1" in summary:
        ax.axhline(summary["table1"]["measured_m"], color="k", ls="--", lw=0.8, label="measured (Table 1)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("scour depth (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, out / "scour_depth.png", dpi=110)
    plt.close(fig)
    if not pick or case.dim != 3:
        return
    fig, axs = plt.subplots(1, len(pick), figsize=(3.25 * len(pick) + 0.5, 3.4), sharey=True, squeeze=False)
    axs = axs[0]
    gp = case.geometry.params
    from ..geometry.flume import cylinder_x, cylinder_y

    # the bed's elevation on one diverging scale for all four: scour blue, deposition red (Fig. 17)
    top = max([float(np.nanmax(np.abs(read_bed(p)[1]))) for p in pick] + [1e-3])
    levels = np.linspace(-top, top, 21)
    for ax, p in zip(axs, pick, strict=True):
        axes, zb, t = read_bed(p)
        cs = ax.contourf(axes[0], axes[1], zb.T, levels=levels, cmap="RdBu_r")
        ax.add_patch(plt.Circle((cylinder_x(case), cylinder_y(case)), 0.5 * (gp["cylinder_diameter"] or 0),
                                color="w", ec="k"))
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:.2f} s", fontsize=9)
        ax.set_xlabel("x (m)")
    axs[0].set_ylabel("y (m)")
    fig.colorbar(cs, ax=axs, label="bed elevation (m): < 0 scour, > 0 deposition", shrink=0.8)
    atomic_savefig(fig, out / "bed_map.png", dpi=110)
    plt.close(fig)
    axes, zb, t = read_bed(last)
    X, Y = np.meshgrid(*axes, indexing="ij")
    fig = plt.figure(figsize=(6, 4.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot_surface(X, Y, np.where(np.isfinite(zb), zb, np.nan), cmap="viridis", linewidth=0)
    ax.set_title(f"bed at t = {t:.2f} s")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    atomic_savefig(fig, out / "bed_3d.png", dpi=110)
    plt.close(fig)
