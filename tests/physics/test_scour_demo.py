"""Issue 5's coarse Table 1 run: the demo case (``cases/cylinder_scour_demo.toml``, experiment 1 at
dx = 0.05 m in a smaller flume, deposition on, 10 s) on 2 ranks, then ``pisph post``. About 3 minutes here.

What the paper's section 4 describes and a coarse run can show: the scour starts beside the pile, the
hole is deeper in the upstream half, the sediment settles behind the pile along the centreline, and the
maximum depth lies within 50 % of the measured 0.191 m. The report's figures and data are checked against
the run's own scour.csv, bed maps, snapshots and log."""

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
    # the mean depth within D/2 of the pile: the deepest cell lies beside it and swaps halves
    assert summary["mean_scour_upstream_m"] > summary["mean_scour_downstream_m"] + 0.02, summary
    measured = summary["table1"]["measured_m"]
    assert 0.5 * measured <= summary["max_scour_m"] <= 1.5 * measured, summary


def test_deposition_behind_the_pile(demo):
    """The eroded sediment settles in the pile's wake: the bed in its shadow (one diameter behind it, within
    D/2 of the centreline) rises by at least a particle layer (the deposition zone of the paper's Fig. 11),
    and nowhere in front of it. Where in the shadow the deposit lies follows the shedding wake, which is
    chaotic: the same code read 0.10 m on the centreline itself (the cells within dx of it) on one machine
    and 0 there, 0.20 m elsewhere in the shadow, on another (AMD EPYC, 2026-12-22), so the centreline
    alone is no test."""
    run, summary = demo
    dx = 0.05
    assert summary["deposited_particles"] > 0 and summary["deposit_behind_pile_m"] >= dx - 1e-9, summary
    axes, zb, _ = read_bed(bed_maps(run)[-1])
    X = np.meshgrid(*axes, indexing="ij")[0]
    assert np.nanmax(np.where(X < 1.0 - 0.3, zb, np.nan)) <= 0.0  # nothing settles upstream of the pile


def test_sediment_budget(demo):
    """Every eroded particle not deposited again is a TWP (or left through the outlet), and the bed map
    misses the net eroded volume, never more: at most 40 % less, for the cells next to the pile hold ring
    particles, not one lattice column each, and a hole's wall eroded under its top leaves the top hanging
    (sand does not slide yet)."""
    run, summary = demo
    net = summary["net_eroded_volume_m3"]
    assert 0 < summary["turbid"] <= summary["eroded_particles"] - summary["deposited_particles"]
    assert 0.6 * net <= summary["bed_map_volume_m3"] <= 1.02 * net, summary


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
    assert max(float(np.nanmax(zb)), 0.0) == pytest.approx(summary["max_deposit_m"])
    mesh = meshio.read(post / "bed_surface.vtu")
    assert mesh.points.shape[0] == zb.size
    np.testing.assert_allclose(mesh.point_data["scour_depth"], -np.nan_to_num(zb).ravel())


