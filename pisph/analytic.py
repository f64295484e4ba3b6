"""Analytic solutions the verification tests and the benchmarks compare with."""

from __future__ import annotations

import numpy as np


def poiseuille_startup(y, t: float, H: float, F: float, nu: float, terms: int = 60):
    """Start-up of plane Poiseuille flow between walls at y = 0 and H driven by the body force F from rest
    (Morris, Fox & Zhu 1997, eq. (21)): u(y, t)."""
    u = F / (2 * nu) * y * (H - y)
    for k in range(terms):
        m = 2 * k + 1
        u -= 4 * F * H * H / (nu * np.pi**3 * m**3) * np.sin(np.pi * y * m / H) * np.exp(
            -(m * m) * np.pi**2 * nu * t / H**2)
    return u
