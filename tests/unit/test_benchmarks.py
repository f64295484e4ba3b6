"""The benchmark scripts' quick modes, so that they cannot rot (their figures are for people: speed is
measured there, never asserted here). What the quick run must show is structural and could fail: each
variant builds exactly the modules it keeps, a fixed bed has no dormant particles and a deeper one more."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_skip_benchmark_quick(tmp_path):
    results = {r["label"]: r for r in _quick(tmp_path, "skip.py")["results"]}
    full = results["full scene"]
    assert full["built"] == {"sps": True, "shifting": True, "openbc": True, "erosion": True}
    assert results["laminar (no SPS)"]["built"]["sps"] is False
    assert results["no shifting"]["built"]["shifting"] is False
    fixed = results["fixed bed (no sediment)"]
    assert fixed["built"]["erosion"] is False and fixed["dormant"] == 0
    assert fixed["hook_share"]["erosion"] == 0
    deep = results["dormant bed twice as deep"]
    assert deep["dormant"] > full["dormant"] > 0
    assert 0 < full["hook_share"]["openbc"] < 1 and 0 < full["hook_share"]["erosion"] < 1


def _quick(tmp_path, script: str, *args: str) -> dict | list:
    cmd = [sys.executable, str(ROOT / "benchmarks" / script), "--quick", "--out", str(tmp_path), *args]
    subprocess.run(cmd, check=True, cwd=ROOT, timeout=600, stdout=subprocess.DEVNULL)
    name = script.removesuffix(".py")
    if name != "accuracy_vs_cost":  # one figure per case there
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    return json.loads((tmp_path / f"{name}.json").read_text())


def test_throughput_benchmark_quick(tmp_path):
    """Both cases run; the phases cover the step (shares sum to 1) and the PPE share is among them."""
    for r in _quick(tmp_path, "throughput.py", "--steps-3d", "2")["results"]:
        assert r["steps"] > 0 and r["particle_steps_per_s"] > 0
        assert sum(r["phase_share"].values()) == pytest.approx(1.0) and 0 < r["ppe_share"] < 1


def test_stability_benchmark_quick(tmp_path):
    """A resting tank stays at rest for 0.1 s with either source: no stop, pressure within 2 % of
    hydrostatic (the verification case's tolerance), drift under half a spacing."""
    for r in _quick(tmp_path, "stability.py"):
        assert r["failure"] is None and r["steps"] > 10, r["failure"]
        assert max(r["p_err"][-10:]) < 0.02 and max(r["drift_dx"]) < 0.5


def test_accuracy_vs_cost_quick(tmp_path):
    """Every case, scheme and spacing ran to its end or stopped with a message saying when; the default
    scheme never stops, and its error is finite, with an observed order and a Pareto verdict."""
    report = _quick(tmp_path, "accuracy_vs_cost.py", "--cases", "taylor_green_2d,dam_break_2d")
    for name, c in report["cases"].items():
        assert (tmp_path / f"accuracy_{name}.png").stat().st_size > 1000
        for label, rows in c["runs"].items():
            for r in rows:
                if r["failure"] is None:
                    assert r["error"] > 0 and r["wall_s"] > 0, (name, label, r)
                else:
                    assert "step" in r["failure"] and r["error"] != r["error"], (name, label, r)
        default = c["runs"]["hs_ecs (default)"]
        assert all(r["failure"] is None for r in default)
        assert math.isfinite(c["order"]["hs_ecs (default)"])
        assert isinstance(c["pareto"]["on_front"], bool)
