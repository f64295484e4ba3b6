"""Particle snapshots (one HDF5 file per output) and the XDMF index that makes them a ParaView time series."""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..state import FIELDS, ParticleState
from .atomic import atomic_path, atomic_write_text, commit, temp_name

FORMAT = "pisph-snapshot"
VERSION = 1
XDMF_NAME = "particles.xdmf"
SNAP_DIR = "snapshots"
SNAP_RE = re.compile(r"snap_(\d{6})\.h5$")

log = logging.getLogger("pisph")


class SnapshotError(RuntimeError):
    pass


@dataclass
class Entry:
    """What the XDMF index needs to know about one snapshot file."""

    file: str  # relative to the run directory
    t: float
    n: int
    datasets: list[tuple[str, tuple[int, ...], np.dtype]]


def snap_name(index: int) -> str:
    return f"snap_{index:06d}.h5"


def pad3(a: np.ndarray, dim: int) -> np.ndarray:
    # ParaView draws only 3-component arrays as vectors (and needs XYZ geometry)
    if a.ndim == 2 and dim == 2:
        b = np.zeros((a.shape[0], 3), dtype=a.dtype)
        b[:, :2] = a
        return b
    return np.ascontiguousarray(a)


class SnapshotWriter:
    """Writes ``snapshots/snap_{index:06d}.h5`` and keeps ``particles.xdmf`` listing all of them.

    ``x`` is always written (it is the geometry). To resume, pass ``start_index`` = the number of
    snapshots the run had written at its restart point: the index is rebuilt from those files and
    any snapshot at or above ``start_index`` is ignored, then overwritten when its index comes round.
    """

    def __init__(self, run_dir, dim: int, fields: Sequence[str], domain=None, start_index: int = 0):
        unknown = [f for f in fields if f not in FIELDS]
        if unknown:
            raise ValueError(f"unknown snapshot fields {unknown}; known: {list(FIELDS)}")
        self.run_dir = Path(run_dir)
        self.dim = dim
        self.fields = list(dict.fromkeys(["x", *fields]))
        self.domain = domain
        self.parallel = domain is not None and domain.size > 1
        self.root = not self.parallel or domain.mpi_comm.Get_rank() == 0
        self.index = start_index  # of the next snapshot
        self.entries: list[Entry] = []
        if self.root:
            (self.run_dir / SNAP_DIR).mkdir(parents=True, exist_ok=True)
            self.entries = self.rebuild(start_index)

    def rebuild(self, start_index: int) -> list[Entry]:
        entries = []
        for i in range(start_index):
            path = self.run_dir / SNAP_DIR / snap_name(i)
            if not path.exists():
                log.warning("snapshot %s is missing; leaving it out of %s", path, XDMF_NAME)
                continue
            entries.append(read_entry(path, self.run_dir))
        return entries

    def arrays(self, state: ParticleState) -> dict[str, np.ndarray]:
        owned = state.owned()
        return {name: pad3(owned[name], self.dim) for name in self.fields}

    def write(self, state: ParticleState) -> Path:
        path = self.run_dir / SNAP_DIR / snap_name(self.index)
        arrays = self.arrays(state)
        attrs = {"t": float(state.t), "step": int(state.step), "dim": self.dim,
                 "format": FORMAT, "version": VERSION}
        if self.parallel:
            n = write_parallel(path, arrays, attrs, self.domain, self.root)
        else:
            n = write_serial(path, arrays, attrs)
        if self.root:
            shapes = [(k, a.shape[1:], a.dtype) for k, a in arrays.items()]
            self.entries.append(Entry(f"{SNAP_DIR}/{path.name}", attrs["t"], n, shapes))
            atomic_write_text(self.run_dir / XDMF_NAME, xdmf_text(self.entries))
        self.index += 1
        return path


def write_serial(path: Path, arrays: dict[str, np.ndarray], attrs: dict) -> int:
    n = arrays["x"].shape[0]
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for name, a in arrays.items():
            f.create_dataset(name, data=a)
        f.attrs.update(attrs)
        f.attrs["n"] = n
    return n


def write_parallel(path: Path, arrays: dict[str, np.ndarray], attrs: dict, domain, root: bool) -> int:
    """Collective write: each rank puts its owned particles at offset exscan(n_owned)."""
    if not h5py.get_config().mpi:
        raise SnapshotError("parallel snapshots need h5py built with MPI (driver 'mpio')")
    comm = domain.mpi_comm
    n_local = arrays["x"].shape[0]
    offset = int(domain.exscan(n_local))
    total = int(domain.allreduce(n_local))
    tmp = comm.bcast(temp_name(path) if root else None, root=0)  # one shared file: one name
    try:
        with h5py.File(tmp, "w", driver="mpio", comm=comm) as f:
            for name, a in arrays.items():
                d = f.create_dataset(name, shape=(total,) + a.shape[1:], dtype=a.dtype)
                write_slab(d, a, offset)
            # attribute writes are collective: every rank sets the same values
            f.attrs.update(attrs)
            f.attrs["n"] = total
        commit_on_root(comm, tmp, path)
    except BaseException:
        if root:
            tmp.unlink(missing_ok=True)
        raise
    return total


