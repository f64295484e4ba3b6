"""Critical bed shear stress: horizontal bed (SPEC 9.1) and Dey's (2003) slope correction (SPEC 9.2)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SHIELDS_FITS = ("soulsby_whitehouse", "van_rijn", "guo", "brownlie", "cao")


def water_viscosity(temperature_c: float) -> float:
    """Kinematic viscosity of fresh water, m^2/s: Vogel's equation for the dynamic viscosity over the
    density of the Kell/IAPWS fit; 1.004e-6 at 20 C, 1.139e-6 at 15 C, 1.307e-6 at 10 C (SPEC 9.1's
    table) within 0.5 %."""
    if not 0.0 <= temperature_c <= 40.0:
        raise ValueError(f"water temperature {temperature_c} C outside 0-40 C")
    mu = 2.414e-5 * 10.0 ** (247.8 / (temperature_c + 273.15 - 140.0))  # Pa s
    t = temperature_c
    rho = 1000.0 * (1.0 - (t + 288.9414) / (508929.2 * (t + 68.12963)) * (t - 3.9863) ** 2)
    return mu / rho


def settling_velocity(d: float, s: float, nu: float, g: float = 9.81) -> float:
    """Fall velocity of a natural grain, Ferguson & Church (2004): w_s = R g d^2 / (C1 nu + sqrt(0.75 C2
    R g d^3)), R = s - 1, C1 = 18, C2 = 1 (natural grains, sieve diameters; the Stokes limit for fine
    sand)."""
    r = s - 1.0
    return r * g * d * d / (18.0 * nu + math.sqrt(0.75 * r * g * d**3))


def d_star(d: float, s: float, nu: float, g: float = 9.81) -> float:
    """Dimensionless grain size D* = d [g (s - 1) / nu^2]^(1/3)."""
    return d * (g * (s - 1.0) / nu**2) ** (1.0 / 3.0)


def shields(fit: str, d: float, s: float, nu: float, g: float = 9.81) -> float:
    """Critical Shields number theta_c of a horizontal bed (SPEC 9.1's fits)."""
    ds = d_star(d, s, nu, g)
    if fit == "soulsby_whitehouse":  # Soulsby & Whitehouse 1997
        return 0.30 / (1.0 + 1.2 * ds) + 0.055 * (1.0 - math.exp(-0.020 * ds))
    if fit == "van_rijn":  # Van Rijn 1984, piecewise in D*
        if ds <= 4:
            return 0.24 / ds
        if ds <= 10:
            return 0.14 * ds**-0.64
        if ds <= 20:
            return 0.04 * ds**-0.10
        if ds <= 150:
            return 0.013 * ds**0.29
        return 0.055
    if fit == "guo":  # Guo 2002
        return 0.23 / ds + 0.054 * (1.0 - math.exp(-(ds**0.85) / 23.0))
    if fit == "brownlie":  # Brownlie 1981, in the particle Reynolds number
        rp = math.sqrt((s - 1.0) * g * d) * d / nu
        return 0.22 * rp**-0.6 + 0.06 * math.exp(-17.77 * rp**-0.6)
    if fit == "cao":  # Cao, Pender & Meng 2006, in Re_p = d sqrt((s-1) g d)/nu
        rp = math.sqrt((s - 1.0) * g * d) * d / nu
        if rp < 6.61:
            return 0.1414 * rp**-0.2306
        if rp < 282.84:
            return (1.0 + (0.0223 * rp) ** 2.8358) ** 0.3542 / (3.0946 * rp**0.6769)
        return 0.045
    raise ValueError(f"unknown Shields fit {fit!r}; allowed: {', '.join(SHIELDS_FITS)}")


def critical_stress(fit: str, d: float, rho_s: float, rho_w: float, nu: float, g: float = 9.81) -> float:
    """tau_c = theta_c (rho_s - rho_w) g d, Pa."""
    return shields(fit, d, rho_s / rho_w, nu, g) * (rho_s - rho_w) * g * d


@njit(cache=True)
def dey_ratio(n, t, tan_phi, eta):
    """Dey's (2003) slope factor tau^_c = tau_cs / tau_co for a grain on a bed of unit normal ``n``
    (n_z > 0) under a near-bed flow along the unit tangent ``t``, Wang et al. 2018 eq. (21) in SPEC 9.2's
    vector form: A = -t_z + eta tan^2 phi n_z, C = n_z^2 tan^2 phi - (1 - n_z^2),
    tau^_c = [-A + sqrt(A^2 + (1 - eta^2 tan^2 phi) C)] / ((1 - eta tan phi) tan phi).
    1 on a flat bed; below 1 on a downslope, above on an upslope. 0 where the slope is beyond repose for
    this flow direction (the grain is unstable: erode it)."""
    dim = n.shape[0]
    nz = n[dim - 1]
    tz = t[dim - 1]
    t2 = tan_phi * tan_phi
    a = -tz + eta * t2 * nz
    c = nz * nz * t2 - (1.0 - nz * nz)
    disc = a * a + (1.0 - eta * eta * t2) * c
    if disc < 0.0:
        return 0.0
    r = (-a + np.sqrt(disc)) / ((1.0 - eta * tan_phi) * tan_phi)
    return max(r, 0.0)


def dey_ratio_angles(alpha: float, beta: float, gamma: float, phi: float, eta: float) -> float:
    """Eq. (21) in Dey's angles (radians): beta longitudinal slope (> 0 downslope along the flow), alpha
    transverse slope, gamma the flow's angle to the longitudinal downslope axis. The reference for the
    vector form."""
    tp = math.tan(phi)
    a = (math.cos(gamma) * math.sin(beta) + math.sin(gamma) * math.sin(alpha)
         + eta * tp**2 * math.sqrt(math.cos(beta) ** 2 - math.sin(alpha) ** 2))
    c = (math.cos(beta) ** 2 - math.sin(alpha) ** 2) * tp**2 - math.sin(beta) ** 2 - math.sin(alpha) ** 2
    disc = a * a + (1.0 - eta**2 * tp**2) * c
    if disc < 0:
        return 0.0
    return max((-a + math.sqrt(disc)) / ((1.0 - eta * tp) * tp), 0.0)
