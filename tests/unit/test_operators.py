"""SPH pair sums (pisph.operators) on regular and jittered lattices.

Particles sit on a lattice of spacing DX (optionally jittered by up to 0.1 DX per coordinate, fixed seed),
mass = rho0 DX^d, rho = rho0, h = 1.2 DX. "Interior" rows are at least 3 DX (lattice index distance) from
the edge of the cloud, so their 2h = 2.4 DX support is complete even with jitter (2.4 + 2 * 0.1 < 3).
"Deep" rows are at least 5 DX in, so their neighbours' supports are complete as well (2 * 2.4 < 5).

Lattice constants for h = 1.2 dx (SPEC.md section 1): sum_j dx^d W_ij = 0.99976 (2D), 1.00081 (3D);
div r = -sum_j V_j r_ij.grad_i W_ij = 1.98159 (2D), 2.94507 (3D), not d: every uncorrected first-moment
sum on the lattice carries the factor divr/d = 0.9908 (2D), 0.9817 (3D).
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import numpy as np
import pytest

from pisph import kernel, kinds, neighbours, operators
from pisph.geometry.lattice import grid

DX = 0.05
H = 1.2 * DX
RHO0 = 1000.0
DIVR = {2: 1.9815861227, 3: 2.9450657012}  # lattice div r, computed to 10 digits (SPEC.md: 1.98, 2.945)
LATTICE_SUM = {2: 0.9997573067, 3: 1.0008095484}
NO_EXTRA = np.zeros(0)  # no free-surface damping
ETA2 = 0.01 * H * H  # the scheme default eta2_factor = 0.01
DIMS = [2, 3]


@functools.cache
def cloud(dim: int, jitter: float, centred: bool = False) -> SimpleNamespace:
    n = {2: 16, 3: 12}[dim]
    idx = grid([n] * dim, 1.0, np.zeros(dim))
    rng = np.random.default_rng(20240 + dim)
    x = (idx + rng.uniform(-jitter, jitter, idx.shape)) * DX
    x = x - x.mean(axis=0) if centred else x + np.linspace(0.3, 0.5, dim)
    npart = x.shape[0]
    depth = np.minimum(idx, n - 1 - idx).min(axis=1)
    everyone = np.arange(npart)
    nl = neighbours.build(x, everyone, everyone, 2.0 * H)
    wfac, dwfac = kernel.factors(dim, H)
    return SimpleNamespace(dim=dim, x=x, n=npart, interior=np.flatnonzero(depth >= 3),
                           deep=np.flatnonzero(depth >= 5), mass=np.full(npart, RHO0 * DX**dim),
                           rho=np.full(npart, RHO0), nl=nl, wfac=wfac, dwfac=dwfac)


def nlargs(c):
    return c.nl.query, c.nl.offsets, c.nl.indices


def corr_matrix(c, det_min=1e-8):
    out = np.zeros((c.n, c.dim, c.dim))
    operators.correction_matrix(c.x, c.mass, c.rho, *nlargs(c), H, c.dwfac, det_min, np.zeros(c.n, np.bool_),
                                out)
    return out


def density(c, u, kind=None):
    kind = np.zeros(c.n, np.int8) if kind is None else kind
    rho, sig, divr, wet = (np.full(c.n, np.nan) for _ in range(4))
    operators.density_rate(c.x, u, c.mass, c.rho, np.full(c.n, RHO0), kind, *nlargs(c), H, c.wfac, c.dwfac,
                           rho, sig, divr, wet)
    return rho, sig, divr, wet


def random_matrix(dim, seed=3):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (dim, dim))


# ----------------------------------------------------------------------------------------- density_rate


@pytest.mark.parametrize("dim", DIMS)
def test_density_rate_regular_lattice(dim):
    c = cloud(dim, 0.0)
    eps = 1e-3
    rho, sig, divr, wet = density(c, -eps * c.x)  # uniform compression u = -eps r
    i = c.interior
    # summation density: rho0 times the lattice sum, exactly (round-off, 1e-12)
    np.testing.assert_allclose(rho[i], RHO0 * LATTICE_SUM[dim], rtol=1e-9)
    # all particles are fluid, so the wet part is the whole density
    np.testing.assert_array_equal(wet, rho)
    # div r matches the lattice values of SPEC.md section 1 within 1 %, and is NOT d (it is 0.99 d / 0.98 d)
    np.testing.assert_allclose(divr[i], DIVR[dim], rtol=1e-2)
    assert np.all(np.abs(divr[i] - dim) > 0.005 * dim)
    # sig_i = (1/rho0) sum M_j u_ij.grad W = eps * div r exactly when M_j = rho0 V_j (round-off 1e-12);
    # it is positive (compression) and therefore close to d eps only up to the lattice factor divr/d
    assert np.all(sig[i] > 0.0)
    np.testing.assert_allclose(sig, eps * divr, rtol=1e-12, atol=1e-15 * eps)
    np.testing.assert_allclose(sig[i], eps * DIVR[dim], rtol=1e-2)
    np.testing.assert_allclose(sig[i], dim * eps, rtol=2.5e-2)  # divr/d = 0.991, 0.982


@pytest.mark.parametrize("dim", DIMS)
def test_density_rate_jittered(dim):
    c = cloud(dim, 0.1)
    eps = 2e-3
    rho, sig, divr, _ = density(c, -eps * c.x)
    i = c.interior
    # the identity sig = eps div r holds for any particle distribution (rho = rho0, M = rho0 V)
    np.testing.assert_allclose(sig, eps * divr, rtol=1e-12, atol=1e-15 * eps)
    assert np.all(sig[i] > 0.0)
    # a 0.1 dx jitter moves the interior mean of div r by ~0.1 %: 1 % is a bound with margin
    assert divr[i].mean() == pytest.approx(DIVR[dim], rel=1e-2)
    assert rho[i].mean() == pytest.approx(RHO0 * LATTICE_SUM[dim], rel=1e-2)


def test_density_rate_against_numpy_reference_with_kinds():
    # a direct numpy evaluation of eq. (9), of sig and of div r from the same neighbour list, with mixed
    # particle kinds, masses and densities; only round-off separates the two (1e-12)
    c = cloud(2, 0.1)
    rng = np.random.default_rng(1)
    kind = rng.choice([kinds.FLUID, kinds.TURBID, kinds.WALL, kinds.DUMMY, kinds.BED], size=c.n)
    kind = kind.astype(np.int8)
    mass = c.mass * rng.uniform(0.8, 1.2, c.n)
    rho = c.rho * rng.uniform(0.95, 1.05, c.n)
    rho0 = np.full(c.n, RHO0) * rng.uniform(0.99, 1.01, c.n)
    u = rng.normal(size=(c.n, 2))
    out = [np.full(c.n, np.nan) for _ in range(4)]
    operators.density_rate(c.x, u, mass, rho, rho0, kind, *nlargs(c), H, c.wfac, c.dwfac, *out)
    rows = np.repeat(c.nl.query, np.diff(c.nl.offsets))
    cols = c.nl.indices
    rij = c.x[rows] - c.x[cols]
    r = np.linalg.norm(rij, axis=1)
    wv = kernel.w_array(r, H, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(r > 0, kernel.dwdr_array(r, H, 2) / r, 0.0)
    ref_rho = np.bincount(rows, mass[cols] * wv, c.n)
    ref_wet = np.bincount(rows, mass[cols] * wv * (kind[cols] <= 1), c.n)
    ref_sig = np.bincount(rows, mass[cols] * f * np.einsum("ij,ij->i", u[rows] - u[cols], rij), c.n) / rho0
    ref_divr = -np.bincount(rows, mass[cols] / rho[cols] * f * r * r, c.n)
    for got, ref in zip(out, (ref_rho, ref_sig, ref_divr, ref_wet), strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.all(out[3] < out[0])  # some neighbours are dry everywhere on this mixture

    # the passes compiled without some of the optional sums (at r^n rho and sig only; at r* all but div r)
    # give the same rho, sig and wet as the full one, and the support counts the pairs inside 2h
    support, wet = np.zeros(c.n, np.int64), np.full(c.n, np.nan)
    for rest in ((), (None, wet, support)):
        rho_p, sig_p = np.full(c.n, np.nan), np.full(c.n, np.nan)
        operators.density_rate(c.x, u, mass, rho, rho0, kind, *nlargs(c), H, c.wfac, c.dwfac, rho_p, sig_p,
                               *rest)
        np.testing.assert_allclose(rho_p, ref_rho, rtol=1e-12)
        np.testing.assert_allclose(sig_p, ref_sig, rtol=1e-12, atol=1e-12 * np.abs(ref_sig).max())
    np.testing.assert_allclose(wet, ref_wet, rtol=1e-12, atol=1e-12 * ref_rho.max())
    np.testing.assert_array_equal(support, np.bincount(rows, r < 2.0 * H, c.n))


# --------------------------------------------------------------- correction matrix, corrected gradient


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("jitter", [0.0, 0.1])
def test_corrected_gradient_exact_for_linear_field(dim, jitter):
    # sum_j V_j (phi_j - phi_i) L_i grad_i W_ij = L_i M_i grad phi = grad phi for linear phi, at every
    # particle including the corners of the cloud (where the uncorrected sum is badly truncated). The
    # component e is corrected_divergence of u = phi e_e. Error is round-off amplified by cond(M) at the
    # corners, ~1e-13; tolerance 1e-10.
    c = cloud(dim, jitter)
    lcorr = corr_matrix(c)
    grad = np.array([0.7, -1.3, 0.4][:dim])
    phi = c.x @ grad + 2.5
    got = np.zeros((c.n, dim))
    for e in range(dim):
        u = np.zeros((c.n, dim))
        u[:, e] = phi
        out = np.full(c.n, np.nan)
        operators.corrected_divergence(c.x, u, c.mass, c.rho, lcorr, *nlargs(c), H, c.dwfac, out)
        got[:, e] = out
    np.testing.assert_allclose(got, np.broadcast_to(grad, got.shape), rtol=0, atol=1e-10)
    # the same with the gradient written out in numpy from the list (independent of corrected_divergence)
    rows = np.repeat(c.nl.query, np.diff(c.nl.offsets))
    cols = c.nl.indices
    rij = c.x[rows] - c.x[cols]
    r = np.linalg.norm(rij, axis=1)
    keep = r > 0
    rows, cols, rij, r = rows[keep], cols[keep], rij[keep], r[keep]
    gw = (kernel.dwdr_array(r, H, dim) / r)[:, None] * rij
    lg = np.einsum("kab,kb->ka", lcorr[rows], gw)
    vol = c.mass / c.rho
    g2 = np.zeros((c.n, dim))
    for e in range(dim):
        g2[:, e] = np.bincount(rows, vol[cols] * (phi[cols] - phi[rows]) * lg[:, e], c.n)
    np.testing.assert_allclose(g2, np.broadcast_to(grad, g2.shape), rtol=0, atol=1e-10)
    # without correction the edge rows are far off: the correction is doing real work there
    edge = np.setdiff1d(np.arange(c.n), c.interior)
    uncorrected = np.zeros((c.n, dim))
    for e in range(dim):
        uncorrected[:, e] = np.bincount(rows, vol[cols] * (phi[cols] - phi[rows]) * gw[:, e], c.n)
    assert np.abs(uncorrected[edge] - grad).max() > 0.1 * np.abs(grad).max()


@pytest.mark.parametrize("dim", DIMS)
def test_correction_matrix_regular_interior(dim):
    # on the complete regular lattice M_i = (divr/d) I, so L_i = d/divr I (round-off, 1e-12)
    c = cloud(dim, 0.0)
    lcorr = corr_matrix(c)
    expected = dim / DIVR[dim] * np.eye(dim)
    np.testing.assert_allclose(lcorr[c.interior], np.broadcast_to(expected, lcorr[c.interior].shape),
                               rtol=0, atol=1e-9)
    # the fallback: L = I where det M < det_min
    fallback = corr_matrix(c, det_min=1e30)
    np.testing.assert_array_equal(fallback, np.broadcast_to(np.eye(dim), fallback.shape))


def test_correction_matrix_isolated_particle_is_identity():
    x = np.array([[0.0, 0.0], [1.0, 1.0], [1.0 + 0.5 * DX, 1.0]])
    nl = neighbours.build(x, np.arange(3), np.arange(3), 2 * H)
    _, dwfac = kernel.factors(2, H)
    out = np.zeros((3, 2, 2))
    operators.correction_matrix(x, np.full(3, RHO0 * DX**2), np.full(3, RHO0), nl.query, nl.offsets,
                                nl.indices, H, dwfac, 1e-8, np.zeros(3, np.bool_), out)
    np.testing.assert_array_equal(out[0], np.eye(2))  # no neighbour: M = 0, det 0 < det_min
    np.testing.assert_array_equal(out[1], np.eye(2))  # one neighbour: M has rank 1, det 0


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("jitter", [0.0, 0.1])
def test_corrected_divergence_exact_for_linear_velocity(dim, jitter):
    # -sum_j V_j u_ij . L_i grad_i W_ij = trace(A) for u = A r + b: exact by construction of L, everywhere
    # in the cloud; round-off (x cond M at the corners) ~1e-13, tolerance 1e-10
    c = cloud(dim, jitter)
    lcorr = corr_matrix(c)
    a = random_matrix(dim)
    u = c.x @ a.T + 0.3
    out = np.full(c.n, np.nan)
    operators.corrected_divergence(c.x, u, c.mass, c.rho, lcorr, *nlargs(c), H, c.dwfac, out)
    np.testing.assert_allclose(out, np.trace(a), rtol=0, atol=1e-10)


# ------------------------------------------------------------------------------------------- laplacian


@pytest.mark.parametrize("dim", DIMS)
def test_laplacian_quadratic_regular(dim):
    # laplacian() is the PPE operator of eq. (13), i.e. div((1/rho) grad phi) with a_ij carrying
    # 8 m_j/(rho_i+rho_j)^2: for rho = rho0 it gives (1/rho0) lap phi, here 2d/rho0 for phi = |r|^2.
    # With eta2 = 0 the regular-lattice value is 2 divr/rho0 exactly (sum a_ij r_ij^2 = 2 divr/rho0), i.e.
    # 2d times divr/d = 0.991 / 0.982: within 2 % everywhere in the interior.
    c = cloud(dim, 0.0)
    phi = (c.x**2).sum(axis=1)
    out = np.full(c.n, np.nan)
    operators.laplacian(c.x, phi, c.mass, c.rho, *nlargs(c), H, c.dwfac, 0.0, out)
    np.testing.assert_allclose(out[c.interior] * RHO0, 2 * dim, rtol=2e-2)
    np.testing.assert_allclose(out[c.interior] * RHO0, 2 * DIVR[dim], rtol=1e-9)
    # eta2 = 0.01 h^2 (the default) damps every weight by r^2/(r^2 + eta2) >= 1/(1 + 0.01/0.69): the result
    # drops by less than 1.5 %, and strictly
    out2 = np.full(c.n, np.nan)
    operators.laplacian(c.x, phi, c.mass, c.rho, *nlargs(c), H, c.dwfac, ETA2, out2)
    ratio = out2[c.interior] / out[c.interior]
    assert np.all((ratio < 1.0) & (ratio > 0.985))


@pytest.mark.parametrize("dim", DIMS)
def test_laplacian_quadratic_jittered(dim):
    # On the jittered lattice the eq. (13) Laplacian is not consistent: its first-moment term
    # sum_j a_ij r_ij . grad phi no longer cancels and its second moment is no longer isotropic, so the
    # pointwise error is O(jitter/dx * |grad phi| / dx) and does not vanish with refinement (here it is
    # comparable to the value itself). The mean over interior rows averages the random part away; with the
    # cloud centred on the origin (small |grad phi|) it stays within 2.5 % over seeds; 5 % tolerance.
    c = cloud(dim, 0.1, centred=True)
    phi = (c.x**2).sum(axis=1)
    out = np.full(c.n, np.nan)
    operators.laplacian(c.x, phi, c.mass, c.rho, *nlargs(c), H, c.dwfac, 0.0, out)
    assert out[c.interior].mean() * RHO0 == pytest.approx(2 * dim, rel=5e-2)
    # and the Laplacian of a constant is zero whatever the distribution (round-off)
    operators.laplacian(c.x, np.full(c.n, 7.0), c.mass, c.rho, *nlargs(c), H, c.dwfac, ETA2, out)
    assert np.all(out == 0.0)


def test_laplacian_weights_symmetric():
    # sum_i V_i L(phi)_i = sum_ij V_i a_ij (phi_j - phi_i) = 0 over a cloud whose rows are all particles,
    # when V_i a_ij is symmetric (equal masses and densities): a discrete Green identity, round-off 1e-12
    c = cloud(3, 0.1)
    phi = np.random.default_rng(4).normal(size=c.n)
    out = np.full(c.n, np.nan)
    operators.laplacian(c.x, phi, c.mass, c.rho, *nlargs(c), H, c.dwfac, ETA2, out)
    assert abs(out.sum()) <= 1e-12 * np.abs(out).sum()


# --------------------------------------------------------------------------------------- pressure_accel


def hydrostatic(c, g=9.81, depth=2.0):
    return RHO0 * g * (depth - c.x[:, -1]), g


def paccel(c, p, lcorr, corrected, symmetric=True, mass=None, rho=None, skip=None, floor=None):
    """operators.pressure_accel: ``symmetric`` True is eq. (10)'s symmetric form, False the difference
    form (1/rho0_i) sum_j V_j (P_j - P_i) grad_i W_ij; ``floor`` the floored symmetric form's F_i."""
    mass = c.mass if mass is None else mass
    rho = c.rho if rho is None else rho
    lcorr = np.zeros((c.n, c.dim, c.dim)) if lcorr is None else lcorr
    skip = np.zeros(c.n, np.bool_) if skip is None else skip
    out = np.full((c.n, c.dim), np.nan)
    is_fs = np.zeros(c.n, np.bool_)
    operators.pressure_accel(c.x, p, mass, rho, np.full(c.n, RHO0), lcorr, is_fs, skip, *nlargs(c), H,
                             c.dwfac, corrected, symmetric, out, floor)
    return out


