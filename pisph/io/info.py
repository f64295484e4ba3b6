"""``pisph info RUN``: what a run directory holds, read from its files alone."""

from __future__ import annotations

from pathlib import Path

import h5py
import tomllib

from .checkpoint import CKPT_DIR, CKPT_RE, CheckpointError, read_checkpoint, resolve
from .snapshots import SNAP_DIR, SNAP_RE, XDMF_NAME


def run_info(run_dir) -> str:
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run directory")
    out = [f"run directory {run}"]
    case = run / "case.toml"
    if case.is_file():
        c = tomllib.loads(case.read_text())
        disc = c.get("discretisation", {})
        out.append(f"  case {c.get('case', {}).get('name', '?')}: dim {c.get('case', {}).get('dim', '?')}, "
                   f"dx = {disc.get('dx', '?')} m, t_end = {c.get('time', {}).get('t_end', '?')} s")
    else:
        out.append("  no case.toml: not a pisph run directory?")
    out += _snapshots(run) + _checkpoints(run) + _last_progress(run)
    return "\n".join(out)


def _snapshots(run: Path) -> list[str]:
    snaps = sorted(p for p in (run / SNAP_DIR).glob("snap_*.h5") if SNAP_RE.fullmatch(p.name))
    if not snaps:
        return ["  snapshots: none"]
    times = []
    for p in (snaps[0], snaps[-1]):
        with h5py.File(p, "r") as f:
            times.append((float(f.attrs["t"]), int(f.attrs["n"])))
    index = "indexed in " + XDMF_NAME if (run / XDMF_NAME).is_file() else f"no {XDMF_NAME}"
    return [f"  snapshots: {len(snaps)}, t = {times[0][0]:.6g} .. {times[1][0]:.6g} s, "
            f"{times[1][1]} particles in the last ({index})"]


def _checkpoints(run: Path) -> list[str]:
    ckdir = run / CKPT_DIR
    files = sorted(p for p in ckdir.glob("ckpt_*.h5") if CKPT_RE.fullmatch(p.name)) if ckdir.is_dir() else []
    if not files:
        return ["  checkpoints: none (a restart is not possible)"]
    lines = ["  checkpoints:"]
    try:
        latest = resolve(run).name
    except CheckpointError as e:
        latest = None
        lines.append(f"    latest pointer: {e}")
    for p in files:
        try:
            st, _ = read_checkpoint(p)  # verifies every checksum
            with h5py.File(p, "r") as f:
                ranks = len(f["x"].attrs.get("part_sizes", [1]))
            state = (f"step {st.step}, t = {st.t:.6g} s, {st.n_owned} particles, written by {ranks} rank(s), "
                     "checksums ok")
        except CheckpointError as e:
            state = f"UNUSABLE: {e}"
        lines.append(f"    {p.name}{' (latest)' if p.name == latest else ''}: {state}")
    return lines


def _last_progress(run: Path) -> list[str]:
    log = run / "run.log"
    if not log.is_file():
        return ["  run.log: none"]
    lines = log.read_text(errors="replace").splitlines()
    last = [ln for ln in lines if " step " in ln or "finished" in ln or "stopped" in ln]
    return ["  last log line: " + (last[-1].split(" ", 2)[-1] if last else "(no progress yet)")]
