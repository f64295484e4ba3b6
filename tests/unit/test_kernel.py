"""Cubic B-spline kernel (pisph.kernel): normalisation, lattice sums, derivative, support, continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pisph import kernel, neighbours
from pisph.geometry.lattice import grid

H_FACTOR = 1.2  # h = 1.2 dx (SPEC.md section 1)


def test_sigma_values():
    # exact constants of the cubic B-spline normalisation; pure arithmetic, so round-off only
    assert kernel.SIGMA[1] == pytest.approx(2.0 / 3.0, rel=1e-15)
    assert kernel.SIGMA[2] == pytest.approx(10.0 / (7.0 * math.pi), rel=1e-15)
    assert kernel.SIGMA[3] == pytest.approx(1.0 / math.pi, rel=1e-15)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_factors_match_array_functions(dim):
    # the scalar njit functions with kernel.factors() prefactors and the *_array helpers are two code
    # paths for the same formula: they may differ only by round-off (1e-14 relative)
    h = 0.037
    wfac, dwfac = kernel.factors(dim, h)
    assert wfac == pytest.approx(kernel.SIGMA[dim] / h**dim, rel=1e-14)
    assert dwfac == pytest.approx(kernel.SIGMA[dim] / h ** (dim + 1), rel=1e-14)
    r = np.linspace(0.0, 2.5 * h, 101)
    w_s = np.array([kernel.w(v, 1.0 / h, wfac) for v in r])
    dw_s = np.array([kernel.dwdr(v, 1.0 / h, dwfac) for v in r])
    np.testing.assert_allclose(w_s, kernel.w_array(r, h, dim), rtol=1e-14, atol=0.0)
    np.testing.assert_allclose(dw_s, kernel.dwdr_array(r, h, dim), rtol=1e-14, atol=0.0)


def _gauss_legendre(a, b, n):
    t, wt = np.polynomial.legendre.leggauss(n)
    return 0.5 * (b - a) * t + 0.5 * (a + b), 0.5 * (b - a) * wt


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_normalisation_radial_gauss_legendre(dim):
    # int W dV = int_0^2h W(r) S_d r^(d-1) dr with S_1 = 2, S_2 = 2 pi, S_3 = 4 pi. W is a cubic polynomial
    # on [0, h] and on [h, 2h], so 8-point Gauss-Legendre on each piece is exact: round-off only, 1e-12.
    h = 0.7
    surface = {1: 2.0, 2: 2.0 * math.pi, 3: 4.0 * math.pi}[dim]
    total = 0.0
    for a, b in ((0.0, h), (h, 2.0 * h)):
        r, wt = _gauss_legendre(a, b, 8)
        total += np.sum(wt * kernel.w_array(r, h, dim) * surface * r ** (dim - 1))
    assert total == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim, cells_per_h", [(2, 40), (3, 16)])
def test_normalisation_cartesian_quadrature(dim, cells_per_h):
    # midpoint rule over the plane / space on a fine Cartesian grid (spacing h/40 in 2D, h/16 in 3D).
    # W is C2 with compact support, so the midpoint error is O(s^2 W'') with heavy cancellation and far
    # below 1e-4 at these spacings (the coarse h/1.2 lattice already gets 2.4e-4 and 8e-4, see below).
    h = 1.0
    s = h / cells_per_h
    m = int(round(2.0 * h / s))
    axis = (np.arange(-m, m) + 0.5) * s
    mesh = np.meshgrid(*([axis] * dim), indexing="ij")
    r = np.sqrt(sum(c * c for c in mesh)).ravel()
    total = kernel.w_array(r, h, dim).sum() * s**dim
    assert total == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("dim, expected", [(2, 0.9998), (3, 1.0008)])
def test_lattice_sum(dim, expected):
    # sum_j dx^d W_ij over a regular lattice with h = 1.2 dx: SPEC.md values 0.9998 (2D), 1.0008 (3D),
    # quoted to 4 decimals; 2e-4 absolute covers that rounding (computed: 0.999757, 1.000810).
    dx = 0.02
    h = H_FACTOR * dx
    pts = grid([7] * dim, dx, -3 * dx * np.ones(dim))  # offsets -3..3 cover the 2.4 dx support
    r = np.linalg.norm(pts, axis=1)
    total = dx**dim * kernel.w_array(r, h, dim).sum()
    assert total == pytest.approx(expected, abs=2e-4)
    assert total != pytest.approx(1.0, abs=1e-5)  # the lattice sum is *not* exactly 1 (dim-dependent)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_derivative_matches_finite_difference(dim):
    # central difference with step 1e-5 h: truncation error ~ step^2 |W'''| / 6 ~ 1e-10 of the scale,
    # round-off ~ 1e-16 / 1e-5 = 1e-11; measured relative to max|dW/dr| because pointwise relative error is
    # meaningless where dW/dr -> 0 (q = 0, q -> 2). Tolerance 1e-6 of that scale.
    h = 0.3
    eps = 1e-5 * h
    q = np.linspace(0.0, 2.2, 2201)
    q = q[(np.abs(q - 1.0) > 1e-3) & (np.abs(q - 2.0) > 1e-3) & (q > 1e-3)]  # skip kinks of W''' only
    r = q * h
    fd = (kernel.w_array(r + eps, h, dim) - kernel.w_array(r - eps, h, dim)) / (2.0 * eps)
    dw = kernel.dwdr_array(r, h, dim)
    scale = np.abs(dw).max()
    assert np.abs(fd - dw).max() <= 1e-6 * scale
    assert np.all(dw <= 0.0)  # monotone decreasing kernel


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_support_and_continuity(dim):
    h = 0.5
    r_out = h * np.array([2.0, 2.0 + 1e-12, 2.3, 10.0])
    assert np.all(kernel.w_array(r_out, h, dim) == 0.0)
    assert np.all(kernel.dwdr_array(r_out, h, dim) == 0.0)
    assert kernel.dwdr_array(np.array([0.0]), h, dim)[0] == 0.0  # smooth peak
    # continuity at q = 1 and q = 2: both sides at q +- 1e-9 differ by O(1e-9) * max|W'| (W is C2, W' C1);
    # a jump in the piecewise formula would be O(wfac) instead. Tolerance 1e-7 of the function scale.
    wfac, dwfac = kernel.factors(dim, h)
    for qc in (1.0, 2.0):
        r = h * np.array([qc - 1e-9, qc + 1e-9])
        wv = kernel.w_array(r, h, dim)
        dv = kernel.dwdr_array(r, h, dim)
        assert abs(wv[0] - wv[1]) <= 1e-7 * wfac
        assert abs(dv[0] - dv[1]) <= 1e-7 * dwfac
    # the known values f(1) = 1/4, f'(1) = -3/4 on both sides of the join
    assert kernel.w_array(np.array([h]), h, dim)[0] == pytest.approx(0.25 * wfac, rel=1e-14)
    assert kernel.dwdr_array(np.array([h * (1 - 1e-12)]), h, dim)[0] == pytest.approx(-0.75 * dwfac, rel=1e-9)
    assert kernel.dwdr_array(np.array([h]), h, dim)[0] == pytest.approx(-0.75 * dwfac, rel=1e-14)
    assert kernel.w_array(np.array([0.0]), h, dim)[0] == pytest.approx(wfac, rel=1e-15)


@pytest.mark.parametrize("dim, expected", [(2, 20), (3, 56)])
def test_neighbour_count_on_lattice(dim, expected):
    # within r < 2h = 2.4 dx: offsets with |k|^2 <= 5 (sqrt(6) = 2.449 > 2.4), self excluded. Exact count.
    dx = 0.1
    h = H_FACTOR * dx
    n = 9
    idx = grid([n] * dim, 1.0, np.zeros(dim))
    x = idx * dx
    nl = neighbours.build(x, np.arange(len(x)), np.arange(len(x)), 2.0 * h)
    interior = np.all((idx >= 3) & (idx <= n - 4), axis=1)
    counts = np.diff(nl.offsets) - 1  # self is in every row
    assert np.all(counts[interior] == expected)
    # direct check against the kernel support: the same pairs have W > 0
    i = int(np.flatnonzero(interior)[0])
    r = np.linalg.norm(x - x[i], axis=1)
    assert np.count_nonzero(kernel.w_array(r, h, dim) > 0.0) - 1 == expected
