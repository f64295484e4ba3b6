"""Particle shifting (pisph.shifting, SPEC 8) on a 2D block of water with a flat free surface on top.

The block is a lattice of spacing DX, 14 x 10 particles, its top row flagged free surface; every particle
moves at U along x, so the diffusion coefficient D = A h |u| dt is the same everywhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from pisph import kernel, neighbours, shifting
from pisph.geometry.lattice import grid

DX = 0.05
H = 1.2 * DX
RHO0 = 1000.0
U, DT, COEFF = 1.0, 0.01, 2.0
NX, NZ = 14, 10


def block(jitter=0.0, seed=3):
    idx = grid([NX, NZ], 1.0, np.zeros(2))
    x = (idx + np.random.default_rng(seed).uniform(-jitter, jitter, idx.shape)) * DX
    return idx, x


def shift(x, is_fs, with_layer, radius=2.0 * H, u=U, freeze=False):
    n = x.shape[0]
    everyone = np.arange(n)
    nl = neighbours.build(x, everyone, everyone, radius)
    wfac, dwfac = kernel.factors(2, H)
    vel = np.zeros((n, 2))
    vel[:, 0] = u
    dr, du = np.zeros((n, 2)), np.zeros((n, 2))
    shifting._shift(x, vel, np.full(n, RHO0 * DX**2), np.full(n, RHO0), is_fs, nl.query, nl.offsets,
                    nl.indices, H, wfac, dwfac, DX, COEFF, DT, with_layer, freeze, dr, du)
    return dr, du


def surface(idx):
    return idx[:, 1] == NZ - 1


def test_a_displaced_particle_is_shifted_back_and_the_lattice_stays():
    # inside the block the lattice's concentration gradient is 0 by symmetry: no shift; a particle
    # displaced by 0.2 dx is shifted back towards its site, by less than the displacement
    idx, x = block()
    fs = surface(idx)
    dr, _ = shift(x, fs, False)
    inner = (idx[:, 0] >= 3) & (idx[:, 0] <= NX - 4) & (idx[:, 1] >= 3) & (idx[:, 1] <= NZ - 5)
    assert np.abs(dr[inner]).max() < 1e-12 * DX
    k = np.flatnonzero((idx[:, 0] == NX // 2) & (idx[:, 1] == 4))[0]
    push = np.array([0.2, -0.1]) * DX
    x[k] += push
    dr, _ = shift(x, fs, False)
    assert dr[k] @ push < 0.0, dr[k]
    assert 0.0 < np.linalg.norm(dr[k]) < np.linalg.norm(push)


@pytest.mark.parametrize("with_layer", [False, True])
def test_the_surface_shifts_only_along_itself(with_layer):
    # on the flat surface the truncated support's gradient is vertical: the full Fickian shift would lift
    # the top row out of the water. Only its tangential part is kept, on the surface and, with the layer,
    # on the row under it; without the layer that row keeps its normal shift
    idx, x = block()
    fs = surface(idx)
    mid = (idx[:, 0] >= 3) & (idx[:, 0] <= NX - 4)
    top, under = mid & fs, mid & (idx[:, 1] == NZ - 2)
    dr, _ = shift(x, fs, with_layer)
    assert np.abs(dr[top]).max() < 1e-12 * DX
    if with_layer:
        assert np.abs(dr[under]).max() < 1e-12 * DX
    else:
        assert np.all(dr[under, 1] > 1e-4 * DX), dr[under]
        assert np.abs(dr[under, 0]).max() < 1e-12 * DX
    # a surface particle displaced along the surface is shifted back, mostly along it (the normal, the
    # plain kernel sum's gradient, tilts with the displacement: measured 0.086 dx back and 0.02 dx down
    # for 0.2 dx). Taking the normal from the shift's own direction left nothing to shift
    k = np.flatnonzero(top)[2]
    x[k, 0] += 0.2 * DX
    dr, _ = shift(x, fs, with_layer)
    assert dr[k, 0] < -0.02 * DX, dr[k]
    assert abs(dr[k, 1]) < 0.5 * abs(dr[k, 0]), dr[k]


@pytest.mark.parametrize("with_layer", [False, True])
def test_the_verlet_skin_changes_nothing(with_layer):
    # the pair loop has no branch on r < 2h: neighbours beyond the support (a skin of 0.6 dx here) add
    # exactly 0 to the sums and are not counted as surface neighbours
    idx, x = block(jitter=0.15)
    fs = surface(idx)
    dr, du = shift(x, fs, with_layer)
    dr_skin, du_skin = shift(x, fs, with_layer, radius=2.0 * H + 0.6 * DX)
    assert np.abs(dr).max() > 1e-3 * DX
    np.testing.assert_allclose(dr_skin, dr, rtol=0, atol=1e-12 * DX)
    np.testing.assert_allclose(du_skin, du, rtol=0, atol=1e-12 * U)


def test_the_shift_is_capped_and_scales_with_speed():
    # D = A h |u| dt: half the speed, half the shift; a fast flow is capped at MAX_SHIFT dx a step
    idx, x = block(jitter=0.15)
    fs = surface(idx)
    dr, _ = shift(x, fs, False, u=0.01)
    dr_half, _ = shift(x, fs, False, u=0.005)
    np.testing.assert_allclose(dr_half, 0.5 * dr, rtol=1e-9, atol=1e-15 * DX)
    dr_fast, _ = shift(x, fs, False, u=100.0)
    mag = np.linalg.norm(dr_fast, axis=1)
    assert mag.max() <= shifting.MAX_SHIFT * DX * (1 + 1e-12)
    assert mag.max() > 0.99 * shifting.MAX_SHIFT * DX


def test_the_packing_freezes_the_surface_layer():
    # freeze_surface (the packing before t = 0): the surface and the row under it do not move at all, so
    # the water level stays where the builder put it; the particles below still shift
    idx, x = block(jitter=0.15)
    fs = surface(idx)
    dr, _ = shift(x, fs, True, freeze=True)
    dr_free, _ = shift(x, fs, True)
    top_two = idx[:, 1] >= NZ - 2  # the row under the surface is within 2h of it, jitter or not
    deep = idx[:, 1] < NZ - 4  # more than 2h below it
    assert np.abs(dr[top_two]).max() == 0.0
    assert np.abs(dr_free[top_two]).max() > 1e-3 * DX
    np.testing.assert_array_equal(dr[deep], dr_free[deep])
