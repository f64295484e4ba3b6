"""Issue 5's unit checks: Shields fits, Dey's slope factor (angle and vector forms), the TWP density and the
MLS bed normal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pisph.kernel import factors
from pisph.neighbours import build
from pisph.sediment import bed, threshold
from pisph.sediment.erosion import near_points, twp_density

PHI, ETA = math.radians(35.0), 0.85
TAN = math.tan(PHI)


def angle_ratio(beta=0.0, alpha=0.0, gamma=0.0):
    return threshold.dey_ratio_angles(math.radians(alpha), math.radians(beta), math.radians(gamma), PHI, ETA)


@pytest.mark.parametrize("kw, want", [
    ({}, 1.0),
    ({"beta": 10}, 0.737), ({"beta": -10}, 1.233),
    ({"alpha": 10}, 0.935), ({"alpha": 10, "gamma": 90}, 0.737),
    ({"alpha": 20, "beta": 20}, 0.219), ({"beta": 30}, 0.152), ({"beta": -30}, 1.580),
    ({"beta": 34.9}, 0.003),
])
def test_dey_sample_values(kw, want):
    """SPEC 9.2's table (three decimals, as printed there)."""
    assert angle_ratio(**kw) == pytest.approx(want, abs=6e-4)


def test_dey_flat_bed_is_one_for_any_flow_direction():
    n = np.array([0.0, 0.0, 1.0])
    for th in np.linspace(0, 2 * math.pi, 13):
        t = np.array([math.cos(th), math.sin(th), 0.0])
        assert threshold.dey_ratio(n, t, TAN, ETA) == pytest.approx(1.0, abs=1e-13)


def test_dey_vector_form_equals_angle_form():
    """On random normals and flow directions, with the angles defined consistently (SPEC 9.2): e1 the
    streamwise axis projected on the bed and turned downslope, e2 = the in-plane normal to it, turned
    downslope; sin beta = -e1_z, sin alpha = -e2_z, t = cos gamma e1 + sin gamma e2."""
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(2000):
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 2.0  # slopes under ~35 degrees, mostly
        n /= np.linalg.norm(n)
        e1 = np.array([1.0, 0, 0]) - n[0] * n
        e1 /= np.linalg.norm(e1)
        e1 *= -1 if e1[2] > 0 else 1
        e2 = np.cross(n, e1)
        e2 *= -1 if e2[2] > 0 else 1
        gamma = rng.uniform(-math.pi, math.pi)
        t = math.cos(gamma) * e1 + math.sin(gamma) * e2
        beta, alpha = math.asin(-e1[2]), math.asin(-e2[2])
        a = threshold.dey_ratio_angles(alpha, beta, gamma, PHI, ETA)
        v = threshold.dey_ratio(n, t, TAN, ETA)
        assert v == pytest.approx(a, abs=1e-12)
        checked += a > 0
    assert checked > 1500  # most of them inside the stable range, not only the clipped zeros


def test_dey_beyond_repose_is_unstable():
    """A bed steeper than the angle of repose fails whatever the flow: the factor is 0."""
    b = math.radians(36.0)
    n = np.array([math.sin(b), 0.0, math.cos(b)])
    for t in (np.array([math.cos(b), 0, -math.sin(b)]), np.array([0.0, 1.0, 0.0])):
        assert threshold.dey_ratio(n, t, TAN, ETA) == 0.0


@pytest.mark.parametrize("nu, table", [
    (1.004e-6, {"soulsby_whitehouse": 0.0898, "van_rijn": 0.1189, "guo": 0.1181, "brownlie": 0.1169,
                "cao": 0.1109}),
    (1.139e-6, {"soulsby_whitehouse": 0.0950, "van_rijn": 0.1293, "guo": 0.1278, "brownlie": 0.1261,
                "cao": 0.1142}),
    (1.307e-6, {"soulsby_whitehouse": 0.1008, "van_rijn": 0.1418, "guo": 0.1394, "brownlie": 0.1370,
                "cao": 0.1179}),
])
def test_shields_fits_reproduce_spec_table(nu, table):
    """SPEC 9.1's table: theta_c for d = 0.08 mm, s = 2.65, to its four decimals (the D* printed there
    was rounded, hence 2e-4)."""
    for fit, want in table.items():
        assert threshold.shields(fit, 8e-5, 2.65, nu) == pytest.approx(want, abs=2e-4), fit