def pfloor(c, p, skip=None):
    skip = np.zeros(c.n, np.bool_) if skip is None else skip
    out = np.full(c.n, np.nan)
    operators.pressure_floor(c.x, p, skip, *nlargs(c), H, out)
    return out


@pytest.mark.parametrize("dim", DIMS)
def test_pressure_accel_hydrostatic_regular(dim):
    # -grad p / rho for p = rho0 g (H - z) is +g e_z. The symmetric form on the complete regular lattice
    # gives g divr/d exactly (the 2 p_i sum_j V_j grad W_ij term cancels by symmetry): 0.991 g (2D),
    # 0.982 g (3D), so 2 % pointwise; horizontal components cancel to round-off (relative 1e-10 of g,
    # the p_i term is ~ g H / dx = 40 g before cancelling).
    c = cloud(dim, 0.0)
    p, g = hydrostatic(c)
    acc = paccel(c, p, None, False)
    i = c.interior
    np.testing.assert_allclose(acc[i, -1], g, rtol=2e-2)
    np.testing.assert_allclose(acc[i, -1], g * DIVR[dim] / dim, rtol=1e-9)
    np.testing.assert_allclose(acc[i, :-1], 0.0, atol=1e-10 * g)
    # corrected=True with L = I is the uncorrected form (same arithmetic up to the 0.5 (I + I) factor)
    eye = np.broadcast_to(np.eye(dim), (c.n, dim, dim)).copy()
    acc_i = paccel(c, p, eye, True)
    np.testing.assert_allclose(acc_i[i], acc[i], rtol=1e-12, atol=1e-12 * g)
    # with the true correction matrix, L = d/divr I for the particle and all its neighbours (deep rows),
    # so the lattice factor is removed: g to round-off; tolerance 1e-3 as specified
    lcorr = corr_matrix(c)
    acc_c = paccel(c, p, lcorr, True)
    np.testing.assert_allclose(acc_c[c.deep, -1], g, rtol=1e-3)
    np.testing.assert_allclose(acc_c[c.deep, :-1], 0.0, atol=1e-3 * g)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("corrected", [False, True])
