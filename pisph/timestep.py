"""Time-step limits (SPEC 2.3): CFL, viscous (Morris et al. 1997) and force."""

import math

GROWTH = 1.25  # at most this factor per step: a sudden jump after a quiet phase is what blows up ISPH


def next_dt(tc, dx: float, h: float, umax: float, nu_max: float, amax: float, dt_prev: float) -> float:
    limits = [tc.dt_max]
    u = max(umax, tc.velocity_scale)
    if u > 0:
        limits.append(tc.cfl * dx / u)
    if nu_max > 0:
        limits.append(tc.viscous_number * h * h / nu_max)
    if amax > 0:
        limits.append(tc.force_number * math.sqrt(h / amax))
    dt = min(limits)
    if dt_prev > 0:
        dt = min(dt, GROWTH * dt_prev)
    return dt