def test_shields_tau_c_and_viscosity():
    """tau_c = theta_c (rho_s - rho) g d: Van Rijn at 20 C is 0.154 Pa (SPEC 9.1's worked example), and
    the viscosity fit gives the table's nu at 10, 15 and 20 C within 0.6 %."""
    assert threshold.critical_stress("van_rijn", 8e-5, 2650, 1000, 1.004e-6) == pytest.approx(0.154, abs=5e-4)
    for T, nu in ((20, 1.004e-6), (15, 1.139e-6), (10, 1.307e-6)):
        assert threshold.water_viscosity(T) == pytest.approx(nu, rel=6e-3)
    with pytest.raises(ValueError, match="cao"):
        threshold.shields("shields_1936", 8e-5, 2.65, 1e-6)


class _Sed:
    concentration, bed_layer_thickness, grain_density = 0.30, 0.005, 2650.0


def test_twp_density_eq24_25():
    """SPEC 9.5: 0.15 * 0.25 * 2650 + (1 - 0.0375) * 1000 = 1061.875 kg/m^3 at D = 0.02 m."""
    assert twp_density(_Sed, 0.02, 1000.0) == pytest.approx(1061.875, abs=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_mls_normal_exact_for_tilted_planes(dim):
    """Interface particles on a tilted plane (a jittered lattice): every normal is the plane's."""
    rng = np.random.default_rng(dim)
    dx, h = 0.02, 0.024
    m = 9
    g = np.stack(np.meshgrid(*([np.arange(m) * dx] * (dim - 1)), indexing="ij"), -1).reshape(-1, dim - 1)
    g = g + rng.uniform(-0.2, 0.2, g.shape) * dx
    slope = np.array([0.3, -0.2])[: dim - 1]
    z = 0.1 + g @ slope
    x = np.column_stack([g, z])
    kind = np.full(x.shape[0], 4, np.int8)  # BED
    rows = np.arange(x.shape[0])
    nl = build(x, rows, rows, 2 * h)
    normal = np.zeros_like(x)
    bed.mls_normals(x, kind, rows, nl.offsets, nl.indices, h, factors(dim, h)[0], 0.5 * dx, normal)
    want = np.append(-slope, 1.0) / math.sqrt(1 + slope @ slope)
    np.testing.assert_allclose(normal, np.broadcast_to(want, normal.shape), atol=1e-10)


def test_mls_normal_falls_back_when_alone():
    x = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    kind = np.full(2, 4, np.int8)
    rows = np.arange(2)
    nl = build(x, rows, rows, 0.048)
    normal = np.zeros_like(x)
    bed.mls_normals(x, kind, rows, nl.offsets, nl.indices, 0.024, factors(3, 0.024)[0], 0.005, normal)
    np.testing.assert_array_equal(normal, [[0, 0, 1.0], [0, 0, 1.0]])


def test_near_points_is_a_superset_of_the_reach():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (500, 3))
    p = rng.uniform(0, 1, (5, 3))
    got = near_points(x, p, 0.1)
    d = np.min(np.linalg.norm(x[:, None] - p[None], axis=2), axis=1)
    assert np.all(got[d < 0.1]) and not np.all(got)


