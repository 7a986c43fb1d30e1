"""Classical fourth-order Runge–Kutta as a function transformer.

``rk4(f)`` turns a vector field ``f(x, t, u) -> ẋ`` into one fixed step
``step(x, t, dt, u_at) -> x_next``, where ``u_at(h)`` is the input at time
``t + h`` inside the step: a constant for a zero-order hold, or the exact
response of a first-order actuator lag.
"""

from __future__ import annotations

from typing import Callable


def rk4(f: Callable) -> Callable:
    """Return the classical RK4 step for ``f``."""

    def step(x, t, dt, u_at, k1=None):
        """One step from ``x`` at ``t``; pass ``k1 = f(x, t, u_at(0))`` if already computed."""
        half = 0.5 * dt
        u_mid = u_at(half)
        if k1 is None:
            k1 = f(x, t, u_at(0.0))
        k2 = f(x + half * k1, t + half, u_mid)
        k3 = f(x + half * k2, t + half, u_mid)
        k4 = f(x + dt * k3, t + dt, u_at(dt))
        return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

    return step
