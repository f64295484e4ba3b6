"""Issue 5's coarse Table 1 run: the demo case (``cases/cylinder_scour_demo.toml``, experiment 1 at
dx = 0.05 m in a smaller flume) on 2 ranks, then ``pisph post``. About 2.5 minutes here.

What the paper's section 4 describes and a coarse run can show: the scour starts beside the pile, is
deepest in the upstream half, and its maximum lies within 50 % of the measured 0.191 m. The report's
figures and data are checked against the run's own scour.csv and bed maps."""

from __future__ import annotations

import numpy as np
import pytest

from pisph.post.scour import bed_maps, read_bed, read_scour
from pisph.sediment.scour import smoothed

from .runs import run_and_post

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    run = tmp_path_factory.mktemp("demo") / "run"
    return run, run_and_post("cylinder_scour_demo", run, timeout=1800)


def test_scour_starts_beside_the_pile_and_is_deepest_upstream(demo):
    run, summary = demo
    s = read_scour(run)
    first = int(np.flatnonzero(s["eroded"] > 0)[0])
    # the first output with erosion: both sides scoured, the front not yet
    assert s["left"][first] > 0 and s["right"][first] > 0 and s["front"][first] == 0, \
        {k: v[first] for k, v in s.items()}
    assert summary["max_scour_upstream_m"] > summary["max_scour_downstream_m"], summary
    measured = summary["table1"]["measured_m"]
    assert 0.5 * measured <= summary["max_scour_m"] <= 1.5 * measured, summary


def test_sediment_budget(demo):
    """Every eroded particle is a TWP (or left through the outlet), and the bed map misses the eroded
    volume to within 25 % (cells next to the pile hold ring particles, not one lattice column each)."""
    run, summary = demo
    assert 0 < summary["turbid"] <= summary["eroded_particles"]
    assert summary["bed_map_volume_m3"] == pytest.approx(summary["net_eroded_volume_m3"], rel=0.25)


def test_report_matches_the_run(demo):
    """Every figure exists and is non-empty; the summary's numbers are the run's own."""
    import meshio

    run, summary = demo
    post = run / "post"
    for name in ("scour_depth.png", "bed_map.png", "bed_3d.png", "bed_surface.vtu"):
        assert (post / name).stat().st_size > 1000, name
    s = read_scour(run)
    assert summary["max_scour_m"] == s["max_depth"][-1]
    axes, zb, t = read_bed(bed_maps(run)[-1])
    assert t == pytest.approx(s["t"][-1]) and np.nanmax(-zb) == pytest.approx(summary["max_scour_cell_m"])
    assert np.nanmax(smoothed(-zb)) == pytest.approx(summary["max_scour_m"])
    mesh = meshio.read(post / "bed_surface.vtu")
    assert mesh.points.shape[0] == zb.size
    np.testing.assert_allclose(mesh.point_data["scour_depth"], -np.nan_to_num(zb).ravel())
