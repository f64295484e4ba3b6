"""SPS/Smagorinsky stress (Wang et al. 2018 eqs. (3)-(5)) on velocity gradients with known answers."""

import numpy as np

from pisph import viscosity


def stress(grad, rho=1000.0, cs_dx2=9.0e-6):
    n = grad.shape[0]
    tau = np.zeros_like(grad)
    nut = np.zeros(n)
    viscosity.sps_stress(grad, np.full(n, rho), np.arange(n), np.full(n, cs_dx2), tau, nut)
    return tau, nut


def test_simple_shear():
    """u = (gamma y, 0): S_xy = gamma/2, |S| = sqrt(2 S:S) = gamma, nu_t = (Cs dx)^2 gamma,
    tau_xy = 2 rho nu_t S_xy = rho nu_t gamma, no normal stress."""
    g = np.zeros((1, 2, 2))
    g[0, 0, 1] = 3.0  # du_x/dy
    tau, nut = stress(g)
    assert np.isclose(nut[0], 9.0e-6 * 3.0, rtol=1e-12)
    assert np.isclose(tau[0, 0, 1], 1000.0 * nut[0] * 3.0, rtol=1e-12)
    assert np.isclose(tau[0, 1, 0], tau[0, 0, 1]) and np.allclose(np.diag(tau[0]), 0.0)


def test_rotation_carries_no_stress_and_stress_is_traceless():
    """A rigid rotation has S = 0; a 3D strain gives a symmetric, traceless (deviatoric) tau."""
    rot = np.zeros((1, 3, 3))
    rot[0, 0, 1], rot[0, 1, 0] = 2.0, -2.0
    tau, nut = stress(rot)
    assert nut[0] == 0.0 and np.allclose(tau, 0.0)
    rng = np.random.default_rng(3)
    tau, nut = stress(rng.normal(size=(5, 3, 3)))
    assert np.all(nut > 0)
    assert np.allclose(tau, np.transpose(tau, (0, 2, 1)))
    assert np.allclose(np.trace(tau, axis1=1, axis2=2), 0.0, atol=1e-12)


def test_mixing_length_gives_the_log_law_under_the_channel_stress():
    """l = kappa z sqrt(1 - z/H): the stress rho l^2 (du/dz)^2 of the log law du/dz = u*/(kappa z) is the
    open-channel stress rho u*^2 (1 - z/H) at every height."""
    H, u_star = 0.54, 0.013
    z = np.linspace(0.01, 0.53, 27)
    l2 = viscosity.mixing_length2(z, H)
    log_law_gradient = u_star / (viscosity.KAPPA * z)
    np.testing.assert_allclose(l2 * log_law_gradient**2, u_star**2 * (1 - z / H), rtol=1e-12)