def test_pressure_accel_conserves_momentum(dim, corrected):
    # both the symmetric form and the antisymmetrised corrected one, 0.5 (L_i + L_j), give pair forces
    # m_i a_ij = -m_j a_ji: sum_i m_i acc_i = 0 over all rows, on a jittered cloud with a random pressure
    # and unequal masses/densities. Round-off: 1e-12 of sum |m_i acc_i|.
    c = cloud(dim, 0.1)
    rng = np.random.default_rng(8)
    mass = c.mass * rng.uniform(0.8, 1.2, c.n)
    rho = c.rho * rng.uniform(0.97, 1.03, c.n)
    p = rng.uniform(0.0, 1e4, c.n)
    acc = paccel(c, p, corr_matrix(c), corrected, mass=mass, rho=rho)
    momentum = (mass[:, None] * acc).sum(axis=0)
    assert np.all(np.abs(momentum) <= 1e-12 * np.abs(mass[:, None] * acc).sum())


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("corrected", [False, True])
@pytest.mark.parametrize("form", ["difference", "floored"])
def test_pressure_accel_blind_to_pressure_level(dim, corrected, form):
    # the difference form only sees P_j - P_i, the floored symmetric form P - F_i (every floor above zero
    # here, so adding 1e5 to every pressure adds 1e5 to every floor): adding 1e5 to every pressure changes
    # either by round-off only (1e5 * 1e-16 a term, / (rho0 dx), over ~50 neighbours: ~1e-11; atol 1e-8),
    # on a jittered cloud where the symmetric form changes by O(1e5 / (rho0 dx) * jitter) >> 1
    c = cloud(dim, 0.1)
    p = np.random.default_rng(12).uniform(1e3, 2e3, c.n)
    lcorr = corr_matrix(c)

    def accel(q):
        if form == "difference":
            return paccel(c, q, lcorr, corrected, symmetric=False)
        return paccel(c, q, lcorr, corrected, floor=pfloor(c, q))

    np.testing.assert_allclose(accel(p + 1e5), accel(p), rtol=0, atol=1e-8)
    s0 = paccel(c, p, lcorr, corrected, symmetric=True)
    s1 = paccel(c, p + 1e5, lcorr, corrected, symmetric=True)
    assert np.abs(s1 - s0)[c.interior].max() > 1.0
    if form == "floored":  # with every floor at zero it is the symmetric form itself
        np.testing.assert_array_equal(paccel(c, p, lcorr, corrected, floor=np.zeros(c.n)), s0)


