"""Surviving a time limit: SIGTERM / SIGUSR1 end the current step, write a checkpoint and exit 0 (issue
"HPC workflow", item 2); the restart continues the same run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pisph.case import load_case
from pisph.io.checkpoint import read_checkpoint
from pisph.runner import Simulation

ROOT = Path(__file__).resolve().parents[2]
SET = ["--set", "time.t_end=0.8", "--set", "solver.rtol=1e-12", "--set", "solver.atol=1e-14",
       "--set", "output.log_every=10"]


def test_sigterm_in_process_stops_with_a_checkpoint(tmp_path):
    case = load_case(ROOT / "cases/hydrostatic_2d.toml", quick=True,
                     overrides=[f"output.dir={str(tmp_path / 'run')!r}", "time.t_end=50.0"])
    sim = Simulation(case, overwrite=True, quiet=True, write_output=False)
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
    res = sim.run()
    assert res.stopped_by == signal.SIGTERM and 0 < res.steps and res.state.t < 50.0
    saved, _ = read_checkpoint(tmp_path / "run")
    assert saved.step == res.state.step
    np.testing.assert_array_equal(saved.x, res.state.x[: res.state.n_owned])
    # the handlers are put back after the run
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def mpirun(n, out: Path, *extra) -> list[str]:
    return ["mpirun", "--oversubscribe", "-n", str(n), sys.executable, "-m", "pisph.cli", "run",
            "cases/hydrostatic_2d.toml", "--quick", "--set", f"output.dir={str(out)!r}", *SET, *extra]


def env():
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                OMPI_MCA_rmaps_base_oversubscribe="1")


def send(proc, how: str) -> int:
    """``usr1``: to mpirun, which forwards it (SLURM's --signal=USR1@T through mpirun); ``term``: SIGTERM
    to each rank, as srun delivers it at the time limit (mpirun itself would report its own death)."""
    if how == "usr1":
        proc.send_signal(signal.SIGUSR1)
        return signal.SIGUSR1
    ranks = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(ranks) == 2, ranks
    for pid in ranks:
        os.kill(int(pid), signal.SIGTERM)
    return signal.SIGTERM


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    ref = tmp_path_factory.mktemp("ref") / "run"
    subprocess.run(mpirun(2, ref), cwd=ROOT, env=env(), check=True, capture_output=True, timeout=300)
    return read_checkpoint(ref)[0]


@pytest.mark.parametrize("how", ["usr1", "term"])
def test_two_rank_run_survives_the_signal_and_restarts(tmp_path, how, uninterrupted):
    """Both ranks finish the step, checkpoint together and exit 0; `--restart latest` then reaches the
    uninterrupted run's final state (1e-6 relative, as across rank counts: the restart rebuilds the
    preconditioner where the uninterrupted run reused it)."""
    run = tmp_path / "run"
    proc = subprocess.Popen(mpirun(2, run), cwd=ROOT, env=env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until the run is stepping
        log = run / "run.log"
        if log.exists() and "step     40" in log.read_text():
            break
        time.sleep(0.05)
    signum = send(proc, how)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    assert f"stopped by signal {int(signum)}" in out
    stopped, _ = read_checkpoint(run)
    final = uninterrupted
    assert 0 < stopped.step < final.step, (stopped.step, final.step)
    subprocess.run(mpirun(2, run, "--restart", "latest"), cwd=ROOT, env=env(), check=True,
                   capture_output=True, timeout=300)
    again, _ = read_checkpoint(run)
    assert again.step == final.step and again.t == final.t
    oa, of = np.argsort(again.gid), np.argsort(final.gid)
    for k in ("x", "u", "p"):
        a, f = getattr(again, k)[oa], getattr(final, k)[of]
        assert np.abs(a - f).max() <= 1e-6 * np.abs(f).max(), k
