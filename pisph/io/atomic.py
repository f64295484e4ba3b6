"""Atomic file replacement: a reader (or a crash) never sees a half-written product."""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temp_name(path: Path) -> Path:
    """A hidden sibling of ``path``: same directory, so ``os.replace`` stays a rename on one filesystem."""
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")


def fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    # makes the rename itself durable; some filesystems refuse fsync on a directory, which is harmless
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp: Path, path: Path) -> None:
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_dir(path.parent)


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``, on error it is removed.

    The temporary file is not created here, so the writer (h5py, open) creates it with the usual
    permissions rather than mkstemp's 0600.
    """
    path = Path(path)
    tmp = temp_name(path)
    try:
        yield tmp
        commit(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def atomic_write_json(path, obj) -> None:
    """``obj`` as indented JSON, written atomically."""
    import json

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def atomic_savetxt(path, columns, data) -> None:
    """A CSV with a header line of ``columns``, written atomically."""
    import numpy as np

    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(columns), comments="", fmt="%.6g")


def atomic_savefig(fig, path, **kwargs) -> None:
    """``fig.savefig`` atomically; the format comes from ``path``'s suffix, not the temporary name's."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip("."), **kwargs)