def test_mls_normal_of_a_pit_bottom_faces_up():
    """A particle one spacing down in a pit whose rim is on one side only (the pile on the other): the
    plane fitted to the rim leans, but the bottom's normal is vertical; the rim keeps its lean."""
    dx, h = 0.02, 0.024
    g = np.stack(np.meshgrid(np.arange(5) * dx, np.arange(5) * dx, indexing="ij"), -1).reshape(-1, 2)
    keep = g[:, 0] >= 2 * dx  # a bed on x >= 2 dx only: the pile stands at x < 2 dx
    g = g[keep]
    z = np.where(np.isclose(g[:, 0], 2 * dx) & np.isclose(g[:, 1], 2 * dx), -dx, 0.0)
    x = np.column_stack([g, z])
    kind = np.full(x.shape[0], 4, np.int8)
    rows = np.arange(x.shape[0])
    nl = build(x, rows, rows, 2 * h)
    normal = np.zeros_like(x)
    bed.mls_normals(x, kind, rows, nl.offsets, nl.indices, h, factors(3, h)[0], 0.5 * dx, normal)
    bottom = int(np.flatnonzero(z < 0)[0])
    np.testing.assert_array_equal(normal[bottom], [0.0, 0.0, 1.0])
    rim = int(np.flatnonzero(np.isclose(g[:, 0], 3 * dx) & np.isclose(g[:, 1], 2 * dx))[0])
    assert abs(normal[rim, 0]) > 0.1  # the rim's plane takes in the pit's bottom: it leans


def test_smoothed_depth_map():
    """The 3 x 3 mean over the cells that hold bed: a lone deep column is averaged with its neighbours, a
    uniform hole keeps its depth, and a cell with under half its neighbourhood in the bed is left out."""
    from pisph.sediment.scour import smoothed

    d = np.zeros((5, 5))
    d[2, 2] = 0.9
    assert np.nanmax(smoothed(d)) == pytest.approx(0.1)
    d = np.full((5, 5), 0.2)
    d[0, :] = np.nan
    sm = smoothed(d)
    np.testing.assert_allclose(sm[1:, 1:-1], 0.2)  # the edges of the bed see 6 of 9 cells: kept
    assert np.all(np.isnan(sm[0])) and np.isnan(sm[1, 0]) and np.isnan(sm[-1, -1])  # corners: 4 of 9


def _hole_beside_a_cliff(dx):
    """A 3D sediment block: a cliff face at x = 0 (interface particles, two dummy layers behind it) five
    spacings high over the floor of a hole at z = -5 dx (interface, its dummies under it), x > 0."""
    ax = np.arange(-3, 4) * dx
    face = [(0.0, y, z) for y in ax for z in np.arange(-5, 1) * dx]
    behind = [(-k * dx, y, z) for k in (1, 2) for y in ax for z in np.arange(-7, 1) * dx]
    floor = [(x, y, -5 * dx) for x in np.arange(1, 6) * dx for y in ax]
    under = [(x, y, -k * dx) for k in (6, 7) for x in np.arange(0, 6) * dx for y in ax]
    solid = np.array(face + floor + behind + under)
    kind = np.array([4] * (len(face) + len(floor)) + [5] * (len(behind) + len(under)), np.int8)
    return solid, kind


#: keep_out's ``margin`` for _hole_beside_a_cliff: the cliff (x <= 0) as the side of a never-eroding
#: margin round an axis ten spacings off, the hole's floor inside the erodible radius; or no margin
def _margin(dx, cliff_is_margin):
    return np.array([10 * dx, 0.0, 9.9 * dx if cliff_is_margin else np.inf, -0.5 * dx])


def _guard_one(x_water, u_water, solid, solid_kind, dx, margin):
    from pisph.boundaries.walls import keep_out

    x = np.vstack([x_water, solid])
    kind = np.concatenate([np.full(len(x_water), 1, np.int8), solid_kind])
    u = np.zeros_like(x)
    u[: len(x_water)] = u_water
    normal = np.zeros_like(x)
    normal[len(x_water):, 2] = 1.0  # the MLS normals a cliff gets: vertical (an ill-posed height fit)
    rows = np.arange(len(x_water))
    nl = build(x, rows, np.arange(x.shape[0]), 2.65 * dx)
    keep_out(x, u, normal, kind, rows, nl.offsets, nl.indices, dx, True, np.zeros(x.shape[0]), margin)
    return x[rows], u[rows]