@pytest.mark.parametrize("dim", DIMS)
def test_pressure_floor_is_the_least_pressure_of_the_support_not_below_zero(dim):
    # brute force over the cloud: min_j P_j for |r_ij| < 2h (itself included, skipped ones left out),
    # clamped at 0; pressures in [-1e3, 1e4] so that both the clamp and a positive floor occur
    c = cloud(dim, 0.1)
    rng = np.random.default_rng(31)
    p = rng.uniform(-1e3, 1e4, c.n)
    skip = rng.random(c.n) < 0.2
    got = pfloor(c, p, skip)
    r = np.linalg.norm(c.x[:, None, :] - c.x[None, :, :], axis=2)
    inside = (r < 2 * H) & ~skip[None, :]
    np.fill_diagonal(inside, True)
    want = np.maximum(np.where(inside, p[None, :], np.inf).min(axis=1), 0.0)
    np.testing.assert_array_equal(got, want)
    assert 0 < np.count_nonzero(want == 0.0) < c.n


@pytest.mark.parametrize("dim", DIMS)
def test_floored_symmetric_form_hydrostatic_regular(dim):
    # on the complete regular lattice the floor's term cancels as the symmetric form's 2 p_i term does: the
    # same g divr/d for a linear p (round-off 1e-9), and g to 1e-3 with the correction matrix (deep rows)
    c = cloud(dim, 0.0)
    p, g = hydrostatic(c)
    acc = paccel(c, p, None, False, floor=pfloor(c, p))
    np.testing.assert_allclose(acc[c.interior, -1], g * DIVR[dim] / dim, rtol=1e-9)
    np.testing.assert_allclose(acc[c.interior, :-1], 0.0, atol=1e-10 * g)
    acc_c = paccel(c, p, corr_matrix(c), True, floor=pfloor(c, p))
    np.testing.assert_allclose(acc_c[c.deep, -1], g, rtol=1e-3)


