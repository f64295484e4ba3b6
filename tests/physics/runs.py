"""Shared helpers for the verification runs: each runs a shipped case with its --quick overrides."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pisph import kinds
from pisph.case import load_case
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"  # copies of ../shared/data with their source headers
CASES = ROOT / "cases"


def simulation(name: str, tmp_path, *overrides: str, quick: bool = True) -> Simulation:
    case = load_case(CASES / f"{name}.toml", quick=quick,
                     overrides=[f"output.dir={str(tmp_path / name)!r}", *overrides])
    return Simulation(case, overwrite=True, quiet=True, write_output=False)


def run_and_post(name: str, run: Path, ranks: int = 2, timeout: float = 3600) -> dict:
    """``mpirun -n ranks pisph run`` of a shipped case into ``run``, then ``pisph post``: its summary."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    pisph = [sys.executable, "-m", "pisph.cli"]
    subprocess.run(["mpirun", "-n", str(ranks), *pisph, "run", str(CASES / f"{name}.toml"), "--quiet",
                    "--set", f"output.dir={str(run)!r}"], check=True, cwd=ROOT, env=env, timeout=timeout)
    subprocess.run([*pisph, "post", str(run)], check=True, cwd=ROOT, env=env, timeout=600,
                   stdout=subprocess.DEVNULL)
    return json.loads((run / "post" / "summary.json").read_text())


def fluid(st) -> np.ndarray:
    """The owned fluid particles in global-id order: ask again after each step, as the rebuilds sort them."""
    return st.in_gid_order(st.kind[: st.n_owned] == kinds.FLUID)


def read_curve(name: str) -> np.ndarray:
    """A reference CSV of shared/data: '#' comment lines, one header line, then numbers."""
    path = DATA / name
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
