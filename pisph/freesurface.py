"""Free-surface flags for the PPE Dirichlet rows (SPEC 5)."""

import numpy as np


def flags(method: str, threshold: float, rows: np.ndarray, rho: np.ndarray, rho0: np.ndarray,
          divr: np.ndarray, n: int) -> np.ndarray:
    """``density``: rho*_i < threshold rho0_i (Wang et al. 2018 sec. 2.3, threshold 0.9);
    ``div_r``: div r_i < threshold (Lee et al. 2008)."""
    fs = np.zeros(n, bool)
    if method == "density":
        fs[rows] = rho[rows] < threshold * rho0[rows]
    elif method == "div_r":
        fs[rows] = divr[rows] < threshold
    else:
        raise ValueError(f"unknown free-surface method {method!r}; allowed: density, div_r")
    return fs
