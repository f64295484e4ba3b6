"""The projection step's updates of the moving particles (SPEC 2.2 steps 4, 8 and 10) and the step's
extremes, each one pass over the moving rows (numba). As numpy expressions on ``x[rows]`` they were a
dozen gathers, scatters and temporaries of the moving set a step: 8 ms a step on the 58k tank, one core.
The arithmetic is numpy's, operation for operation, so the results are the same to the bit."""

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def predict(x, u, acc, accel, rows, dt, x_n, u_n, x_star):
    """u* = u^n + dt (a + g + f), r* = r^n + dt u* (Shao & Lo 2003; SPEC 2.2 steps 3-4), in place;
    r^n, u^n and r* of row a go to x_n[a], u_n[a] and x_star[a]."""
    for a in prange(rows.size):
        i = rows[a]
        for d in range(x.shape[1]):
            x_n[a, d] = x[i, d]
            u_n[a, d] = u[i, d]
            u[i, d] = u_n[a, d] + dt * (acc[i, d] + accel[d])
            x[i, d] = x_n[a, d] + dt * u[i, d]
            x_star[a, d] = x[i, d]


@njit(parallel=True, cache=True)
def correct(x, u, acc_p, rows, dt, x_n, u_n, centred):
    """u^{n+1} = u* + dt a_p, then r^{n+1} = r^n + dt (u^n + u^{n+1}) / 2 (``centred``, Shao & Lo 2003)
    or r^n + dt u^{n+1} (SPEC 2.2 steps 8 and 10), in place."""
    half = 0.5 * dt
    for a in prange(rows.size):
        i = rows[a]
        for d in range(x.shape[1]):
            u[i, d] = u[i, d] + dt * acc_p[i, d]
            if centred:
                x[i, d] = x_n[a, d] + half * (u_n[a, d] + u[i, d])
            else:
                x[i, d] = x_n[a, d] + dt * u[i, d]


@njit(cache=True)
def extremes(u, u_n, rows):
    """(max |u|^2, max |u - u^n|^2) over the rows; 0 for none."""
    umax2 = 0.0
    dmax2 = 0.0
    for a in range(rows.size):
        i = rows[a]
        s = 0.0
        t = 0.0
        for d in range(u.shape[1]):
            s += u[i, d] * u[i, d]
            e = u[i, d] - u_n[a, d]
            t += e * e
        umax2 = max(umax2, s)
        dmax2 = max(dmax2, t)
    return umax2, dmax2


@njit(cache=True)
def all_finite(rows, x, u, p) -> bool:
    """No NaN or inf in x, u or p of the rows (the guard's fast path; the message is numpy's)."""
    for a in range(rows.size):
        i = rows[a]
        if not np.isfinite(p[i]):
            return False
        for d in range(x.shape[1]):
            if not (np.isfinite(x[i, d]) and np.isfinite(u[i, d])):
                return False
    return True
