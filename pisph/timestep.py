"""Time-step limits (SPEC 2.3): CFL, viscous (Morris et al. 1997), force, and the body force."""

import math

GROWTH = 1.25  # at most this factor per step: a sudden jump after a quiet phase is what blows up ISPH


def next_dt(tc, dx: float, h: float, umax: float, nu_max: float, amax: float, dt_prev: float,
            body: float = 0.0) -> float:
    """``amax``: the largest acceleration of the last step (Monaghan's force limit); ``body``: |g + f|, the
    applied body acceleration, which limits dt even where the pressure balances it (``gravity_number``)."""
    limits = [tc.dt_max]
    u = max(umax, tc.velocity_scale)
    if u > 0:
        limits.append(tc.cfl * dx / u)
    if nu_max > 0:
        limits.append(tc.viscous_number * h * h / nu_max)
    if amax > 0:
        limits.append(tc.force_number * math.sqrt(h / amax))
    if body > 0:
        limits.append(tc.gravity_number * math.sqrt(h / body))
    dt = min(limits)
    if dt_prev > 0:
        dt = min(dt, GROWTH * dt_prev)
    return dt