def commit_on_root(comm, tmp: Path, path: Path) -> None:
    """Rank 0 renames the shared file once every rank has closed it; a failure there is every rank's,
    so none is left waiting at the next collective call."""
    comm.Barrier()
    err = None
    if comm.Get_rank() == 0:
        try:
            commit(tmp, path)
        except OSError as e:
            err = f"{path}: {e}"
    err = comm.bcast(err, root=0)
    if err:
        raise OSError(err)


def write_slab(dset, a: np.ndarray, offset: int) -> None:
    from h5py import h5fd, h5p, h5s

    dxpl = h5p.create(h5p.DATASET_XFER)
    dxpl.set_dxpl_mpio(h5fd.MPIO_COLLECTIVE)
    fspace = dset.id.get_space()
    rest = a.shape[1:]
    if a.shape[0]:
        fspace.select_hyperslab((offset,) + (0,) * len(rest), a.shape)
        buf = np.ascontiguousarray(a)
        mspace = h5s.create_simple(buf.shape)
    else:
        # a rank without particles must still join the collective call (high-level h5py would skip it)
        fspace.select_none()
        buf = np.zeros((1,) + rest, dtype=a.dtype)
        mspace = h5s.create_simple(buf.shape)
        mspace.select_none()
    dset.id.write(mspace, fspace, buf, dxpl=dxpl)


def open_snapshot(path: Path) -> h5py.File:
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise SnapshotError(f"snapshot {path}: cannot open as HDF5 ({e})") from e
    if f.attrs.get("format") != FORMAT:
        f.close()
        raise SnapshotError(f"snapshot {path}: not a pisph snapshot (format tag missing or foreign)")
    return f


def read_entry(path: Path, run_dir: Path) -> Entry:
    with open_snapshot(path) as f:
        shapes = [(k, f[k].shape[1:], f[k].dtype) for k in ordered_keys(f)]
        return Entry(path.relative_to(run_dir).as_posix(), float(f.attrs["t"]), int(f.attrs["n"]), shapes)


def ordered_keys(f: h5py.File) -> list[str]:
    # HDF5 lists datasets alphabetically; put the state's field order back for a stable XDMF
    order = {name: i for i, name in enumerate(FIELDS)}
    return sorted(f.keys(), key=lambda k: (order.get(k, len(order)), k))


def read_snapshot(path) -> dict:
    """Arrays of one snapshot (2D padding removed) plus "t", "step", "dim"."""
    path = Path(path)
    with open_snapshot(path) as f:
        dim = int(f.attrs["dim"])
        out = {}
        for k in ordered_keys(f):
            a = f[k][()]
            out[k] = np.ascontiguousarray(a[:, :dim]) if a.ndim == 2 and dim == 2 else a
        out.update(t=float(f.attrs["t"]), step=int(f.attrs["step"]), dim=dim)
    return out


def number_type(dtype: np.dtype) -> tuple[str, str]:
    dt = np.dtype(dtype)
    names = {"f": "Float", "i": "Char" if dt.itemsize == 1 else "Int",
             "u": "UChar" if dt.itemsize == 1 else "UInt"}
    if dt.kind not in names:
        raise SnapshotError(f"no XDMF number type for dtype {dt}")
    return names[dt.kind], str(dt.itemsize)


def data_item(parent: ET.Element, entry: Entry, name: str, comp: tuple[int, ...], dtype) -> None:
    ntype, precision = number_type(dtype)
    dims = " ".join(str(d) for d in (entry.n, *comp))
    item = ET.SubElement(parent, "DataItem", Dimensions=dims, NumberType=ntype,
                         Precision=precision, Format="HDF")
    item.text = f"{entry.file}:/{name}"


def grid(coll: ET.Element, entry: Entry) -> None:
    g = ET.SubElement(coll, "Grid", Name=Path(entry.file).stem, GridType="Uniform")
    ET.SubElement(g, "Time", Value=repr(entry.t))
    ET.SubElement(g, "Topology", TopologyType="Polyvertex", NumberOfElements=str(entry.n),
                  NodesPerElement="1")
    for name, comp, dtype in entry.datasets:
        if name == "x":
            data_item(ET.SubElement(g, "Geometry", GeometryType="XYZ"), entry, name, comp, dtype)
            continue
        kind = "Vector" if comp == (3,) else "Scalar"
        attr = ET.SubElement(g, "Attribute", Name=name, AttributeType=kind, Center="Node")
        data_item(attr, entry, name, comp, dtype)


def xdmf_text(entries: Sequence[Entry]) -> str:
    root = ET.Element("Xdmf", Version="3.0")
    coll = ET.SubElement(ET.SubElement(root, "Domain"), "Grid", Name="particles",
                         GridType="Collection", CollectionType="Temporal")
    for entry in entries:
        grid(coll, entry)
    ET.indent(root)
    return '<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"
