"""Checkpoints: the full owned state, bit for bit, with checksums so a corrupt restart fails loudly."""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import h5py
import numpy as np

from ..state import FIELDS, ParticleState
from .atomic import atomic_path, atomic_write_text, temp_name

FORMAT = "pisph-checkpoint"
VERSION = 1
CKPT_DIR = "checkpoints"
LATEST = "latest"
CKPT_RE = re.compile(r"ckpt_(\d{8,})\.h5$")
SCALARS = (bool, int, float, str, np.integer, np.floating, np.bool_)


class CheckpointError(RuntimeError):
    pass


def crc32(a: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(a).tobytes())


def check_scalars(what: str, d: dict) -> None:
    for k, v in d.items():
        if not isinstance(k, str) or not isinstance(v, SCALARS):
            raise TypeError(f"checkpoint {what}[{k!r}] = {v!r}: only str keys and scalar values are stored")


def check_tables(tables: dict) -> None:
    for k, v in tables.items():
        if not isinstance(k, str) or not isinstance(v, np.ndarray) or v.dtype.kind not in "biuf":
            raise TypeError(f"checkpoint tables[{k!r}]: only str keys and numeric numpy arrays are stored")


def write_checkpoint(run_dir, state: ParticleState, meta: dict, keep: int = 2, domain=None) -> Path:
    """Write ``checkpoints/ckpt_{step:08d}.h5``, point ``checkpoints/latest`` at it, prune to ``keep``.
    Under MPI (``domain`` of several ranks) every rank writes its owned particles into the one file,
    collectively, at its exscan offset; each rank's slice carries its own checksum, so the file reads
    back on any number of ranks."""
    if keep < 1:
        raise ValueError("keep must be at least 1")
    check_scalars("extra", state.extra)
    check_scalars("meta", meta)
    check_tables(state.tables)
    ckdir = Path(run_dir) / CKPT_DIR
    path = ckdir / f"ckpt_{state.step:08d}.h5"
    parallel = domain is not None and domain.size > 1
    root = not parallel or domain.rank == 0
    if root:
        ckdir.mkdir(parents=True, exist_ok=True)
    if parallel:
        write_parallel_checkpoint(path, state, meta, domain)
    else:
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
            fill(f, state, meta)
    if root:
        atomic_write_text(ckdir / LATEST, path.name + "\n")
        prune(ckdir, state.step, keep)
    if parallel:
        domain.allreduce(0)  # nobody reads "latest" before it names the new file
    return path


def header_attrs(state: ParticleState, n_total: int) -> dict:
    return dict(format=FORMAT, version=VERSION, checksum="crc32", dim=state.dim, n=n_total, t=float(state.t),
                step=int(state.step), dt=float(state.dt))


def fill(f: h5py.File, state: ParticleState, meta: dict) -> None:
    for name, a in state.owned().items():
        # contiguous, uncompressed: the bytes on disk are the array's bytes
        d = f.create_dataset(name, data=np.ascontiguousarray(a))
        d.attrs["crc32"] = crc32(a)
    f.attrs.update(header_attrs(state, state.n_owned))
    # separate groups keep user keys from colliding with the header attributes
    f.create_group("extra").attrs.update(state.extra)
    f.create_group("meta").attrs.update(meta)
    write_tables(f, state.tables)


def write_tables(f: h5py.File, tables: dict, writer: bool = True) -> None:
    """``state.tables`` in group "tables". Under MPI every rank creates the datasets (collective) and
    only ``writer`` fills them: the tables are the same on every rank."""
    g = f.create_group("tables")
    for name in sorted(tables):  # collective calls: the same order on every rank
        a = tables[name]
        d = g.create_dataset(name, shape=a.shape, dtype=a.dtype)
        if writer:
            d[...] = a
        d.attrs["crc32"] = crc32(a)


def write_parallel_checkpoint(path: Path, state: ParticleState, meta: dict, domain) -> None:
    from .snapshots import commit_on_root, write_slab

    comm = domain.mpi_comm
    n = state.n_owned
    offset, total = domain.exscan(n), domain.allreduce(n)
    sizes = np.asarray(domain.allgather(n), np.int64)
    sums = domain.allgather({k: crc32(a) for k, a in state.tables.items()})
    if any(x != sums[0] for x in sums):  # every rank sees the same list: all raise, none hangs
        raise ValueError(f"checkpoint {path}: st.tables differ between ranks ({sums}); they must be the same "
                         "on every rank")
    tmp = comm.bcast(temp_name(path) if domain.rank == 0 else None, root=0)
    try:
        with h5py.File(tmp, "w", driver="mpio", comm=comm) as f:
            for name, a in state.owned().items():
                crcs = np.asarray(domain.allgather(crc32(a)), np.int64)
                d = f.create_dataset(name, shape=(total,) + a.shape[1:], dtype=a.dtype)
                write_slab(d, np.ascontiguousarray(a), offset)
                d.attrs["crc32_parts"] = crcs  # attribute writes are collective: the same values everywhere
                d.attrs["part_sizes"] = sizes
            f.attrs.update(header_attrs(state, total))
            f.create_group("extra").attrs.update(state.extra)
            f.create_group("meta").attrs.update(meta)
            write_tables(f, state.tables, writer=domain.rank == 0)
        commit_on_root(comm, tmp, path)
    except BaseException:
        if domain.rank == 0:
            tmp.unlink(missing_ok=True)
        raise