@pytest.mark.parametrize("dim", DIMS)
def test_pressure_accel_difference_form_hydrostatic(dim):
    # on the complete regular lattice the two forms coincide for a linear p: g divr/d (round-off 1e-9);
    # with the true correction matrix (deep rows: L_i = L_j = d/divr I) the lattice factor goes: g to 1e-3
    c = cloud(dim, 0.0)
    p, g = hydrostatic(c)
    acc = paccel(c, p, None, False, symmetric=False)
    np.testing.assert_allclose(acc[c.interior, -1], g * DIVR[dim] / dim, rtol=1e-9)
    np.testing.assert_allclose(acc[c.interior, :-1], 0.0, atol=1e-10 * g)
    acc_c = paccel(c, p, corr_matrix(c), True, symmetric=False)
    np.testing.assert_allclose(acc_c[c.deep, -1], g, rtol=1e-3)
    np.testing.assert_allclose(acc_c[c.deep, :-1], 0.0, atol=1e-3 * g)


@pytest.mark.parametrize("dim", DIMS)
def test_pressure_accel_difference_form_exact_on_truncated_supports(dim):
    # a resting tank stays at rest only if -grad P / rho0 = g holds up to the free surface and the walls:
    # the corrected difference form is exact for a linear P on every row, truncated supports included, and
    # even where the summation density falls short of rho0 (it divides by rho0; V_j enters L_j's own sum
    # the same way), down to the corner rows of the cloud, whose M is still invertible at det_min = 1e-8.
    c = cloud(dim, 0.1)
    p, g = hydrostatic(c)
    rho = c.rho * np.random.default_rng(4).uniform(0.8, 1.0, c.n)
    lcorr = np.zeros((c.n, dim, dim))
    no_skip = np.zeros(c.n, np.bool_)
    operators.correction_matrix(c.x, c.mass, rho, *nlargs(c), H, c.dwfac, 1e-8, no_skip, lcorr)
    acc = paccel(c, p, lcorr, True, symmetric=False, rho=rho)
    expect = np.zeros(dim)
    expect[-1] = g
    np.testing.assert_allclose(acc, np.broadcast_to(expect, acc.shape), atol=1e-9 * g)
    # a neighbour left out of both L and the sum does not count: set the top third's pressure to zero
    # (air over a waterline) and skip it; the rows below it still see exactly g
    top = c.x[:, -1] > np.quantile(c.x[:, -1], 0.67)
    operators.correction_matrix(c.x, c.mass, rho, *nlargs(c), H, c.dwfac, 1e-8, top, lcorr)
    acc_s = paccel(c, np.where(top, 0.0, p), lcorr, True, symmetric=False, rho=rho, skip=top)
    np.testing.assert_allclose(acc_s[~top], np.broadcast_to(expect, acc_s[~top].shape), atol=1e-9 * g)


