"""The run directory: creation, the overwrite policy, the resolved case and the log."""

from __future__ import annotations

import fnmatch
import logging
import shutil
import sys
from pathlib import Path

from .atomic import atomic_write_text

#: what pisph itself puts in a run directory; ``--overwrite`` deletes these and nothing else
PRODUCT_DIRS = ("snapshots", "checkpoints", "post", "bed")
PRODUCT_PATTERNS = ("*.xdmf", "probes.csv", "balance.csv", "scour.csv", "performance.json", "run.log",
                    "run.rank*.log", "case.toml", ".*.tmp")

LOGGER_NAME = "pisph"
LOG_FORMAT = "%(asctime)s %(levelname)s %(message)s"


class RunDirError(RuntimeError):
    pass


def is_product(entry: Path) -> bool:
    if entry.name in PRODUCT_DIRS:
        return True
    return not entry.is_dir() and any(fnmatch.fnmatchcase(entry.name, pat) for pat in PRODUCT_PATTERNS)


def remove_entry(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry)
    else:
        entry.unlink()


def clear_products(path: Path) -> None:
    entries = sorted(path.iterdir())
    foreign = [e.name for e in entries if not is_product(e)]
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" (and {len(foreign) - 5} more)" if len(foreign) > 5 else "")
        raise RunDirError(f"run directory {path} holds files pisph did not write ({shown}); "
                          "refusing to overwrite it: move them away or choose another output.dir")
    for e in entries:
        remove_entry(e)


def prepare_run_dir(path, overwrite: bool, case_text: str) -> Path:
    """Create the run directory (call on one rank only) and store the resolved case in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"output.dir {path} exists and is not a directory")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise RunDirError(f"run directory {path} already exists and is not empty: "
                              "pass --overwrite to replace its results or choose another output.dir")
        clear_products(path)
    path.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path / "case.toml", case_text)
    return path


def drop_own_handlers(logger: logging.Logger) -> None:
    for h in list(logger.handlers):
        if getattr(h, "_pisph", False):
            logger.removeHandler(h)
            h.close()


def add_handler(logger: logging.Logger, handler: logging.Handler) -> None:
    handler._pisph = True  # marks the handlers a later call may replace
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    logger.addHandler(handler)


def setup_logging(run_dir, level="INFO", quiet=False, rank=0, all_ranks=False) -> logging.Logger:
    """Configure the "pisph" logger; calling it again replaces (never duplicates) its handlers."""
    logger = logging.getLogger(LOGGER_NAME)
    drop_own_handlers(logger)
    logger.setLevel(level.upper() if isinstance(level, str) else level)
    # our own terminal handler prints; propagating too would print twice under a configured root logger
    logger.propagate = False
    run_dir = Path(run_dir)
    if all_ranks:
        add_handler(logger, logging.FileHandler(run_dir / f"run.rank{rank}.log", encoding="utf-8"))
    elif rank == 0:
        add_handler(logger, logging.FileHandler(run_dir / "run.log", encoding="utf-8"))
    if not quiet and rank == 0:
        add_handler(logger, logging.StreamHandler(sys.stderr))
    if not any(getattr(h, "_pisph", False) for h in logger.handlers):
        # silent ranks: without any handler, logging's last-resort handler would print warnings
        add_handler(logger, logging.NullHandler())
    return logger