def prune(ckdir: Path, step: int, keep: int) -> None:
    """Keep the new checkpoint and the ``keep - 1`` newest before it.

    Checkpoints with a higher step belong to a timeline abandoned by restarting from an older one,
    and ``latest`` no longer leads to them, so they go too.
    """
    steps = sorted(int(m.group(1)) for p in ckdir.iterdir() if (m := CKPT_RE.fullmatch(p.name)))
    older = [s for s in steps if s < step]
    survivors = {step, *older[max(0, len(older) - (keep - 1)):]}
    for s in steps:
        if s not in survivors:
            (ckdir / f"ckpt_{s:08d}.h5").unlink(missing_ok=True)


def resolve(src) -> Path:
    """A checkpoint file, a ``latest`` pointer file, a checkpoints dir or a run dir -> checkpoint file."""
    src = Path(src)
    if src.is_dir():
        in_ckdir = src.name == CKPT_DIR and (src / LATEST).exists()
        pointer = src / LATEST if in_ckdir else src / CKPT_DIR / LATEST
    elif src.name == LATEST:
        pointer = src
    else:
        return src
    if not pointer.is_file():
        raise CheckpointError(f"no checkpoint pointer {pointer}: the run has written no checkpoint")
    name = pointer.read_text(encoding="utf-8").strip()
    if not CKPT_RE.fullmatch(name):
        raise CheckpointError(f"checkpoint pointer {pointer} holds {name!r}, not a checkpoint file name")
    return pointer.parent / name


def read_checkpoint(src) -> tuple[ParticleState, dict]:
    """Rebuild the saved state (owned particles only, ``n_owned == n``) and its meta dict."""
    path = resolve(src)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: file not found")
    try:
        with h5py.File(path, "r") as f:
            return load(f, path)
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: unreadable HDF5 (truncated or corrupt): {e}") from e


def attr_dict(attrs) -> dict:
    # numpy scalars back to Python ones, so a restarted run sees the types it stored
    return {k: v.item() if isinstance(v, np.generic) else v for k, v in attrs.items()}


def load(f: h5py.File, path: Path) -> tuple[ParticleState, dict]:
    check_header(f, path)
    dim, n = int(f.attrs["dim"]), int(f.attrs["n"])
    arrays = {name: load_field(f, path, name, n, dim) for name in FIELDS}
    state = ParticleState(dim=dim, n_owned=n, t=float(f.attrs["t"]), step=int(f.attrs["step"]),
                          dt=float(f.attrs["dt"]), extra=attr_dict(f["extra"].attrs),
                          tables=load_tables(f, path), **arrays)
    return state, attr_dict(f["meta"].attrs)


def load_tables(f: h5py.File, path: Path) -> dict:
    """The "tables" group; a checkpoint written before tables existed has none."""
    tables = {}
    for name, d in f.get("tables", {}).items():
        a = np.asarray(d[()])  # a 0-d table comes back an array, not a numpy scalar
        if "crc32" not in d.attrs or crc32(a) != int(d.attrs["crc32"]):
            raise CheckpointError(f"checkpoint {path}: checksum mismatch in table {name!r} (corrupt file)")
        tables[name] = a
    return tables


def check_header(f: h5py.File, path: Path) -> None:
    tag = f.attrs.get("format")
    if tag != FORMAT:
        raise CheckpointError(f"checkpoint {path}: foreign HDF5 file "
                              f"(format tag {tag!r}, expected {FORMAT!r})")
    version = f.attrs.get("version")
    if version != VERSION:
        raise CheckpointError(f"checkpoint {path}: format version {version}, this pisph reads {VERSION}")
    missing = [k for k in ("dim", "n", "t", "step", "dt") if k not in f.attrs]
    missing += [g for g in ("extra", "meta") if g not in f]
    if missing:
        raise CheckpointError(f"checkpoint {path}: header lacks {missing}")


def load_field(f: h5py.File, path: Path, name: str, n: int, dim: int) -> np.ndarray:
    if name not in f:
        raise CheckpointError(f"checkpoint {path}: missing field {name!r}")
    dtype, comp = FIELDS[name]
    want = (n, dim) if comp == "dim" else (n,)
    d = f[name]
    if d.shape != want or d.dtype != dtype:
        raise CheckpointError(f"checkpoint {path}: field {name!r} is {d.shape} {d.dtype}, "
                              f"expected {want} {np.dtype(dtype)}")
    a = d[()]
    if "crc32_parts" in d.attrs:  # written by several ranks: one checksum per rank's slice
        bounds = np.concatenate([[0], np.cumsum(d.attrs["part_sizes"])])
        ok = bounds[-1] == n and all(crc32(a[b0:b1]) == int(c) for b0, b1, c in
                                     zip(bounds[:-1], bounds[1:], d.attrs["crc32_parts"], strict=True))
    else:
        ok = "crc32" in d.attrs and crc32(a) == int(d.attrs["crc32"])
    if not ok:
        raise CheckpointError(f"checkpoint {path}: checksum mismatch in field {name!r} (corrupt file)")
    return a

