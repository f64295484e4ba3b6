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


def fluid(st) -> np.ndarray:
    return np.flatnonzero(st.kind[: st.n_owned] == kinds.FLUID)


def read_curve(name: str) -> np.ndarray:
    """A reference CSV of shared/data: '#' comment lines, one header line, then numbers."""
    path = DATA / name
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
