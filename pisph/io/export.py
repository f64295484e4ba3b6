"""``pisph export RUN --vtu``: the snapshots as VTU point clouds (meshio), for tools other than ParaView's
XDMF reader. Files go to ``RUN/vtu/`` with a ``.pvd`` time index; existing exports are replaced only
with ``overwrite``."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from .atomic import atomic_path, atomic_write_text
from .snapshots import SNAP_DIR, SNAP_RE, read_snapshot

VTU_DIR = "vtu"


def export_vtu(run_dir, overwrite: bool = False) -> list[Path]:
    run = Path(run_dir)
    snaps = sorted(p for p in (run / SNAP_DIR).glob("snap_*.h5") if SNAP_RE.fullmatch(p.name))
    if not snaps:
        raise FileNotFoundError(f"{run / SNAP_DIR}: no snapshots to export")
    out = run / VTU_DIR
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} already holds an export: pass --overwrite to replace it")
    out.mkdir(exist_ok=True)
    written, entries = [], []
    for p in snaps:
        snap = read_snapshot(p)
        x = np.asarray(snap["x"], float)
        pts = np.zeros((x.shape[0], 3))
        pts[:, : x.shape[1]] = x
        data = {}
        for k, a in snap.items():
            if k in ("x", "t", "step", "dim") or not isinstance(a, np.ndarray):
                continue
            a = np.asarray(a)
            if a.ndim == 2:  # vectors as 3 components, as VTU readers expect
                b = np.zeros((a.shape[0], 3), float)
                b[:, : a.shape[1]] = a
                a = b
            data[k] = a.astype(np.float64) if a.dtype.kind == "f" else a.astype(np.int32)
        mesh = meshio.Mesh(pts, [("vertex", np.arange(x.shape[0]).reshape(-1, 1))], point_data=data)
        target = out / (p.stem + ".vtu")
        with atomic_path(target) as tmp:
            meshio.write(tmp, mesh, file_format="vtu")
        written.append(target)
        entries.append(f'    <DataSet timestep="{snap["t"]!r}" file="{target.name}"/>')
    atomic_write_text(out / "particles.pvd",
                      '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                      + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return written
