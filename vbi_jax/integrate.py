"""Classical fourth-order Runge–Kutta as a function transformer.

``rk4(f)`` turns a vector field ``f(x, u) -> ẋ`` into one fixed step
``step(x, dt, inputs) -> x_next``.  ``inputs = (u_start, u_mid, u_end)`` are
the stage inputs at the start, middle and end of the step (any pytrees): the
same value three times for a zero-order hold, the exact response of a
first-order actuator lag otherwise, and whatever time-only data the vector
field needs at those instants (the simulator passes the bridge geometry).
"""

from __future__ import annotations

from typing import Callable

RK4_STABILITY_LIMIT = 2.78
"""ω·dt above which classical RK4 is unstable for an undamped oscillator (2√2 ≈ 2.83, with margin)."""


def rk4(f: Callable, with_slope: bool = False) -> Callable:
    """Return the classical RK4 step for ``f(x, u) -> ẋ``; ``with_slope``: the step returns
    ``(x_next, ẋ at the start)`` (the first stage, already evaluated)."""

    def step(x, dt, inputs):
        """One step from ``x``."""
        u_start, u_mid, u_end = inputs
        half = 0.5 * dt
        k1 = f(x, u_start)
        k2 = f(x + half * k1, u_mid)
        k3 = f(x + half * k2, u_mid)
        k4 = f(x + dt * k3, u_end)
        x_next = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return (x_next, k1) if with_slope else x_next

    return step
