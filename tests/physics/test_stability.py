"""The stress test of the suite: the 2D resting tank for 2 000 steps (benchmarks/stability.py's run; its
full mode runs 20 000). Still water must stay still: what grows here is numerical noise."""

import sys

import numpy as np

from .runs import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))


def test_resting_tank_2000_steps():
    """hydrostatic_2d at dx = 0.02 m, dt = 0.002 s, 4 s: 2 000 steps with the default HS-ECS source.
    Pressure within 2 % of rho g (H - z) at every step (the tank's criterion; measured at most 0.95 %, at
    the start, then 0.11 %), the spurious kinetic energy below 1e-8 M g H over the second half (measured
    3.5e-10; an unstable projection grows it exponentially past that) and below 1e-6 throughout (2.2e-7
    at the start), and no particle further than 0.5 dx from where it started (0.03 dx)."""
    from stability import run

    r = run("cases/hydrostatic_2d.toml", "hs_ecs", 4.0)
    assert r["failure"] is None and r["steps"] >= 2000, r["failure"]
    t, ke, p_err = (np.asarray(r[k]) for k in ("t", "ke_rel", "p_err"))
    assert p_err.max() < 0.02
    assert ke.max() < 1e-6 and ke[t > 2.0].max() < 1e-8, (ke.max(), ke[t > 2.0].max())
    assert max(r["drift_dx"]) < 0.5
