"""pisph against PySPH on the 2D dam break (column 1 m x 2 m in a 4 m tank, t = 0 to 0.6 s), interleaved.

Each resolution runs pisph (`cases/dam_break_2d.toml` at that dx) and PySPH's `dam_break_2d` with its
default weakly-compressible scheme, SISPH and IISPH, in turn, ``--repeat`` times. Wall time is the solver
loop only: pisph's after its first (compiling) step, PySPH's own "Run took" (after Cython compilation and
set-up). The error is the same for every code: the largest |Z/Z_exp - 1| of the surge front against
Koshizuka & Oka's experiment (tests/data/koshizuka_oka_1996_exp.csv) for T = t sqrt(2g/L) <= 2.5.

    make peers-setup                               # PySPH 1.0b2 in .peers-venv (../shared/PEERS.md)
    .venv/bin/python benchmarks/peers/dam_break.py [--dx 0.03,0.015] [--repeat 2]
Writes benchmarks/results/peers_dam_break.json and .png (or --out DIR). --quick: dx = 0.06 m, to 0.2 s.
"""

from __future__ import annotations

import argparse
import glob
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from pisph import kinds  # noqa: E402
from pisph.case import load_case  # noqa: E402
from pisph.runner import Simulation  # noqa: E402

DATA = common.ROOT / "tests" / "data" / "koshizuka_oka_1996_exp.csv"
G, L = 9.81, 1.0
#: PySPH's output interval in steps at dx = 0.03 m (its step scales with dx): ~60 snapshots to t = 0.6 s for
#: the front, whose writing is part of its "Run took" (a few ms each)
PFREQ = {"wcsph": 50, "sisph": 10, "iisph": 10}

#: the front of each PySPH output file, read under PySPH's interpreter
PYSPH_FRONT = r"""
import json, sys, glob
from pysph.solver.utils import load
out = []
for f in sorted(glob.glob(sys.argv[1] + "/*_[0-9]*.hdf5") + glob.glob(sys.argv[1] + "/*_[0-9]*.npz")):
    d = load(f)
    out.append((float(d["solver_data"]["t"]), float(d["arrays"]["fluid"].x.max())))
print(json.dumps(sorted(out)))
"""


def front_error(t, xmax) -> float:
    ref = np.loadtxt(DATA, delimiter=",", comments="#", skiprows=3)
    T = np.asarray(t) * np.sqrt(2 * G / L)
    ref = ref[(ref[:, 0] > 0) & (ref[:, 0] <= min(2.5, T.max()))]
    if not len(ref):
        return float("nan")
    return float(np.max(np.abs(np.interp(ref[:, 0], T, np.asarray(xmax) / L) / ref[:, 1] - 1)))


def run_pisph(dx: float, t_end: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(common.ROOT / "cases" / "dam_break_2d.toml",
                         overrides=[f"output.dir={tmp + '/run'!r}", f"time.t_end={t_end}",
                                    f"discretisation.dx={dx}"])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    front = lambda: st.x[st.kind[: st.n_owned] == kinds.FLUID, 0].max()  # noqa: E731
    t, xm = [0.0], [front()]
    steps, wall = common.march(sim, t_end, lambda: (t.append(st.t), xm.append(front())))
    return {"code": f"pisph ISPH {case.scheme.ppe_source}", "resolution": dx, "wall_s": wall, "steps": steps,
            "fluid_particles": int(np.count_nonzero(st.kind[: st.n_owned] == kinds.FLUID)),
            "error": front_error(t, xm)}


def run_pysph(python: str, scheme: str, dx: float, t_end: float) -> dict:
    pfreq = max(1, round(PFREQ.get(scheme, 10) * 0.03 / dx))
    args = ["--dx", str(dx), "--tf", str(t_end), "--pfreq", str(pfreq)]
    if scheme != "wcsph":
        args += ["--scheme", scheme]
    with tempfile.TemporaryDirectory() as tmp:
        wall = common.run_pysph(python, "dam_break_2d", args, Path(tmp))
        files = glob.glob(tmp + "/*_[0-9]*.*")
        steps = max(int(Path(f).stem.rsplit("_", 1)[1]) for f in files)
        fr = subprocess.run([python, "-c", PYSPH_FRONT, tmp], capture_output=True, text=True, timeout=600)
        pts = json.loads(fr.stdout) if fr.returncode == 0 and fr.stdout.strip() else []
    err = front_error([p[0] for p in pts], [p[1] for p in pts]) if len(pts) > 2 else float("nan")
    return {"code": f"PySPH {scheme}", "resolution": dx, "wall_s": wall, "steps": steps, "error": err}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pysph-python", default=None, help=f"default {common.DEFAULT_PYSPH}")
    ap.add_argument("--dx", default="0.03,0.015")
    ap.add_argument("--t-end", type=float, default=0.6)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--schemes", default="wcsph,sisph,iisph")
    ap.add_argument("--out", type=Path, default=common.ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true", help="dx = 0.06 m to t = 0.2 s, once: a smoke test")
    a = ap.parse_args(argv)
    if a.quick:
        a.dx, a.t_end, a.repeat = "0.06", 0.2, 1
    python = common.pysph_python(a.pysph_python)
    schemes = a.schemes.split(",") if python else []
    runs = common.interleave(a.repeat, [float(v) for v in a.dx.split(",")], lambda r: run_pisph(r, a.t_end),
                             lambda s, r: run_pysph(python, s, r, a.t_end), schemes)
    best = common.best_of(runs)
    path = common.write(a.out, "peers_dam_break", runs, best,
                        {"t_end": a.t_end, "error": "max |Z/Z_exp - 1|, Koshizuka & Oka (1996), T <= 2.5"})
    print(common.table(best, "front error"))
    common.plot(best, path.with_suffix(".png"), f"solver wall time, s (2D dam break to t = {a.t_end} s)",
                "max surge-front error vs experiment")


if __name__ == "__main__":
    main()
