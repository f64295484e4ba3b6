"""Job templates are valid bash and ask SLURM for consistent resources."""

import re
import subprocess
from pathlib import Path

import pytest

JOBS = sorted((Path(__file__).resolve().parents[2] / "jobs").glob("*.sbatch"))


@pytest.mark.parametrize("path", JOBS, ids=[p.name for p in JOBS])
def test_template_parses_and_is_consistent(path):
    assert subprocess.run(["bash", "-n", str(path)], capture_output=True).returncode == 0
    text = path.read_text()
    ntasks = int(re.search(r"#SBATCH --ntasks=(\d+)", text).group(1))
    nodes = int(re.search(r"#SBATCH --nodes=(\d+)", text).group(1))
    assert 1 <= nodes <= ntasks
    assert re.search(r"#SBATCH --time=\d{2}:\d{2}:\d{2}", text)
