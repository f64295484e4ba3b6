"""The flume scene, the inflow profile and the open-boundary particle exchange (issue 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from decomposition import Domain
from pisph import kinds
from pisph.boundaries.openbc import KAPPA, OpenBoundaries, friction_velocity, inflow_profile, log_mean
from pisph.case import CaseError, case_from_dict, dump_case_toml, load_case
from pisph.geometry import build_scene
from pisph.geometry.flume import RINGS


def flume_case(dim=3, **geo):
    g = {"type": "flume", "length": 1.2, "water_depth": 0.2, "mean_velocity": 0.2}
    if dim == 3:
        g.update(width=0.8, cylinder_diameter=0.3, cylinder_x=0.5)
    g.update(geo)
    return case_from_dict({"case": {"name": "f", "dim": dim}, "geometry": g, "discretisation": {"dx": 0.04},
                           "time": {"t_end": 1.0}}, source="flume.toml")


def test_smooth_log_law_inverts_to_its_mean():
    """u* fitted to U reproduces U through U = (u*/kappa)(ln(H/z0) - 1), z0 = nu/(9 u*): the Roulund
    numbers of SPEC 7 (U = 0.326 m/s, H = 0.54 m -> u* = 0.0130 m/s)."""
    u_star = friction_velocity(0.326, 0.54, 1e-6, None)
    assert u_star == pytest.approx(0.0130, abs=5e-5)
    assert log_mean(u_star, 1e-6 / (9 * u_star), 0.54) == pytest.approx(0.326, rel=1e-10)


def test_inlet_profile_mean_is_the_lattice_mean_and_follows_the_log_law():
    case = flume_case(dim=2)
    prof = inflow_profile(case)
    z = 0.04 * np.arange(1, 6)
    assert prof.mean == pytest.approx(np.mean(prof(z)), rel=1e-12)
    # the discrete mean over the layers differs from the continuous log-law mean by the lattice's
    # sampling of ln z only (a few per cent at 5 layers)
    assert prof.mean == pytest.approx(0.2, rel=0.05)
    assert np.all(np.diff(prof(z)) > 0)
    assert prof(np.array([0.08]))[0] - prof(np.array([0.04]))[0] == pytest.approx(
        prof.u_star / KAPPA * math.log(2), rel=1e-12)


def test_cylinder_particles_lie_on_the_curved_surface():
    case = flume_case()
    st = build_scene(case).state
    x, k = st.x, st.kind
    R, xc, yc, dx = 0.15, 0.5, 0.4, 0.04
    r = np.hypot(x[:, 0] - xc, x[:, 1] - yc)
    wall = (k == kinds.WALL) & (r < R + 1e-9) & (x[:, 2] >= 0)
    assert np.allclose(r[wall], R, atol=1e-12)  # on the surface, no staircase
    ring = wall & (np.abs(x[:, 2] - 0.08) < 1e-9)
    ang = np.sort(np.arctan2(x[ring, 1] - yc, x[ring, 0] - xc))
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi]) * R
    assert gaps.max() - gaps.min() < 1e-9 and abs(gaps.mean() - dx) < 0.1 * dx
    water = kinds.mask(k, kinds.MOVING + kinds.BUFFERS)
    # the water starts on RINGS rings from R + dx, evened out by the packing sweeps: never nearer than the
    # no-penetration gap
    assert RINGS >= 1 and r[water].min() > R + 0.5 * dx
    # every dummy has a wall parent no further than a box corner's dummy (the halo covers that reach)
    d = np.flatnonzero(st.parent_gid >= 0)
    assert np.all(kinds.mask(k[st.parent_gid[d]], kinds.SOLID))
    assert np.linalg.norm(x[d] - x[st.parent_gid[d]], axis=1).max() <= 2 * math.sqrt(3) * dx + 1e-9


def test_check_counts_the_run_scene_without_packing_it():
    """``pisph check`` builds the flume without the packing round the pile (20 s for the paper's
    flume): the same particles, kinds and parents as the run's scene; only the water's positions differ,
    and they do (the packing does move it, or this test would prove nothing)."""
    case = flume_case()
    packed, plain = build_scene(case).state, build_scene(case, pack=False).state
    assert packed.n == plain.n
    np.testing.assert_array_equal(packed.kind, plain.kind)
    np.testing.assert_array_equal(packed.parent_gid, plain.parent_gid)
    water = packed.kind == kinds.FLUID
    np.testing.assert_array_equal(packed.x[~water], plain.x[~water])
    assert np.abs(packed.x[water] - plain.x[water]).max() > 0.1 * 0.04


def test_buffers_and_erodible_bed():
    case = flume_case(erodible_radius=0.3)
    st = build_scene(case).state
    x, k = st.x, st.kind
    assert np.all(x[k == kinds.INLET, 0] < 0) and np.all(x[k == kinds.INLET, 0] > -6 * 0.04)
    assert np.all(x[k == kinds.OUTLET, 0] >= 1.2) and np.all(x[k == kinds.FLUID, 0] < 1.2)
    bed = k == kinds.BED
    assert bed.any() and np.all(np.abs(x[bed, 2]) < 1e-12)
    assert np.all(np.hypot(x[bed, 0] - 0.5, x[bed, 1] - 0.4) < 0.3)
    bd = np.flatnonzero(k == kinds.BED_DUMMY)
    assert bd.size and np.all(k[st.parent_gid[bd]] == kinds.BED)


@pytest.mark.parametrize("geo, key", [
    ({"cylinder_x": 0.1}, "cylinder_x"),                       # too close to the inlet
    ({"cylinder_y": 0.2}, "cylinder_y"),                       # through the side wall
    ({"water_depth": 0.5, "wall_height": 0.4}, "water_depth"),  # water above the walls
    ({"buffer_layers": 2}, "buffer_layers"),                   # thinner than the kernel support
    ({"mean_velocity": None}, "inflow_profile"),               # no inflow given
])
def test_bad_flume_input_is_refused(geo, key):
    g = {k: v for k, v in geo.items() if v is not None}
    with pytest.raises(CaseError, match=key) as info:
        case = flume_case(**g) if "mean_velocity" not in geo else case_from_dict(
            {"case": {"name": "f", "dim": 2},
             "geometry": {"type": "flume", "length": 1.0, "water_depth": 0.2},
             "discretisation": {"dx": 0.04}, "time": {"t_end": 1.0}}, source="flume.toml")
        build_scene(case)
    assert str(info.value).startswith("flume.toml")


def test_profile_table_must_cover_the_depth(tmp_path):
    (tmp_path / "u.csv").write_text("z,u\n0.01,0.1\n0.1,0.2\n", encoding="utf-8")
    toml = tmp_path / "c.toml"
    toml.write_text('[case]\nname = "t"\ndim = 2\n[geometry]\ntype = "flume"\nlength = 1.0\n'
                    'water_depth = 0.2\n'
                    'inflow_profile = "table"\nprofile_table = "u.csv"\n[discretisation]\ndx = 0.04\n'
                    '[time]\nt_end = 1.0\n', encoding="utf-8")
    with pytest.raises(CaseError, match="profile_table.*covers z = 0.01 .. 0.1"):
        build_scene(load_case(toml))
    # '#' lines before the header are a source's comments, read past as in shared/data
    (tmp_path / "u.csv").write_text("# source\n# units m, m/s\nz,u\n0.0,0.0\n0.3,0.3\n", encoding="utf-8")
    profile = inflow_profile(load_case(toml))
    assert profile.kind == "table" and profile.table_z == (0.0, 0.3) and profile.table_u == (0.0, 0.3)
    # numpy's savetxt writes the header as a comment: the first data row is still read
    np.savetxt(tmp_path / "u.csv", [[0.0, 0.0], [0.3, 0.3]], delimiter=",", header="z,u")
    assert inflow_profile(load_case(toml)) == profile
    # the run directory's copy of the case (what `pisph post` reads) finds the table from elsewhere
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "case.toml").write_text(dump_case_toml(load_case(toml)), encoding="utf-8")
    assert inflow_profile(load_case(tmp_path / "run" / "case.toml")) == profile


def test_exchange_converts_spawns_and_deletes_with_unique_ids():
    """One inlet column crossing x = 0 becomes fluid and is replaced L_b upstream; fluid past the outlet
    becomes outlet; outlet past its buffer is deleted; the counts balance."""
    case = flume_case(dim=2)
    st = build_scene(case).state
    dom = Domain(st.x.min(axis=0) - 1, st.x.max(axis=0) + 1, (False, False), 0.1)
    ob = OpenBoundaries(case, dom)
    ob.initialise(st)
    n0 = {kk: int(np.count_nonzero(st.kind == kk)) for kk in (kinds.FLUID, kinds.INLET, kinds.OUTLET)}
    lay = ob.layout
    inlet = np.flatnonzero(st.kind == kinds.INLET)
    front = inlet[st.x[inlet, 0] > -0.04]  # the column next to x = 0
    st.x[front, 0] += 0.04
    expect = np.sort(st.x[front, 0] - lay.thickness + 1j * st.x[front, 1])
    fluid = np.flatnonzero(st.kind == kinds.FLUID)
    last = fluid[st.x[fluid, 0] > lay.x_out - 0.04]
    st.x[last, 0] += 0.04
    outlet = np.flatnonzero(st.kind == kinds.OUTLET)
    end = outlet[st.x[outlet, 0] > lay.x_out + lay.thickness - 0.04]
    st.x[end, 0] += 0.04
    gids_before = set(st.gid.tolist())
    assert ob.exchange(st, force=True)
    assert np.count_nonzero(st.kind == kinds.INLET) == n0[kinds.INLET]
    assert np.count_nonzero(st.kind == kinds.OUTLET) == n0[kinds.OUTLET]
    assert np.count_nonzero(st.kind == kinds.FLUID) == n0[kinds.FLUID] + front.size - last.size
    assert len(set(st.gid.tolist())) == st.n  # unique ids
    new = set(st.gid.tolist()) - gids_before
    assert len(new) == front.size and min(new) >= max(gids_before) + 1
    spawned = np.isin(st.gid, list(new))
    assert np.all(st.kind[spawned] == kinds.INLET)
    assert np.allclose(np.sort(st.x[spawned, 0] + 1j * st.x[spawned, 1]), expect)  # L_b upstream, same z
    assert st.extra["inflow"] == front.size and st.extra["outflow"] == last.size
    assert not ob.exchange(st, force=True)  # nothing more to do
    # a change of kind waits for the next rebuild while the particle is less than LAG dx past its line
    inlet = np.flatnonzero(st.kind == kinds.INLET)
    front = inlet[st.x[inlet, 0] > st.x[inlet, 0].max() - 1e-9]
    st.x[front, 0] += 0.1 * 0.04 - st.x[front, 0]  # 0.1 dx past x = 0
    n_inlet = np.count_nonzero(st.kind == kinds.INLET)
    assert not ob.exchange(st) and np.count_nonzero(st.kind == kinds.INLET) == n_inlet
    assert ob.exchange(st, force=True)


@pytest.mark.parametrize("dim", [2, 3])
def test_outlet_takes_the_water_velocity_next_to_it(dim):
    """Zero normal gradient at the outlet: after ``advance`` every outlet particle moves with the mean
    streamwise velocity of the water within two spacings upstream of x_out in its own cell of the
    cross-section (here u = 0.1 + z + y, a different value in every cell: the next cell's is a spacing,
    0.04 m/s, off; measured within 2e-4 m/s, the band's particles not all on the nodes), never slower
    than a quarter of the inflow's mean; with ``outlet_velocity = "frozen"`` each keeps its own."""
    case = flume_case(dim=dim)
    st = build_scene(case).state
    dom = Domain(st.x.min(axis=0) - 1, st.x.max(axis=0) + 1, (False,) * dim, 0.1)
    ob = OpenBoundaries(case, dom)
    ob.initialise(st)
    dx, x_out = 0.04, ob.layout.x_out
    y = st.x[:, 1] if dim == 3 else 0.0
    st.u[:, 0] = np.where(st.kind == kinds.FLUID, 0.1 + st.x[:, -1] + y, 0.0)
    band = (st.kind == kinds.FLUID) & (st.x[:, 0] >= x_out - 2 * dx)
    st.u[band & (st.x[:, -1] < 1.5 * dx), 0] = -0.5  # the floor: a reversed bottom layer
    outlet = np.flatnonzero(st.kind == kinds.OUTLET)
    x_before = st.x[outlet, 0].copy()
    ob.advance(st, 1e-3)
    z = st.x[outlet, -1]
    want = np.where(z < 1.5 * dx, 0.25 * ob.profile.mean, 0.1 + z + (st.x[outlet, 1] if dim == 3 else 0.0))
    np.testing.assert_allclose(st.u[outlet, 0], want, atol=1e-3)
    np.testing.assert_allclose(st.x[outlet, 0] - x_before, 1e-3 * st.u[outlet, 0], rtol=1e-9)
    frozen = flume_case(dim=dim, outlet_velocity="frozen")
    st2 = build_scene(frozen).state
    ob2 = OpenBoundaries(frozen, dom)
    st2.u[:, 0] = np.where(st2.kind == kinds.FLUID, 1.0, 0.0)
    ob2.advance(st2, 1e-3)
    assert np.all(st2.u[st2.kind == kinds.OUTLET, 0] == 0.0)


def test_no_penetration_guard_pushes_out_and_stops_the_inflow():
    """A fluid particle below a flat wall's surface ends MIN_GAP dx above it with no velocity into it;
    one further up, or beside the wall's footprint, is left alone."""
    from pisph.boundaries.walls import MIN_GAP, keep_out

    dx = 0.1
    wall_x = np.array([[0.0, 0.0], [dx, 0.0], [2 * dx, 0.0]])
    fluid_x = np.array([[dx, 0.2 * dx], [dx, 1.0 * dx], [5 * dx, 0.1 * dx]])
    x = np.vstack([fluid_x, wall_x])
    u = np.array([[0.3, -0.5], [0.3, -0.5], [0.0, -1.0], [0, 0], [0, 0], [0, 0]], float)
    normal = np.array([[0, 0], [0, 0], [0, 0], [0, 1], [0, 1], [0, 1]], float)
    kind = np.array([kinds.FLUID] * 3 + [kinds.WALL] * 3, np.int8)
    rows = np.arange(3)
    offsets = np.array([0, 3, 6, 9])
    indices = np.array([3, 4, 5] * 3)
    moved = np.zeros(6)
    x0, u0 = x.copy(), u.copy()
    keep_out(x, u, normal, kind, rows, offsets, indices, dx, False, moved, np.array([0.0, 0.0, np.inf, 0.0]))
    assert x[0, 1] == pytest.approx(MIN_GAP * dx) and x[0, 0] == x0[0, 0]
    assert u[0, 1] == 0.0 and u[0, 0] == 0.3  # only the part into the wall goes
    assert np.array_equal(x[1:3], x0[1:3]) and np.array_equal(u[1:3], u0[1:3])
    assert moved[0] == pytest.approx((MIN_GAP - 0.2) * dx) and moved[1] == moved[2] == 0.0


@pytest.mark.parametrize("dt, remaining, expect", [
    (0.01, 0.5, 0.01),           # far from the end: unchanged
    (0.01, 0.0105, 0.00525),     # 1.05 steps left: two equal steps, never a sliver
    (0.01, 0.015, 0.0075),
    (0.01, 0.008, 0.008),        # less than one step: land on it
    (0.01, 0.00005, 0.01),       # rounding noise: the loop ends on t_end * (1 - 1e-12)
])
def test_last_steps_never_leave_a_sliver(dt, remaining, expect):
    from pisph.runner import last_steps

    assert last_steps(dt, remaining) == pytest.approx(expect)


@pytest.mark.parametrize("physics, fragment", [
    ({"turbulence": "mixing_length"}, "mixing_length only with geometry.type = 'open_channel' or 'flume'"),
    ({"bed_friction": "log_law", "turbulence": "sps"}, "log_law only with geometry.type"),
])
def test_bed_models_need_a_bed(physics, fragment):
    with pytest.raises(CaseError, match=fragment):
        case_from_dict({"case": {"name": "t", "dim": 2}, "geometry": {"type": "tank", "length": 1.0,
                                                                      "water_depth": 0.5},
                        "discretisation": {"dx": 0.05}, "physics": physics, "time": {"t_end": 1.0}})


def test_wall_function_needs_an_eddy_viscosity():
    with pytest.raises(CaseError, match="physics.bed_friction.*eddy stress"):
        case_from_dict({"case": {"name": "t", "dim": 2},
                        "geometry": {"type": "open_channel", "length": 0.5, "water_depth": 0.2},
                        "discretisation": {"dx": 0.05}, "physics": {"bed_friction": "log_law"},
                        "time": {"t_end": 1.0}})


def test_stagnation_cp_cancels_the_hydrostatic_pressure():
    """``pisph post``'s C_p compares the water with the water: on a lattice with a hydrostatic pressure
    (50 times the dynamic pressure at mid-depth) plus a uniform excess c round the pile, it reads
    c / (rho0 U^2 / 2) at every height of the upper half, and the pile's own wall particles, given a wrong
    pressure here, are not read. Measured: within 1e-9 below the top row and 0.007 off in it, where the
    pile's hole and the surface truncate the kernel support together; against the exact rho0 g (H - z)
    instead of the same interpolation of the approach flow, that row is 0.044 off."""
    from pisph.post.flume import Flume, stagnation_cp, stagnation_points

    dx, depth, rho0, g, U = 0.05, 0.55, 1000.0, 9.81, 0.326
    fl = Flume(3, dx, 1.2 * dx, rho0, g, depth, 2.0, 0.0, 3.0, U, 0.013, True, True, 1.2, 1.0, 0.268)
    X, Y, Z = np.meshgrid(np.arange(0.0, 3.0 + 1e-9, dx), np.arange(dx, 2.0 - 0.5 * dx, dx),
                          np.arange(dx, depth + 1e-9, dx), indexing="ij")
    x = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    x = x[np.hypot(x[:, 0] - fl.xc, x[:, 1] - fl.yc) > fl.R + 0.5 * dx]  # the pile's hole in the water
    wall = np.column_stack([np.full(11, fl.xc - fl.R), np.full(11, fl.yc), dx * np.arange(1, 12)])
    c = 0.9 * fl.dynamic
    p = rho0 * g * (depth + 0.5 * dx - x[:, 2]) + np.where(x[:, 0] > 0.6, c, 0.0)
    snap = {"x": np.vstack([x, wall]), "u": np.zeros((x.shape[0] + 11, 3)),
            "p": np.concatenate([p, np.full(11, 1e4)]), "rho": np.full(x.shape[0] + 11, rho0),
            "kind": np.concatenate([np.full(x.shape[0], kinds.FLUID), np.full(11, kinds.WALL)])}
    cp = stagnation_cp(snap, fl, stagnation_points(fl, np.arange(0.3, depth - dx + 1e-9, dx)))
    np.testing.assert_allclose(cp, 0.9, atol=0.01)
