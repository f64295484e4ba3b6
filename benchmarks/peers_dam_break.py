"""pisph against PySPH on the 2D dam break (dx = 0.03 m, t = 0 to 0.6 s), in one script, interleaved.

This machine's speed drifts by up to 2.5x within an hour (../shared/PEERS.md), so only ratios measured in
the same script count. Each code runs ``--repeat`` times in turn; wall time is the solver loop only
(pisph: after its first, compiling step; PySPH: its own "Run took" figure, after Cython compilation and
set-up). The surge front of every run is compared with Koshizuka & Oka (1996) for T <= 2.5.

PySPH lives in its own venv (../shared/PEERS.md has the recipe):
    python3 -m venv /tmp/peers-venv && /tmp/peers-venv/bin/pip install pysph==1.0b2 matplotlib scipy
    .venv/bin/python benchmarks/peers_dam_break.py --pysph-python /tmp/peers-venv/bin/python
Writes benchmarks/results/peers_dam_break.json and .png.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from pisph import kinds
from pisph.case import load_case
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
DATA = ROOT / "tests" / "data" / "koshizuka_oka_1996_exp.csv"
G, L = 9.81, 1.0

PYSPH_FRONT = r"""
import json, sys, glob
from pysph.solver.utils import load
out = []
files = glob.glob(sys.argv[1] + "/dam_break_2d_*.hdf5") + glob.glob(sys.argv[1] + "/dam_break_2d_*.npz")
for f in sorted(files):
    d = load(f)
    out.append((float(d["solver_data"]["t"]), float(d["arrays"]["fluid"].x.max())))
print(json.dumps(sorted(out)))
"""


def front_error(t, xmax, col_width=L):
    ref = np.loadtxt(DATA, delimiter=",", comments="#", skiprows=3)
    T = np.asarray(t) * np.sqrt(2 * G / col_width)
    Z = np.asarray(xmax) / col_width
    ref = ref[(ref[:, 0] > 0) & (ref[:, 0] <= min(2.5, T.max()))]
    return float(np.max(np.abs(np.interp(ref[:, 0], T, Z) / ref[:, 1] - 1)))


def run_pisph() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        case = load_case(ROOT / "cases" / "dam_break_2d.toml",
                         overrides=[f"output.dir={tmp + '/run'!r}", "time.t_end=0.6"])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    st = sim.state
    fl = lambda: st.x[st.kind[: st.n_owned] == kinds.FLUID, 0].max()  # noqa: E731
    t, xm = [0.0], [fl()]
    sim.stepper.step(st)
    t.append(st.t)
    xm.append(fl())
    steps, t0 = 1, time.perf_counter()
    while st.t < 0.6 - 1e-12:
        sim.stepper.step(st)
        steps += 1
        t.append(st.t)
        xm.append(fl())
    wall = time.perf_counter() - t0
    return {"code": "pisph (ISPH, HS-ECS)", "wall_s": wall, "steps": steps, "particles": int(st.n_owned),
            "front_error": front_error(t, xm, sim.scene.info["column_width"])}


def run_pysph(python: str, scheme: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [python, "-m", "pysph.examples.dam_break_2d", "--dx", "0.03", "--tf", "0.6", "-d", tmp]
        if scheme != "wcsph":
            cmd += ["--scheme", scheme]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if res.returncode != 0:
            raise RuntimeError(f"PySPH {scheme} failed: {res.stderr[-2000:]}")
        wall = float(re.search(r"Run took: ([0-9.]+) secs", res.stdout).group(1))
        names = " ".join(p.name for p in Path(tmp).iterdir())
        steps = sorted(int(m) for m in re.findall(r"dam_break_2d_(\d+)\.", names))
        fr = subprocess.run([python, "-c", PYSPH_FRONT, tmp], capture_output=True, text=True, timeout=600)
        pts = json.loads(fr.stdout) if fr.returncode == 0 and fr.stdout.strip() else []
    err = front_error([p[0] for p in pts], [p[1] for p in pts]) if len(pts) > 2 else float("nan")
    return {"code": f"PySPH 1.0b2 {scheme}", "wall_s": wall, "steps": int(steps[-1]) if steps else None,
            "front_error": err}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pysph-python", default="/tmp/peers-venv/bin/python")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--schemes", default="wcsph,sisph")
    a = ap.parse_args()
    runs = []
    for _ in range(a.repeat):
        runs.append(run_pisph())
        for s in a.schemes.split(","):
            runs.append(run_pysph(a.pysph_python, s))
    best = {}
    for r in runs:
        b = best.setdefault(r["code"], r)
        if r["wall_s"] < b["wall_s"]:
            best[r["code"]] = r
    ref = best["pisph (ISPH, HS-ECS)"]["wall_s"]
    for r in best.values():
        r["wall_ratio_to_pisph"] = r["wall_s"] / ref
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "peers_dam_break.json").write_text(json.dumps({"runs": runs, "best": best}, indent=2))
    for r in best.values():
        print(f"{r['code']:24s} wall {r['wall_s']:6.2f} s  ({r['wall_ratio_to_pisph']:.2f}x pisph)  "
              f"steps {r['steps']}  front error vs experiment (T <= 2.5) {100 * r['front_error']:.1f} %")
    _plot(best, OUT / "peers_dam_break.png")


def _plot(best, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in best.values():
        ax.scatter(r["wall_s"], 100 * r["front_error"], label=r["code"])
    ax.set_xscale("log")
    ax.set_xlabel("solver wall time, s (2D dam break, dx = 0.03 m, t = 0.6 s)")
    ax.set_ylabel("max surge-front error, %")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
