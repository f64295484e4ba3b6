"""pisph against PySPH on the 2D Taylor-Green vortex (L = 1, U = 1, Re = 100, t = 0 to 0.5), interleaved.

Each resolution nx (dx = 1/nx) runs pisph (`cases/taylor_green_2d.toml` at that dx) and PySPH's
`taylor_green` with its default scheme (TVF, weakly compressible), SISPH and ISPH (with its particle
shifting every step, which it needs), in turn, ``--repeat`` times. Wall time is the solver loop only
(pisph: after its first, compiling step; PySPH: its own "Run took"). The error is PySPH's own L1 at t_end
for every code: mean | |u| - |u_exact| | / mean |u_exact| over the particles, u_exact =
exp(-8 pi^2 t / Re) (-cos 2 pi x sin 2 pi y, sin 2 pi x cos 2 pi y).

    make peers-setup
    .venv/bin/python benchmarks/peers/taylor_green.py [--nx 50,100] [--repeat 2]
Writes benchmarks/results/peers_taylor_green.json and .png (or --out DIR). --quick: nx = 20 to t = 0.1.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from pisph.case import load_case  # noqa: E402
from pisph.runner import Simulation  # noqa: E402

RE = 100.0
READ_L1 = "import numpy as np, sys; d = np.load(sys.argv[1]); print(d['t'][-1], d['l1'][-1])"


def l1_error(x: np.ndarray, u: np.ndarray, t: float) -> float:
    """PySPH's taylor_green.py post-processing error, on any particle set."""
    amp = np.exp(-8.0 * np.pi ** 2 * t / RE)
    ue = amp * np.column_stack([-np.cos(2 * np.pi * x[:, 0]) * np.sin(2 * np.pi * x[:, 1]),
                                np.sin(2 * np.pi * x[:, 0]) * np.cos(2 * np.pi * x[:, 1])])
    vmag, vmag_e = np.linalg.norm(u, axis=1), np.linalg.norm(ue, axis=1)
    return float(np.mean(np.abs(vmag - vmag_e)) / np.mean(vmag_e))


def run_pisph(nx: int, t_end: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(common.ROOT / "cases" / "taylor_green_2d.toml",
                         overrides=[f"output.dir={tmp + '/run'!r}", f"time.t_end={t_end}",
                                    f"discretisation.dx={1.0 / nx!r}", f"physics.nu={1.0 / RE!r}"])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    steps, wall = common.march(sim, t_end)
    n = st.n_owned
    return {"code": f"pisph ISPH {case.scheme.ppe_source}", "resolution": nx, "wall_s": wall, "steps": steps,
            "particles": int(n),
            "t": float(st.t), "error": l1_error(st.x[:n] % 1.0, st.u[:n], st.t)}


def run_pysph(python: str, scheme: str, nx: int, t_end: float) -> dict:
    args = ["--nx", str(nx), "--re", str(RE), "--tf", str(t_end), "--scheme", scheme]
    if scheme == "isph":  # "the Taylor-Green example only works with --shift-freq=1" (pysph/sph/isph/isph.py)
        args += ["--shift-freq", "1"]
    with tempfile.TemporaryDirectory() as tmp:
        wall = common.run_pysph(python, "taylor_green", args, Path(tmp))
        res = subprocess.run([python, "-c", READ_L1, tmp + "/results.npz"], capture_output=True, text=True,
                             check=True)
        t, l1 = (float(v) for v in res.stdout.split())
        steps = max(int(p.stem.rsplit("_", 1)[1]) for p in Path(tmp).glob("*_[0-9]*.*"))
    return {"code": f"PySPH {scheme}", "resolution": nx, "wall_s": wall, "steps": steps, "t": t, "error": l1}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pysph-python", default=None, help=f"default {common.DEFAULT_PYSPH}")
    ap.add_argument("--nx", default="50,100")
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--schemes", default="tvf,sisph,isph")
    ap.add_argument("--out", type=Path, default=common.ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true", help="nx = 20 to t = 0.1, once: a smoke test")
    a = ap.parse_args(argv)
    if a.quick:
        a.nx, a.t_end, a.repeat = "20", 0.1, 1
    python = common.pysph_python(a.pysph_python)
    schemes = a.schemes.split(",") if python else []
    runs = common.interleave(a.repeat, [int(v) for v in a.nx.split(",")], lambda r: run_pisph(r, a.t_end),
                             lambda s, r: run_pysph(python, s, r, a.t_end), schemes)
    best = common.best_of(runs)
    path = common.write(a.out, "peers_taylor_green", runs, best,
                        {"t_end": a.t_end, "re": RE, "error": "PySPH's L1 of |u| at t_end"})
    print(common.table(best, "L1"))
    common.plot(best, path.with_suffix(".png"),
                f"solver wall time, s (Taylor-Green, Re = 100, to t = {a.t_end})", "L1 error of |u| at t_end")


if __name__ == "__main__":
    main()
