"""Unit tests of pisph.io: atomic writes, run directory, snapshots + XDMF, checkpoints, probes."""

from __future__ import annotations

import logging
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from pisph.io import (
    CheckpointError,
    ProbeWriter,
    RunDirError,
    SnapshotWriter,
    atomic_path,
    atomic_write_text,
    interpolate_probes,
    prepare_run_dir,
    read_checkpoint,
    read_snapshot,
    setup_logging,
    write_checkpoint,
)
from pisph.kinds import FLUID, TURBID, WALL
from pisph.state import FIELDS, ParticleState


def random_state(dim: int, n_owned: int, n_ghost: int = 0, seed: int = 0) -> ParticleState:
    rng = np.random.default_rng(seed)
    n = n_owned + n_ghost
    arrays = {}
    for name, (dtype, comp) in FIELDS.items():
        shape = (n, dim) if comp == "dim" else (n,)
        if np.dtype(dtype).kind == "f":
            arrays[name] = rng.standard_normal(shape)
        else:
            arrays[name] = rng.integers(-100, 100, size=shape).astype(dtype)
    return ParticleState(dim=dim, n_owned=n_owned, t=0.1 + 1e-17, step=1234, dt=1.0 / 3.0,
                         extra={"t_next_snap": 0.30000000000000004, "snap_index": 7, "flag": True},
                         **arrays)


def temps(d: Path) -> list[Path]:
    return sorted(d.rglob(".*.tmp"))


# --- atomic -------------------------------------------------------------------------------------


def test_atomic_success_replaces_and_leaves_no_temp(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".") and tmp.name.endswith(".tmp")
        tmp.write_text("new")
        assert target.read_text() == "old"  # untouched until commit
    assert target.read_text() == "new"
    atomic_write_text(target, "newer")
    assert target.read_text() == "newer"
    assert temps(tmp_path) == []


def test_atomic_error_keeps_old_file_and_removes_temp(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="boom"), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert temps(tmp_path) == []