def _drive_into_the_cliff(y, z, dx, margin, steps=30):
    """A TWP driven at 1 m/s, 0.1 dx a step, into the cliff of _hole_beside_a_cliff, the guard after every
    step; the pressure left out, so that the guard alone holds it. Its deepest x, and where it ends."""
    solid, solid_kind = _hole_beside_a_cliff(dx)
    x = np.array([[0.6 * dx, y * dx, z * dx]])
    u = np.array([[-1.0, 0.0, 0.0]])
    deepest = x[0, 0]
    for _ in range(steps):
        x = x + 0.1 * dx * u
        x, u = _guard_one(x, u, solid, solid_kind, dx, margin)
        deepest = min(deepest, x[0, 0])
    return deepest, x[0], u[0], solid, solid_kind


CLIFF_SPOTS = [(0.0, -2.0), (0.5, -2.5), (0.3, -3.2), (0.5, -2.9), (0.1, -3.6)]


@pytest.mark.parametrize("y, z", CLIFF_SPOTS)
def test_guard_keeps_a_jet_out_of_the_margins_side(y, z):
    """The side of the margin that never erodes, once a hole reaches it, is a wall: a TWP driven into it
    anywhere against the lattice never reaches the plane of its interface particles, ends outside every
    one's sphere, and stops moving into it (experiment 5 lost TWPs through the margin's three spacings
    into the void under the flume: the guard only stopped falls into a column)."""
    from pisph.boundaries.walls import MARGIN_EXCLUSION

    dx = 0.05
    deepest, x, u, solid, kind = _drive_into_the_cliff(y, z, dx, _margin(dx, True))
    assert deepest > 0.0
    assert np.min(np.linalg.norm(solid[kind == 4] - x, axis=1)) >= MARGIN_EXCLUSION * dx * (1 - 1e-9)
    assert u[0] > -0.05


@pytest.mark.parametrize("y, z", CLIFF_SPOTS)
def test_guard_keeps_a_jet_out_of_the_dummies_of_a_cliff_inside_the_erodible_region(y, z):
    """Inside the erodible region a cliff's dummies are the wall: the TWP gets no further than halfway
    to their layer and ends outside every dummy's sphere."""
    from pisph.boundaries.walls import DUMMY_EXCLUSION

    dx = 0.05
    deepest, x, u, solid, kind = _drive_into_the_cliff(y, z, dx, _margin(dx, False))
    assert deepest > -0.5 * dx
    assert np.min(np.linalg.norm(solid[kind == 5] - x, axis=1)) >= DUMMY_EXCLUSION * dx * (1 - 1e-9)
    assert u[0] > -0.05


@pytest.mark.parametrize("cliff_is_margin", [False, True])
def test_guard_only_stops_water_falling_into_the_floor_beside_a_cliff(cliff_is_margin):
    """Over the hole's flat floor the bed stays a height field: a particle sinking into it keeps its place
    and only loses the downward velocity, at the cliff's foot too; one running down the face, clear of
    it, is left alone."""
    dx = 0.05
    solid, solid_kind = _hole_beside_a_cliff(dx)
    water = np.array([[3.0 * dx, 0.0, -4.7 * dx],   # sinking into the floor
                      [0.9 * dx, 0.0, -2.0 * dx],   # running down the face, clear of it
                      [0.8 * dx, 0.0, -4.6 * dx]])  # sinking into the floor at the cliff's foot
    u0 = np.array([[0.1, 0.0, -0.3], [0.0, 0.0, -0.5], [0.0, 0.0, -0.3]])
    x, u = _guard_one(water, u0, solid, solid_kind, dx, _margin(dx, cliff_is_margin))
    assert np.array_equal(x, water)
    assert u[0, 2] == 0.0 and u[0, 0] == 0.1
    assert np.array_equal(u[1], u0[1])
    assert u[2, 2] == 0.0
