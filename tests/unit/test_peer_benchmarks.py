"""benchmarks/peers/ in quick mode, pisph's side only (PySPH lives in its own venv, which CI does not
install): the scripts cannot rot, and pisph's error there is PySPH's own error definition."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks" / "peers"))


def _quick(tmp_path, script: str) -> dict:
    cmd = [sys.executable, str(ROOT / "benchmarks" / "peers" / script), "--quick", "--out", str(tmp_path),
           "--pysph-python", str(tmp_path / "no-pysph")]
    subprocess.run(cmd, check=True, cwd=ROOT, timeout=600, stdout=subprocess.DEVNULL)
    name = "peers_" + script.removesuffix(".py")
    assert (tmp_path / f"{name}.png").stat().st_size > 1000
    return json.loads((tmp_path / f"{name}.json").read_text())


def test_taylor_green_l1_is_pysphs():
    """The L1 error of |u| is zero for the exact field and grows with a perturbation of it."""
    from taylor_green import l1_error

    g = (np.arange(20) + 0.5) / 20
    x = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    t = 0.3
    amp = np.exp(-8 * np.pi ** 2 * t / 100)
    u = amp * np.column_stack([-np.cos(2 * np.pi * x[:, 0]) * np.sin(2 * np.pi * x[:, 1]),
                               np.sin(2 * np.pi * x[:, 0]) * np.cos(2 * np.pi * x[:, 1])])
    assert l1_error(x, u, t) < 1e-12
    assert abs(l1_error(x, 1.1 * u, t) - 0.1) < 1e-12


def test_peers_taylor_green_quick(tmp_path):
    """nx = 20 to t = 0.1: L1 under 0.08, twice what PySPH's ISPH reached there (0.040; pisph 0.018 with
    the case's divergence-free source on 2026-12-15): the run uses the shipped case on PySPH's field."""
    (run,) = _quick(tmp_path, "taylor_green.py")["best"]
    assert run["resolution"] == 20 and run["particles"] == 400 and abs(run["t"] - 0.1) < 1e-9
    assert run["error"] < 0.08


def test_peers_dam_break_quick(tmp_path):
    """dx = 0.06 m to t = 0.2 s: the front within 15 % of the experiment for T <= 0.89 (measured 8.1 %;
    PySPH's schemes 6.5-24 % there)."""
    (run,) = _quick(tmp_path, "dam_break.py")["best"]
    assert run["resolution"] == 0.06 and run["steps"] > 20
    assert run["error"] < 0.15