def test_atomic_csv_figure_and_mesh_take_their_format_from_the_target(tmp_path):
    """``pisph post``'s products: the temporary name ends in .tmp, so the writer must be told the format
    (matplotlib and meshio pick it from the suffix); a failed figure leaves the old one in place."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio

    from pisph.io.atomic import atomic_savefig, atomic_savetxt
    from pisph.post.scour import bed_mesh

    atomic_savetxt(tmp_path / "a.csv", ["x", "y"], np.array([[1.0, 2.0], [3.0, 4.5]]))
    assert (tmp_path / "a.csv").read_text().splitlines() == ["x,y", "1,2", "3,4.5"]
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    atomic_savefig(fig, tmp_path / "a.png", dpi=20)
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    old = (tmp_path / "a.png").read_bytes()
    with pytest.raises(ValueError, match="not supported"):
        atomic_savefig(fig, tmp_path / "a.nosuchformat", dpi=20)
    assert not (tmp_path / "a.nosuchformat").exists()
    with pytest.raises((AttributeError, ValueError)):  # a failure in the middle of the drawing
        atomic_savefig(fig, tmp_path / "a.png", dpi=20, bbox_inches="no such box")
    assert (tmp_path / "a.png").read_bytes() == old
    plt.close(fig)
    bed_mesh((np.arange(3.0), np.arange(2.0)), -np.ones((3, 2)), tmp_path / "bed.vtu")
    mesh = meshio.read(tmp_path / "bed.vtu")
    assert mesh.points.shape == (6, 3) and np.allclose(mesh.point_data["scour_depth"], 1.0)
    assert temps(tmp_path) == []


# --- run directory and logging --------------------------------------------------------------------


def fill_products(run: Path) -> None:
    for d in ("snapshots", "checkpoints"):
        (run / d).mkdir(parents=True, exist_ok=True)
        (run / d / "f.h5").write_bytes(b"x")
    for f in ("particles.xdmf", "probes.csv", "run.log", "case.toml", "run.rank1.log"):
        (run / f).write_text("x")


def test_run_dir_created_with_case(tmp_path):
    run = prepare_run_dir(tmp_path / "a" / "run", overwrite=False, case_text="[case]\nname='x'\n")
    assert (run / "case.toml").read_text() == "[case]\nname='x'\n"
    prepare_run_dir(tmp_path / "empty", overwrite=False, case_text="")  # an empty dir is not refused
    (tmp_path / "empty2").mkdir()
    prepare_run_dir(tmp_path / "empty2", overwrite=False, case_text="")


def test_run_dir_refused_without_overwrite(tmp_path):
    run = tmp_path / "run"
    fill_products(run)
    with pytest.raises(RunDirError) as e:
        prepare_run_dir(run, overwrite=False, case_text="new")
    assert str(run) in str(e.value) and "--overwrite" in str(e.value) and "output.dir" in str(e.value)
    assert (run / "case.toml").read_text() == "x"


def test_overwrite_deletes_only_products(tmp_path):
    run = tmp_path / "run"
    fill_products(run)
    prepare_run_dir(run, overwrite=True, case_text="new")
    assert sorted(p.name for p in run.iterdir()) == ["case.toml"]
    assert (run / "case.toml").read_text() == "new"


def test_overwrite_refuses_foreign_files(tmp_path):
    run = tmp_path / "run"
    fill_products(run)
    (run / "notes.txt").write_text("mine")
    (run / "my_plots").mkdir()
    with pytest.raises(RunDirError) as e:
        prepare_run_dir(run, overwrite=True, case_text="new")
    assert "notes.txt" in str(e.value) and "my_plots" in str(e.value)
    assert (run / "snapshots" / "f.h5").exists() and (run / "notes.txt").exists()


@pytest.fixture
def clean_logger():
    yield
    logger = logging.getLogger("pisph")
    for h in list(logger.handlers):
        logger.removeHandler(h)
        h.close()


def test_setup_logging_no_duplicate_handlers(tmp_path, clean_logger):
    setup_logging(tmp_path)
    logger = setup_logging(tmp_path, level="debug")
    own = [h for h in logger.handlers if getattr(h, "_pisph", False)]  # pytest may add capture handlers
    assert len(own) == 2
    logger.info("hello %d", 42)
    for h in logger.handlers:
        h.flush()
    line = (tmp_path / "run.log").read_text().strip().splitlines()[-1]
    assert line.endswith("INFO hello 42")
    quiet = setup_logging(tmp_path, quiet=True, rank=3, all_ranks=True)
    assert [type(h) for h in quiet.handlers if getattr(h, "_pisph", False)] == [logging.FileHandler]
    assert (tmp_path / "run.rank3.log").exists()


# --- snapshots --------------------------------------------------------------------------------------


def xdmf_grids(run: Path):
    root = ET.parse(run / "particles.xdmf").getroot()
    coll = root.find("Domain/Grid")
    assert coll.get("GridType") == "Collection" and coll.get("CollectionType") == "Temporal"
    return coll.findall("Grid")


def check_grid(run: Path, grid, t: float, n: int) -> None:
    assert float(grid.find("Time").get("Value")) == t
    topo = grid.find("Topology")
    assert topo.get("TopologyType") == "Polyvertex" and int(topo.get("NumberOfElements")) == n
    assert grid.find("Geometry").get("GeometryType") == "XYZ"
    items = grid.findall(".//DataItem")
    assert any(i.text.endswith(":/x") for i in grid.findall("Geometry/DataItem"))
    for item in items:
        fname, dset = item.text.strip().split(":")
        assert not Path(fname).is_absolute()
        with h5py.File(run / fname, "r") as f:
            assert dset in f
            assert tuple(int(d) for d in item.get("Dimensions").split()) == f[dset].shape
    for attr in grid.findall("Attribute"):
        ncomp = [int(d) for d in attr.find("DataItem").get("Dimensions").split()][1:]
        assert attr.get("AttributeType") == ("Vector" if ncomp == [3] else "Scalar")


@pytest.mark.parametrize("dim", [2, 3])
def test_snapshot_round_trip_and_xdmf(tmp_path, dim):
    st = random_state(dim, n_owned=50, n_ghost=7)
    w = SnapshotWriter(tmp_path, dim, ["u", "p", "kind", "gid"])
    times = [0.0, 0.25]
    for t in times:
        st.t = t
        path = w.write(st)
    assert path.name == "snap_000001.h5"
    snap = read_snapshot(path)
    assert snap["t"] == 0.25 and snap["step"] == st.step and snap["dim"] == dim
    for name in ("x", "u", "p", "kind", "gid"):
        np.testing.assert_array_equal(snap[name], getattr(st, name)[:50])
        assert snap[name].dtype == getattr(st, name).dtype
    with h5py.File(path, "r") as f:
        assert f["x"].shape == (50, 3) and f["u"].shape == (50, 3)
        assert f.attrs["format"] == "pisph-snapshot" and f.attrs["n"] == 50
        if dim == 2:
            assert not f["x"][:, 2].any()
    grids = xdmf_grids(tmp_path)
    assert len(grids) == 2
    for grid, t in zip(grids, times, strict=True):
        check_grid(tmp_path, grid, t, 50)
    assert temps(tmp_path) == []


def test_snapshot_resume_rebuilds_index(tmp_path):
    st = random_state(2, n_owned=10)
    w = SnapshotWriter(tmp_path, 2, ["p"])
    for k in range(3):
        st.t = 0.1 * k
        w.write(st)
    # resume from a checkpoint taken after two snapshots: the third is ignored, then overwritten
    w2 = SnapshotWriter(tmp_path, 2, ["p"], start_index=2)
    st.t = 0.15
    assert w2.write(st).name == "snap_000002.h5"
    grids = xdmf_grids(tmp_path)
    assert [float(g.find("Time").get("Value")) for g in grids] == [0.0, 0.1, 0.15]
    for g, t in zip(grids, [0.0, 0.1, 0.15], strict=True):
        check_grid(tmp_path, g, t, 10)


def test_serial_snapshot_does_not_import_mpi4py(tmp_path):
    code = ("import sys; import numpy as np; from pisph.io import SnapshotWriter; "
            "from pisph.state import new_state; "
            "st = new_state(2, np.zeros((3, 2)), np.zeros(3), np.ones(3), np.ones(3)); "
            f"SnapshotWriter({str(tmp_path)!r}, 2, ['p']).write(st); "
            "assert 'mpi4py' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parents[2])


# --- checkpoints ------------------------------------------------------------------------------------


def test_checkpoint_round_trip_bit_for_bit(tmp_path):
    st = random_state(3, n_owned=40, n_ghost=9)
    meta = {"case": "dam_break", "nx": 64, "h": 0.013}
    path = write_checkpoint(tmp_path, st, meta)
    assert path == tmp_path / "checkpoints" / "ckpt_00001234.h5"
    for src in (path, tmp_path, tmp_path / "checkpoints", tmp_path / "checkpoints" / "latest"):
        back, meta_back = read_checkpoint(src)
        assert back.n == back.n_owned == 40 and back.dim == 3
        for name in FIELDS:
            a, b = getattr(st, name)[:40], getattr(back, name)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        assert (back.t, back.step, back.dt) == (st.t, st.step, st.dt)
        assert back.extra == st.extra
        assert {k: type(v) for k, v in back.extra.items()} == {k: type(v) for k, v in st.extra.items()}
        assert meta_back == meta
        back.check()


def test_checkpoint_tables_round_trip_and_checksum(tmp_path):
    """``st.tables`` come back bit for bit (an old checkpoint without them reads as none); a flipped byte in
    one is a checksum error naming it; a table that is not a numeric array is refused before writing."""
    st = random_state(2, n_owned=5)
    st.tables = {"gid": np.array([3, 5, 9], np.int64), "x": np.random.default_rng(1).random((3, 2))}
    path = write_checkpoint(tmp_path, st, {})
    back = read_checkpoint(path)[0]
    assert sorted(back.tables) == ["gid", "x"]
    for k, a in st.tables.items():
        assert back.tables[k].dtype == a.dtype and back.tables[k].tobytes() == a.tobytes()
    with h5py.File(path, "r") as f:
        offset = f["tables/x"].id.get_offset() + 3
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum mismatch in table 'x'"):
        read_checkpoint(path)
    with h5py.File(path, "a") as f:
        del f["tables"]
    assert read_checkpoint(path)[0].tables == {}
    st.tables = {"names": np.array(["a", "b"])}
    with pytest.raises(TypeError, match="tables"):
        write_checkpoint(tmp_path, st, {})
    # a 0-d table comes back an array, so the restarted run can checkpoint it again
    st.tables = {"count": np.array(5, np.int64)}
    back = read_checkpoint(write_checkpoint(tmp_path, st, {}))[0]
    assert isinstance(back.tables["count"], np.ndarray) and back.tables["count"] == 5
    back.step += 1
    write_checkpoint(tmp_path, back, {})


def test_checkpoint_latest_and_keep(tmp_path):
    st = random_state(2, n_owned=5)
    ckdir = tmp_path / "checkpoints"
    for step in (10, 20, 30):
        st.step = step
        write_checkpoint(tmp_path, st, {})
    assert sorted(p.name for p in ckdir.glob("ckpt_*.h5")) == ["ckpt_00000020.h5", "ckpt_00000030.h5"]
    assert (ckdir / "latest").read_text().strip() == "ckpt_00000030.h5"
    assert read_checkpoint(tmp_path)[0].step == 30
    # restarted from step 20: the abandoned step-30 checkpoint goes, the new one and step 20 stay
    st.step = 25
    write_checkpoint(tmp_path, st, {})
    assert sorted(p.name for p in ckdir.glob("ckpt_*.h5")) == ["ckpt_00000020.h5", "ckpt_00000025.h5"]
    assert read_checkpoint(tmp_path)[0].step == 25
    assert temps(tmp_path) == []


def test_checkpoint_missing(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint pointer"):
        read_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "ckpt_00000001.h5")


def test_checkpoint_truncated(tmp_path):
    path = write_checkpoint(tmp_path, random_state(2, 100), {})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated") as e:
        read_checkpoint(path)
    assert str(path) in str(e.value)
    path.write_bytes(b"not hdf5 at all")
    with pytest.raises(CheckpointError, match="unreadable HDF5"):
        read_checkpoint(path)


def test_checkpoint_foreign_file(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(CheckpointError, match="foreign") as e:
        read_checkpoint(path)
    assert str(path) in str(e.value)


def test_checkpoint_flipped_byte(tmp_path):
    path = write_checkpoint(tmp_path, random_state(2, 100), {})
    with h5py.File(path, "r") as f:
        offset = f["p"].id.get_offset() + 17  # inside the contiguous data of p
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum mismatch in field 'p'"):
        read_checkpoint(path)


def test_checkpoint_version_and_missing_field(tmp_path):
    path = write_checkpoint(tmp_path, random_state(2, 10), {})
    with h5py.File(path, "a") as f:
        del f["rho"]
    with pytest.raises(CheckpointError, match="missing field 'rho'"):
        read_checkpoint(path)
    with h5py.File(path, "a") as f:
        f.attrs["version"] = 99
    with pytest.raises(CheckpointError, match="version 99"):
        read_checkpoint(path)


# --- probes -------------------------------------------------------------------------------------------


def lattice(dim: int, dx: float, jitter: float, seed: int = 1):
    rng = np.random.default_rng(seed)
    axes = [np.arange(0.0, 1.0, dx) + 0.5 * dx] * dim
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    x += rng.uniform(-jitter, jitter, size=x.shape) * dx
    rho = np.full(len(x), 1000.0)
    mass = rho * dx**dim
    kind = np.where(rng.random(len(x)) < 0.5, FLUID, TURBID).astype(np.int8)
    return x, mass, rho, kind


def test_probe_linear_field_2d():
    dx = 0.02
    x, mass, rho, kind = lattice(2, dx, jitter=0.1)
    a, b = np.array([2.0, -1.0]), np.array([[0.5, 1.0], [-0.7, 0.3]])
    u = a + x @ b.T
    p = 3.0 + x @ np.array([1.0, -2.0])
    pt = np.array([[0.513, 0.487]])
    up, pp, s = interpolate_probes(x, u, p, mass, rho, kind, len(x), pt, 1.3 * dx, 2)
    # Shepard is exact only for constants: for u = a + B x its error is B . c, where
    # c = sum_j w_j (x_j - x0) / sum_j w_j is the weighted centroid offset of the neighbours.
    # On this lattice c is a fraction of the jitter, 0.1 dx = 2e-3, so |error| <~ |B| * 2e-3 ~ 2e-3
    # against |u| ~ 2 (1e-3 relative): 1e-2 has margin yet catches any wrong weighting
    # (an unnormalised or mis-scaled sum is off by percent, not per mille).
    want_u = a + pt @ b.T
    want_p = 3.0 + pt @ np.array([1.0, -2.0])
    assert np.linalg.norm(up - want_u) / np.linalg.norm(want_u) < 1e-2
    assert abs(pp[0] - want_p[0]) / abs(want_p[0]) < 1e-2
    assert abs(s[0] - 1.0) < 2e-2  # partition of unity: checks sigma_2 / h^2


def test_probe_constant_field_dry_point_and_exclusions():
    dx = 0.05
    x, mass, rho, kind = lattice(3, dx, jitter=0.2)
    n = len(x)
    u0 = np.array([1.5, -0.25, 4.0])
    u = np.tile(u0, (n, 1))
    p = np.full(n, 7.0)
    # walls and ghosts carry wild values: they must not enter the probe
    kind[::7] = WALL
    u[::7], p[::7] = 1e6, 1e6
    n_owned = n - 30
    u[n_owned:], p[n_owned:] = -1e6, -1e6
    pts = np.array([[0.5, 0.5, 0.5], [0.3, 0.6, 0.41], [5.0, 5.0, 5.0]])
    up, pp, s = interpolate_probes(x, u, p, mass, rho, kind, n_owned, pts, 1.2 * dx, 3)
    np.testing.assert_allclose(up[:2], np.tile(u0, (2, 1)), rtol=1e-12, atol=0)
    np.testing.assert_allclose(pp[:2], 7.0, rtol=1e-12, atol=0)
    assert np.isnan(up[2]).all() and np.isnan(pp[2]) and s[2] == 0.0
    assert up.shape == (3, 3) and pp.shape == (3,)


def test_probe_csv(tmp_path):
    pts = [[0.1, 0.2], [0.5, 0.25]]
    with ProbeWriter(tmp_path, pts, 2) as w:
        w.write(0.0, 0, [[1.0, 2.0], [3.0, 4.0]], [5.0, 6.0])
        w.write(0.1, 1, [[1.5, 2.5], [np.nan, np.nan]], [5.5, np.nan])
        w.write(0.2, 2, [[1.5, 2.5], [0.0, 0.0]], [5.5, 0.0])
    lines = (tmp_path / "probes.csv").read_text().splitlines()
    assert lines[0].startswith("# ") and "0.1 0.2" in lines[0]
    assert lines[1].startswith("# ") and "0.5 0.25" in lines[1]
    assert lines[2] == "t,step,p0_ux,p0_uy,p0_p,p1_ux,p1_uy,p1_p"
    rows = np.genfromtxt(tmp_path / "probes.csv", delimiter=",", skip_header=3)
    np.testing.assert_array_equal(rows[0], [0.0, 0, 1, 2, 5, 3, 4, 6])
    assert np.isnan(rows[1, 5:]).all() and rows[1, 0] == 0.1
    # resume after step 1: the crashed run's later rows go, appending continues
    with ProbeWriter(tmp_path, pts, 2, resume_step=1) as w:
        w.write(0.15, 2, [[0.0, 0.0], [0.0, 0.0]], [9.0, 9.0])
    rows = np.genfromtxt(tmp_path / "probes.csv", delimiter=",", skip_header=3)
    assert rows.shape == (3, 8) and rows[2, 0] == 0.15
    with pytest.raises(ValueError, match="other probes"):
        ProbeWriter(tmp_path, [[0.0, 0.0]], 2)
