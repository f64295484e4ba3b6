"""pisph I/O: run directory, logging, snapshots (HDF5 + XDMF), checkpoints, probes."""

from .atomic import atomic_path, atomic_write_text
from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .probes import ProbeWriter, interpolate_probes
from .rundir import RunDirError, prepare_run_dir, setup_logging
from .snapshots import SnapshotError, SnapshotWriter, read_snapshot

__all__ = [
    "CheckpointError", "ProbeWriter", "RunDirError", "SnapshotError", "SnapshotWriter",
    "atomic_path", "atomic_write_text", "interpolate_probes", "prepare_run_dir", "read_checkpoint",
    "read_snapshot", "setup_logging", "write_checkpoint",
]
