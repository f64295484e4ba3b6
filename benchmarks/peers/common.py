"""What the peer comparisons share: running PySPH in its own interpreter, best-of-repeats, ratios, output.

These machines' speed drifts by up to 2.5x within an hour (../shared/PEERS.md): the codes run in turn,
``--repeat`` times, in one script, and only the ratios of one run count.
"""

from __future__ import annotations

import datetime
import json
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("pysph_driver.py")
#: where `make peers-setup` puts PySPH (benchmarks/peers/setup.sh)
DEFAULT_PYSPH = ROOT / ".peers-venv" / "bin" / "python"


def pysph_python(path: str | None) -> str | None:
    """The PySPH interpreter, or None (with a note) when it is not installed: the pisph side still runs."""
    exe = Path(path) if path else DEFAULT_PYSPH
    if exe.exists() and subprocess.run([str(exe), "-c", "import pysph"], capture_output=True).returncode == 0:
        return str(exe)
    print(f"PySPH not found at {exe} (make peers-setup installs it): running the pisph side only")
    return None


def march(sim, t_end: float, record=None) -> tuple[int, float]:
    """Step a pisph Simulation to t_end as `pisph run` does (landing on it); (steps, wall s) without the
    first step, in which numba compiles. ``record()`` is called after every step."""
    from pisph.runner import last_steps

    st = sim.state
    steps, t0 = 0, None
    while st.t < t_end * (1 - 1e-12):
        st.dt = last_steps(st.dt, t_end - st.t)
        sim.stepper.step(st)
        steps += 1
        if record:
            record()
        if t0 is None:
            t0 = time.perf_counter()
    return steps, time.perf_counter() - t0


class PeerFailed(RuntimeError):
    """A PySPH run that stopped (PySPH's default dam break segfaults at some resolutions): recorded."""


def run_pysph(python: str, example: str, args: list[str], out: Path, timeout: float = 3600) -> float:
    """Run one PySPH example into ``out``; its own "Run took" figure (after Cython compilation and set-up)."""
    res = subprocess.run([python, str(DRIVER), example, *args, "-d", str(out)], capture_output=True,
                         text=True, timeout=timeout)
    found = re.search(r"Run took: ([0-9.]+) secs", res.stdout)
    if res.returncode != 0 or not found:
        last = [ln for ln in (res.stderr or res.stdout).strip().splitlines() if ln.strip()][-3:]
        raise PeerFailed(f"PySPH {example} {' '.join(args)} exited with {res.returncode}: {' | '.join(last)}")
    return float(found.group(1))


def interleave(repeat: int, resolutions: list, pisph_run, pysph_run, schemes: list[str]) -> list[dict]:
    """pisph, then each PySPH scheme, at each resolution, ``repeat`` times round; a PySPH run that fails
    is recorded with its message (wall time None), the others go on."""
    runs = []
    for _ in range(repeat):
        for res in resolutions:
            runs.append(pisph_run(res))
            for s in schemes:
                try:
                    runs.append(pysph_run(s, res))
                except PeerFailed as e:
                    print(e)
                    runs.append({"code": f"PySPH {s}", "resolution": res, "wall_s": None, "steps": None,
                                 "error": float("nan"), "failure": str(e)})
    return runs


def best_of(runs: list[dict], key=("code", "resolution")) -> list[dict]:
    """The fastest repeat of each (code, resolution) that ran, or its failure, with its wall time and error
    relative to pisph's."""
    best: dict[tuple, dict] = {}
    for r in runs:
        k = tuple(r[n] for n in key)
        if k not in best or best[k]["wall_s"] is None or (r["wall_s"] is not None
                                                          and r["wall_s"] < best[k]["wall_s"]):
            best[k] = dict(r)
    for r in best.values():
        ref = [b for b in best.values()
               if b["code"].startswith("pisph") and b["resolution"] == r["resolution"]]
        ok = ref and r["wall_s"] is not None
        r["wall_ratio_to_pisph"] = r["wall_s"] / ref[0]["wall_s"] if ok else None
        r["error_ratio_to_pisph"] = r["error"] / ref[0]["error"] if ok and ref[0]["error"] else None
    return list(best.values())


def write(out: Path, name: str, runs: list[dict], best: list[dict], extra: dict) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": name, "date": datetime.datetime.now().isoformat(timespec="seconds"),
           "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                      f"{shutil.os.cpu_count()} cores",
           "command": " ".join([Path(sys.executable).name, *sys.argv]), **extra, "runs": runs, "best": best}
    path = out / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(path)
    return path


def table(best: list[dict], error_name: str) -> str:
    lines = []
    for r in sorted(best, key=lambda r: (r["resolution"], not r["code"].startswith("pisph"), r["code"])):
        if r["wall_s"] is None:
            lines.append(f"{r['resolution']:>10}  {r['code']:28s} FAILED: {r['failure'][-120:]}")
            continue
        ratio = "" if r["wall_ratio_to_pisph"] is None else f" ({r['wall_ratio_to_pisph']:.2f}x pisph)"
        lines.append(f"{r['resolution']:>10}  {r['code']:28s} wall {r['wall_s']:8.2f} s{ratio:18s} "
                     f"steps {r['steps']!s:>6}  {error_name} {r['error']:.4g}")
    return "\n".join(lines)


def plot(best: list[dict], path: Path, xlabel: str, ylabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for code in sorted({r["code"] for r in best}):
        pts = sorted((r["wall_s"], r["error"], r["resolution"]) for r in best
                     if r["code"] == code and r["wall_s"] is not None)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=code)
        for w, e, res in pts:
            ax.annotate(str(res), (w, e), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path.with_suffix(".png.tmp"), dpi=110, format="png")
    path.with_suffix(".png.tmp").replace(path)
