"""Free-surface flags (pisph.freesurface): the density criterion and the sparse-support guard."""

from __future__ import annotations

import numpy as np

from pisph import freesurface, neighbours, operators
from pisph.kernel import factors, w_array
from pisph.scheme import lattice_sum


def support_counts(x, rows, nl, h):
    """Particles within 2h of each row, itself included, as the density pass at r* counts them for the
    guard (``operators.density_rate``'s ``support_out``)."""
    n, dim = x.shape
    wfac, dwfac = factors(dim, h)
    ones = np.ones(n)
    support = np.zeros(n, np.int64)
    operators.density_rate(x, np.zeros((n, dim)), ones, ones, ones, np.zeros(n, np.int8), rows, nl.offsets,
                           nl.indices, h, wfac, dwfac, np.zeros(n), np.zeros(n), None, None, support)
    return support


def test_lattice_support_counts_the_full_support():
    # lattice points within 2h = 2.4 dx, the point itself included, and the guard's share of them
    assert freesurface.lattice_support(2, 1.2) == 21
    assert freesurface.lattice_support(3, 1.2) == 57
    assert (freesurface.min_support(2, 1.2), freesurface.min_support(3, 1.2)) == (14, 39)


def test_the_guard_reaches_no_deeper_than_the_top_layer_of_a_flat_surface():
    """Under a flat free surface of a lattice the top layer may be flagged (the density criterion flags
    it anyway), the second layer must not: its PPE rows carry the pressure up to the surface."""
    for dim in (2, 3):
        dx, h = 1.0, 1.2
        g = np.arange(9) * dx
        x = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
        everyone = np.arange(len(x))
        nl = neighbours.build(x, everyone, everyone, 2.0 * h)
        fs = np.zeros(len(x), bool)
        freesurface.sparse_supports(np.zeros(len(x), np.int8), everyone, support_counts(x, everyone, nl, h),
                                    freesurface.min_support(dim, 1.2), fs)
        inner = np.all((x[:, :-1] >= 3) & (x[:, :-1] <= 5), axis=1)  # away from the side faces
        top = x[:, -1]
        assert not fs[inner & (top == 7)].any() and not fs[inner & (top <= 6) & (top >= 2)].any(), dim


def test_a_tight_droplet_is_free_surface_although_it_is_dense_enough():
    """A block of water and, far from it, three particles a fifth of h apart: their summation density
    passes the density criterion (0.9 rho0), yet each has 3 particles in its support against 21 in a
    full lattice, so the guard flags them; the block's interior keeps its PPE rows."""
    dx, h = 0.01, 0.012
    g = np.arange(12) * dx
    block = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    drop = np.array([[0.5, 0.5], [0.5 + 0.2 * h, 0.5], [0.5 + 0.1 * h, 0.5 + 0.17 * h]])
    x = np.vstack([block, drop])
    n = len(x)
    everyone = np.arange(n)
    nl = neighbours.build(x, everyone, everyone, 2.0 * h)
    rho = np.zeros(n)  # summation density, rho0 = 1000 on the lattice: m_j W_ij = 1000 dx^2 W_ij
    for a in range(n):
        nb = nl.indices[nl.offsets[a]: nl.offsets[a + 1]]
        rho[a] = 1000.0 * np.sum(w_array(np.linalg.norm(x[nb] - x[a], axis=1) / dx, 1.2, 2))
    rho0 = np.full(n, 1000.0 * lattice_sum(2, 1.2))
    kind = np.zeros(n, np.int8)
    least = freesurface.min_support(2, 1.2)
    fs = freesurface.flags("density", 0.9, everyone, rho, rho0, None, n)
    assert not fs[-3:].all(), "the droplet must pass the density criterion for this test to mean anything"
    support = support_counts(x, everyone, nl, h)
    assert support[-1] == 3 and support[: len(block)].max() == 21
    freesurface.sparse_supports(kind, everyone, support, least, fs)
    assert fs[-3:].all()
    interior = np.all((block > 3 * dx) & (block < 8 * dx), axis=1)
    assert not fs[: len(block)][interior].any()
    # wall particles are not the guard's business (they are wet or dry by their own rule)
    kind[-3:] = 2
    fs_walls = freesurface.flags("density", 0.9, everyone, rho, rho0, None, n)
    freesurface.sparse_supports(kind, everyone, support, least, fs_walls)
    assert not fs_walls[-3:].any()