def test_flow_report_matches_the_run(demo):
    """The flow round the pile over the moving bed (post/flow/): every figure exists; the gauges' means
    are their series' means, the series' last row is the last snapshot read again, the bed shear map is
    normalised by the summary's undisturbed stress."""
    from pisph.case import load_case
    from pisph.io.snapshots import read_snapshot
    from pisph.post.flume import flume, gauge_points, interpolate, snapshots

    run, summary = demo
    flow = run / "post" / "flow"
    for name in ("gauges.png", "cp.png", "bed_shear.png", "slices.png"):
        assert (flow / name).stat().st_size > 1000, name
    head = (flow / "gauges_series.csv").read_text().split("\n", 1)[0].split(",")
    series = np.loadtxt(flow / "gauges_series.csv", delimiter=",", skiprows=1)
    means = np.loadtxt(flow / "gauges.csv", delimiter=",", skiprows=1)
    u_cols = [a for a, name in enumerate(head) if name.startswith("u_")]
    np.testing.assert_allclose(means[:, 2], np.nanmean(series[:, u_cols], axis=0), rtol=1e-5, atol=1e-7)
    fl = flume(load_case(run / "case.toml"))
    last = read_snapshot(snapshots(run)[-1])
    again = interpolate(last, fl, gauge_points(fl)[2])[:, 0]
    np.testing.assert_allclose(series[-1, u_cols], again, rtol=1e-5, atol=1e-7)
    shear = np.loadtxt(flow / "bed_shear.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(shear[:, 3], shear[:, 2] / summary["flow"]["tau_inf_Pa"], rtol=1e-5)


def test_summary_reports_the_run_speed(demo):
    """The summary's particle-steps per second is the run log's closing figure, and the PPE share is a
    fraction of the step."""
    import re

    run, summary = demo
    line = [ln for ln in (run / "run.log").read_text().splitlines() if "finished:" in ln][-1]
    logged = float(re.search(r"\(([\d.e+-]+) Mparticle-steps/s\)", line).group(1))
    assert summary["particle_steps_per_s"] / 1e6 == pytest.approx(logged, rel=5e-3)
    assert summary["ranks"] == 2 and 0.0 < summary["ppe_share"] < 1.0


def test_bed_maps_at_chosen_times(demo):
    """``pisph post --bed-times``: the outputs nearest the times asked for, in their order."""
    from pisph.post.scour import pick_maps

    run, _ = demo
    maps = bed_maps(run)
    written = [read_bed(p)[2] for p in maps]
    picked = [read_bed(p)[2] for p in pick_maps(maps, [5.2, 1.0, 99.0])]
    assert picked[0] == pytest.approx(5.0, abs=0.26) and picked[1] == pytest.approx(1.0, abs=0.26)
    assert picked[2] == written[-1]


def test_slices_at_chosen_heights(demo, tmp_path):
    """``pisph post --slice-heights``: the slices' data (slices.csv) hold the heights asked for and the
    snapshot's flow interpolated there; upstream the flow runs at about the depth mean (the log law keeps
    u(z) within 15 % of it between a third and two thirds of the depth: measured 0.95 and 1.03 U), and the
    pile's two shear layers carry opposite vorticity, negative on the side y > y_c of a flow along +x
    (measured -1.0 to -1.5 and +1.0 to +1.2 1/s beside the pile's shoulders, against U/D = 0.51 1/s). A
    height above the water is refused, naming the option, before any snapshot is read."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pisph.case import load_case
    from pisph.io.snapshots import read_snapshot
    from pisph.post.flume import flume, interpolate, report, slices, snapshots

    run, _ = demo
    fl = flume(load_case(run / "case.toml"))
    with pytest.raises(ValueError, match=r"--slice-heights 5 m: allowed .* \(0, 0.3\] m"):
        report(run, slice_heights=[0.1, 5.0])
    last = read_snapshot(snapshots(run)[-1])
    slices(tmp_path, fl, last, [0.1, 0.2], plt)
    assert (tmp_path / "slices.png").stat().st_size > 1000
    d = np.loadtxt(tmp_path / "slices.csv", delimiter=",", skiprows=1)
    assert sorted(set(d[:, 0])) == [0.1, 0.2]
    again = interpolate(last, fl, d[:, :3][:, [1, 2, 0]])
    np.testing.assert_allclose(d[:, 3:5], again[:, :2], rtol=1e-5, atol=1e-7)
    ratio = fl.U / fl.D
    for z in (0.1, 0.2):
        r = d[d[:, 0] == z]
        assert 0.85 < np.nanmean(r[r[:, 1] < fl.xc - 1.5 * fl.D, 3]) / fl.U < 1.15
        beside = np.abs(r[:, 1] - fl.xc) < 0.5 * fl.R
        off = r[:, 2] - fl.yc
        upper = r[beside & (off > fl.R) & (off < fl.R + 2 * fl.dx), 5]
        lower = r[beside & (-off > fl.R) & (-off < fl.R + 2 * fl.dx), 5]
        assert np.nanmean(upper) < -ratio < ratio < np.nanmean(lower), (z, upper, lower)