# ----------------------------------------------------------------------------------- velocity_gradient


@pytest.mark.parametrize("dim", DIMS)
def test_velocity_gradient_linear_field(dim):
    # du_l/dx_m of u = A r + b: on the complete regular lattice sum_j V_j (u_j - u_i) (x) grad W_ij =
    # A divr/d exactly, i.e. A within 2 % (the factor is 0.991 / 0.982) entry by entry
    c = cloud(dim, 0.0)
    a = random_matrix(dim)
    u = c.x @ a.T + 0.1
    out = np.full((c.n, dim, dim), np.nan)
    operators.velocity_gradient(c.x, u, c.mass, c.rho, *nlargs(c), H, c.dwfac, out)
    i = c.interior
    np.testing.assert_allclose(out[i], np.broadcast_to(a, out[i].shape), rtol=2e-2, atol=1e-12)
    np.testing.assert_allclose(out[i], np.broadcast_to(a * DIVR[dim] / dim, out[i].shape), rtol=1e-9,
                               atol=1e-12)
    # index order: out[i, l, m] = du_l/dx_m (a non-symmetric A tells the transpose apart)
    assert not np.allclose(a, a.T, rtol=0.1)


# ------------------------------------------------------------------------------------ viscous_sps_accel


@pytest.mark.parametrize("dim", DIMS)
def test_viscous_laminar_quadratic_shear(dim):
    # u_x = c z^2 (z the last coordinate): nu lap u = (2 c nu, 0, ...). The Morris / Shao & Lo form on the
    # complete regular lattice gives 2 c nu divr/d times the eta2 damping (<= 1.5 %): 0.981 (2D), 0.973
    # (3D) measured, so within 5 % everywhere in the interior; the other components are exactly 0.
    c = cloud(dim, 0.0)
    cc, nu = 3.0, 1e-6
    u = np.zeros((c.n, dim))
    u[:, 0] = cc * c.x[:, -1] ** 2
    tau = np.zeros((c.n, dim, dim))
    acc = np.full((c.n, dim), np.nan)
    operators.viscous_sps_accel(c.x, u, c.mass, c.rho, tau, *nlargs(c), H, c.dwfac, nu, NO_EXTRA, ETA2, False,
                                acc)
    i = c.interior
    np.testing.assert_allclose(acc[i, 0], 2 * cc * nu, rtol=5e-2)
    assert np.all(acc[i, 1:] == 0.0)
    # linear in nu, and use_tau with tau = 0 changes nothing
    acc2 = np.full((c.n, dim), np.nan)
    operators.viscous_sps_accel(c.x, u, c.mass, c.rho, tau, *nlargs(c), H, c.dwfac, 2 * nu, NO_EXTRA, ETA2,
                                True, acc2)
    np.testing.assert_allclose(acc2[i], 2 * acc[i], rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("dim", DIMS)
def test_sps_term_matches_pressure_form(dim):
    # the SPS divergence sum_j M_j (tau_j/rho_j^2 + tau_i/rho_i^2) . grad_i W_ij with tau = -p I is the
    # symmetric pressure acceleration -sum_j M_j (p_i/rho_i^2 + p_j/rho_j^2) grad_i W_ij: same pair sum,
    # so only round-off separates them (1e-12 of the scale); nu = 0 switches the laminar term off
    c = cloud(dim, 0.1)
    rng = np.random.default_rng(6)
    p = rng.uniform(0.0, 1e3, c.n)
    rho = c.rho * rng.uniform(0.97, 1.03, c.n)
    tau = -p[:, None, None] * np.eye(dim)
    u = rng.normal(size=(c.n, dim))
    a_sps = np.full((c.n, dim), np.nan)
    operators.viscous_sps_accel(c.x, u, c.mass, rho, tau, *nlargs(c), H, c.dwfac, 0.0, NO_EXTRA, ETA2, True,
                                a_sps)
    a_p = paccel(c, p, None, False, rho=rho)
    np.testing.assert_allclose(a_sps, a_p, rtol=0, atol=1e-12 * np.abs(a_p).max())



@pytest.mark.parametrize("dim", DIMS)
def test_sps_term_with_shear_stresses_matches_the_pair_sum(dim):
    # a full symmetric stress (off-diagonal entries too, as the SPS and the bed's wall function give): the
    # loop packs tau's upper triangle and takes tau_i out of the sum, so compare it with the pair sum of
    # Wang et al. 2018 eq. (11) written out in numpy; a mixed-up entry would be off by the stress's size
    c = cloud(dim, 0.1)
    rng = np.random.default_rng(11)
    a = rng.normal(size=(c.n, dim, dim))
    tau = a + a.transpose(0, 2, 1)
    rho = c.rho * rng.uniform(0.97, 1.03, c.n)
    acc = np.full((c.n, dim), np.nan)
    operators.viscous_sps_accel(c.x, np.zeros((c.n, dim)), c.mass, rho, tau, *nlargs(c), H, c.dwfac, 0.0,
                                NO_EXTRA, ETA2, True, acc)
    q, off, idx = nlargs(c)
    rows = np.repeat(q, np.diff(off))
    rij = c.x[rows] - c.x[idx]
    r = np.linalg.norm(rij, axis=1)
    f = kernel.dwdr_array(r, H, dim) / np.maximum(r, 1e-300)
    t = tau[idx] / rho[idx, None, None] ** 2 + tau[rows] / rho[rows, None, None] ** 2
    pair = c.mass[idx, None] * f[:, None] * np.einsum("kab,kb->ka", t, rij)
    expect = np.zeros((c.n, dim))
    np.add.at(expect, rows, pair)
    np.testing.assert_allclose(acc[q], expect[q], rtol=0, atol=1e-12 * np.abs(expect).max())

def test_rows_only_written():
    # entries of particles that are not rows are left alone (docstring contract)
    c = cloud(2, 0.1)
    rows = c.interior[::3]
    nl = neighbours.build(c.x, rows, np.arange(c.n), 2 * H)
    out = np.full(c.n, -123.0)
    phi = (c.x**2).sum(axis=1)
    operators.laplacian(c.x, phi, c.mass, c.rho, nl.query, nl.offsets, nl.indices, H, c.dwfac, ETA2, out)
    full = np.full(c.n, np.nan)
    operators.laplacian(c.x, phi, c.mass, c.rho, *nlargs(c), H, c.dwfac, ETA2, full)
    others = np.setdiff1d(np.arange(c.n), rows)
    assert np.all(out[others] == -123.0)
    np.testing.assert_allclose(out[rows], full[rows], rtol=1e-12)


@pytest.mark.parametrize("dim", DIMS)
def test_correction_matrix_identity_on_a_nearly_flat_support(dim):
    # neighbours on a line, spread 1e-3 dx across it: det M (3e-6 in 2D, 2e-12 in 3D) passes a det_min
    # of 1e-14, but cond M is ~4e5 / 1e6 and L = M^-1 would amplify any gradient across the line as much;
    # the SPEC 3.2 fallback gives L = I there (cond > 1e3). A well-spread support keeps its L.
    rng = np.random.default_rng(5)
    along = np.linspace(-2.0, 2.0, 9) * DX
    x = np.zeros((along.size, dim))
    x[:, 0] = along
    x[:, 1:] = rng.normal(scale=1e-3 * DX, size=(along.size, dim - 1))
    n = x.shape[0]
    mass, rho = np.full(n, RHO0 * DX**dim), np.full(n, RHO0)
    rows = np.array([along.size // 2])
    nl = neighbours.build(x, rows, np.arange(n), 2 * H)
    out = np.zeros((n, dim, dim))
    _, dwfac = kernel.factors(dim, H)
    operators.correction_matrix(x, mass, rho, rows, nl.offsets, nl.indices, H, dwfac, 1e-14,
                                np.zeros(n, np.bool_), out)
    np.testing.assert_array_equal(out[rows[0]], np.eye(dim))
    c = cloud(dim, 0.1)
    lcorr = corr_matrix(c)
    assert not np.allclose(lcorr[c.deep], np.eye(dim))
