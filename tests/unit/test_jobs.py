"""Job templates are valid bash and ask SLURM for consistent resources."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
JOBS = sorted((ROOT / "jobs").glob("*.sbatch"))


@pytest.mark.parametrize("path", JOBS, ids=[p.name for p in JOBS])
def test_template_parses_and_is_consistent(path):
    assert subprocess.run(["bash", "-n", str(path)], capture_output=True).returncode == 0
    text = path.read_text()
    ntasks = int(re.search(r"#SBATCH --ntasks=(\d+)", text).group(1))
    nodes = int(re.search(r"#SBATCH --nodes=(\d+)", text).group(1))
    assert 1 <= nodes <= ntasks
    assert re.search(r"#SBATCH --time=\d{2}:\d{2}:\d{2}", text)
    per_node = re.search(r"#SBATCH --ntasks-per-node=(\d+)", text)
    if per_node:  # written by pisph job
        assert nodes * int(per_node.group(1)) == ntasks
        case = re.search(r"pisph run (cases/\S+\.toml)", text).group(1)
        assert (ROOT / case).exists(), case


def _job(tmp_path, *args):
    from pisph.cli import main

    out = tmp_path / "job.sbatch"
    rc = main(["job", "cases/erosion_channel_2d.toml", "--output", str(out), *args])
    return rc, out


def test_pisph_job_renders_a_valid_script(tmp_path, capsys):
    rc, out = _job(tmp_path, "--nodes", "1", "--ntasks-per-node", "2", "--time", "00:30:00", "--partition",
                   "cpu", "--account", "proj1", "--set", "time.t_end=1.0")
    assert rc == 0, capsys.readouterr().err
    text = out.read_text()
    assert subprocess.run(["bash", "-n", str(out)], capture_output=True).returncode == 0
    for line in ("#SBATCH --nodes=1", "#SBATCH --ntasks=2", "#SBATCH --ntasks-per-node=2",
                 "#SBATCH --time=00:30:00", "#SBATCH --partition=cpu", "#SBATCH --account=proj1"):
        assert line in text
    assert "--set time.t_end=1.0" in text and "srun --cpu-bind=cores" in text
    # run a second time: refused unless --overwrite
    assert _job(tmp_path, "--nodes", "1", "--ntasks-per-node", "2", "--time", "00:30:00")[0] == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--nodes", "0", "--ntasks-per-node", "2", "--time", "01:00:00"], "must be >= 1"),
    (["--nodes", "1", "--ntasks-per-node", "2", "--time", "90 minutes"], "allowed: HH:MM:SS"),
    (["--nodes", "1", "--ntasks-per-node", "2", "--time", "00:05:00"], "allowed: --time >= 00:10:00"),
    (["--nodes", "2", "--ntasks-per-node", "4", "--time", "01:00:00"], "particles per rank"),
    (["--nodes", "1", "--ntasks-per-node", "2", "--time", "01:00:00", "--launcher", "aprun"], "srun, mpirun"),
])
def test_pisph_job_refuses_impossible_requests(tmp_path, capsys, args, message):
    rc, out = _job(tmp_path, *args)
    assert rc == 2 and not out.exists()
    assert message in capsys.readouterr().err


def test_pisph_job_warns_when_the_request_is_short(tmp_path, capsys):
    """A run longer than the limit is allowed (it requeues itself) but said; the estimate is the particle
    count times the steps over the measured per-rank throughput."""
    from pisph.case import load_case
    from pisph.jobs import Request, estimate

    case = load_case("cases/erosion_channel_2d.toml", overrides=["time.t_end=2000.0"])
    est = estimate(case, Request(1, 1, "00:10:00"))
    assert est.particles > 1000 and est.steps > 100000
    rc, _ = _job(tmp_path, "--nodes", "1", "--ntasks-per-node", "1", "--time", "00:10:00", "--set",
                 "time.t_end=2000.0")
    assert rc == 0 and "requeue itself" in capsys.readouterr().err


def test_the_header_command_writes_the_same_script(tmp_path, capsys):
    """A script's "Written by" line is the whole command: run again, it gives the same script (the
    convergence run's script was once rewritten under the base case's name, its --name lost)."""
    import shlex

    from pisph.cli import main

    first = tmp_path / "a.sbatch"
    args = ["cases/erosion_channel_2d.toml", "--nodes", "1", "--ntasks-per-node", "2", "--time", "00:30:00",
            "--partition", "cpu", "--account", "proj 1", "--mem-per-node", "16", "--launcher", "mpirun",
            "--name", "channel_fine", "--set", "time.t_end=1.0"]
    assert main(["job", *args, "--output", str(first)]) == 0, capsys.readouterr().err
    header = next(ln for ln in first.read_text().splitlines() if ln.startswith("# Written by: pisph job "))
    again = shlex.split(header.removeprefix("# Written by: pisph job "))
    assert again[again.index("--name") + 1] == "channel_fine"
    second = tmp_path / "b.sbatch"
    assert main(["job", *again, "--output", str(second)]) == 0, capsys.readouterr().err
    assert second.read_text() == first.read_text()


def test_a_large_3d_case_is_estimated_at_the_boomeramg_throughput():
    """The paper's flume goes to BoomerAMG (over linalg.AUTO_AMG_FROM_3D unknowns), which costs twice
    Jacobi's rate a particle-step; the coarse flume, under it, keeps the Jacobi rate. Rank 0's node also
    holds the whole scene at start-up."""
    from pisph import jobs
    from pisph.case import load_case

    req = jobs.Request(1, 4, "01:00:00")
    for name, rate in (("roulund2005_fixed_bed", jobs.COST_PER_RANK_AMG_3D),
                       ("roulund2005_coarse", jobs.COST_PER_RANK[3])):
        est = jobs.estimate(load_case(f"cases/{name}.toml"), req)
        assert est.wall_s == pytest.approx(est.particles * est.steps / (rate * 4 * 0.8)), name
        start_up = est.particles * jobs.BUILD_BYTES_PER_PARTICLE + 4 * jobs.RANK_OVERHEAD_BYTES
        assert est.mem_per_node_bytes > start_up, name
