"""What a scene skips: the cost of one step with and without each optional module.

The scene is the demo's 3D scour flume (cases/cylinder_scour_demo.toml: inlet and outlet, SPS, shifting,
an erodible bed over dormant layers round a pile). Each variant switches one module off (or, for the
dormant bed, doubles it), runs the same steps, and reports milliseconds per step and microseconds per
particle-step. In the full scene the open boundaries' and the erosion's own calls are timed as well, so
their share of the step is measured directly rather than as a difference of two noisy runs. A scene that
lacks a module never builds it (``stepper.openbc`` and ``stepper.erosion`` are None, SPS and shifting
are not called): that is checked, and its cost is zero by construction.

    .venv/bin/python benchmarks/skip.py [--steps 20] [--quick] [--out DIR]

Writes DIR/skip.json and DIR/skip.png (DIR: benchmarks/results).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from pisph import kinds
from pisph.case import case_from_dict, tomllib
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "cylinder_scour_demo.toml"
#: each variant: (label, overrides, drop the [sediment] section)
VARIANTS = (
    ("full scene", [], False),
    ("laminar (no SPS)", ['physics.turbulence="laminar"'], False),
    ("no shifting", ['scheme.shifting="none"'], False),
    ("fixed bed (no sediment)", [], True),
    ("dormant bed twice as deep", ["sediment.bed_depth=0.9"], False),
)
HOOKS = {"openbc": ("initialise", "advance", "dirichlet", "exchange"),
         "erosion": ("erode", "update_normals", "settling_drift")}


def _time_hooks(obj, names, acc: dict, key: str) -> None:
    """Wrap ``obj``'s methods ``names`` so that their wall time adds up in ``acc[key]``."""
    for name in names:
        f = getattr(obj, name)

        def timed(*a, _f=f, **kw):
            t0 = time.perf_counter()
            try:
                return _f(*a, **kw)
            finally:
                acc[key] += time.perf_counter() - t0

        setattr(obj, name, timed)


def measure(overrides: list[str], drop_sediment: bool, steps: int, quick: bool) -> dict:
    data = tomllib.loads(CASE.read_text(encoding="utf-8"))
    if drop_sediment:
        data.pop("sediment")
    with tempfile.TemporaryDirectory() as tmp:
        out = [f"output.dir={tmp + '/run'!r}", "output.log_every=100000"]
        quick_set = ["discretisation.dx=0.075"] if quick else []
        case = case_from_dict(data, source=str(CASE), overrides=[*out, *quick_set, *overrides])
        sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
        st, stp = sim.state, sim.stepper
        hooks = dict.fromkeys(HOOKS, 0.0)
        for key, names in HOOKS.items():
            obj = getattr(stp, key)
            if obj is not None:
                _time_hooks(obj, names, hooks, key)
        for _ in range(2):  # numba compilation, PETSc start-up and the first erosion stay out
            stp.step(st)
        hooks.update(dict.fromkeys(hooks, 0.0))
        ps = 0
        t0 = time.perf_counter()
        for _ in range(steps):
            stp.step(st)
            ps += st.n_owned
        wall = time.perf_counter() - t0
        dormant = int((st.kind[: st.n_owned] == kinds.DORMANT).sum())
        return {"particles": int(st.n_owned), "dormant": dormant, "steps": steps, "wall_s": wall,
                "ms_per_step": 1e3 * wall / steps, "us_per_particle_step": 1e6 * wall / ps,
                "built": {"sps": stp.sps, "shifting": bool(stp.shift), "openbc": stp.openbc is not None,
                          "erosion": stp.erosion is not None},
                "hook_share": {k: v / wall for k, v in hooks.items()}}


def plot(results: list[dict], path: Path, meta: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    labels = [r["label"] for r in results]
    ms = [r["ms_per_step"] for r in results]
    ax.barh(range(len(results)), ms, color="0.7")
    full = results[0]
    for key, colour in (("openbc", "tab:blue"), ("erosion", "tab:orange")):
        ax.barh(0, full["ms_per_step"] * full["hook_share"][key], color=colour,
                left=full["ms_per_step"] * (full["hook_share"]["openbc"] if key == "erosion" else 0.0),
                label=f"{key} in the full scene")
    for k, r in enumerate(results):
        ax.text(r["ms_per_step"] * 1.01, k, f"{r['ms_per_step']:.0f} ms, {r['particles']} particles "
                f"({r['dormant']} dormant), {r['us_per_particle_step']:.1f} us/particle-step", va="center",
                fontsize=7)
    ax.set_yticks(range(len(results)), labels)
    ax.invert_yaxis()
    ax.set_xlim(0, max(ms) * 2.5)
    ax.set_xlabel("wall time per step (ms)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    ax.set_title(f"{meta['machine']}, {meta['date']}: benchmarks/skip.py", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="coarser and 3 steps, for a smoke test")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = ap.parse_args()
    steps = 3 if a.quick else a.steps
    results = []
    for label, overrides, drop in VARIANTS:
        r = measure(overrides, drop, steps, a.quick)
        r["label"] = label
        results.append(r)
        print(f"{label:28s} {r['ms_per_step']:8.1f} ms/step  {r['us_per_particle_step']:6.2f} us/particle-"
              f"step  {r['particles']} particles ({r['dormant']} dormant); built {r['built']}; "
              + " ".join(f"{k} {100 * v:.1f}%" for k, v in r["hook_share"].items()), flush=True)
    meta = {"machine": platform.node(), "python": platform.python_version(), "case": str(CASE.name),
            "quick": a.quick, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "skip.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")
    plot(results, a.out / "skip.png", meta)


if __name__ == "__main__":
    main()
