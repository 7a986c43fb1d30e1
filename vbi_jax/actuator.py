"""The actuator behind an active controller: saturation, first-order lag and the control period.

An :class:`Actuator` is a pytree (its limit and lag are leaves, so they can be differentiated,
vmapped or tuned; the period is static: it sets a whole number of steps).  Every active controller
carries one (``PID(kp, ki, kd, actuator=Actuator(force_limit=1e3, tau=5e-3))``); the simulator
applies it the same way for all of them:

* the controller's demand ``D`` is held between control updates (every ``period``),
* saturated at ``±force_limit``,
* and followed by the force with the exact first-order-lag response over each step,
  ``U(h) = D + (U₀ − D)·exp(−h/τ)`` (``U = D`` without lag).

The defaults reproduce the paper: no limit, no lag, control at every step.

>>> import vbi_jax as vj
>>> a = vj.Actuator(force_limit=1000.0, tau=5e-3)
>>> round(a.bandwidth(1e-4)["bandwidth_hz"], 2)   # the lag's corner 1/(2πτ)
31.83
"""

from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass, static_field
from .validate import check_nonnegative, check_real, check_scalar, is_concrete


@pytree_dataclass
class Actuator:
    """The force an actuator delivers.

    Attributes:
      force_limit: saturation ``|U| ≤ U_max`` [N], > 0, one for every actuator; ``math.inf`` says
        explicitly that there is none; ``None`` (the default): none.
      tau: first-order lag time constant [s], ≥ 0, one for every actuator (0: no lag).
      period: control period [s] (static), a positive whole multiple of the time step, or ``None``:
        the controller acts at every step.
    """

    force_limit: Any = None
    tau: Any = 0.0
    period: float | None = static_field(default=None)

    def __post_init__(self) -> None:
        if self.force_limit is not None:
            check_real("Actuator.force_limit", self.force_limit, lower=0.0, lower_open=True, allow_inf=True)
            check_scalar("Actuator.force_limit", self.force_limit, "one limit [N] for all actuators")
        check_nonnegative("Actuator.tau", self.tau)
        check_scalar("Actuator.tau", self.tau, "one time constant [s] for all actuators")
        if self.period is not None:
            if isinstance(self.period, bool) or not isinstance(self.period, (int, float, np.floating, np.integer)):
                raise ValueError(f"Actuator.period must be a number of seconds or None, got {self.period!r}")
            check_real("Actuator.period", self.period, lower=0.0, lower_open=True)

    def saturate(self, demand):
        """``demand`` (n_u,) [N] clipped at ``±force_limit``."""
        if self.force_limit is None:
            return demand
        return jnp.clip(demand, -self.force_limit, self.force_limit)

    def decay(self, offsets):
        """``exp(−h/τ)`` at the times ``offsets`` (...,) [s] after a step's start (0 without lag)."""
        tau = jnp.asarray(self.tau, jnp.result_type(offsets))
        lagged = tau > 0
        return jnp.where(lagged, jnp.exp(-offsets / jnp.where(lagged, tau, 1.0)), 0.0)

    def bandwidth(self, dt: float) -> dict:
        """The actuator's bandwidth [Hz] at time step ``dt`` [s] (concrete values): the lag's corner
        ``1/(2πτ)`` (``None``: no lag), the control rate's Nyquist frequency ``1/(2·period)`` and the
        smaller of the two (``bandwidth_hz``)."""
        tau = float(self.tau)
        corner = None if tau == 0 else 1.0 / (2 * math.pi * tau)
        nyquist = 1.0 / (2 * (self.period if self.period is not None else float(dt)))
        return {"lag_corner_hz": corner, "control_nyquist_hz": nyquist,
                "bandwidth_hz": nyquist if corner is None else min(corner, nyquist)}


NO_ACTUATOR = Actuator()
"""What a controller without an actuator (``Passive``) runs with: no limit, no lag, every step."""


def actuator_of(controller) -> Actuator:
    """The :class:`Actuator` of ``controller`` (:data:`NO_ACTUATOR` for one without)."""
    actuator = getattr(controller, "actuator", None)
    return NO_ACTUATOR if actuator is None else actuator


def check_actuator(owner: str, actuator) -> None:
    """``actuator`` must be an :class:`Actuator` (``owner`` names the controller in the message)."""
    if not isinstance(actuator, Actuator):
        raise ValueError(f"{owner}.actuator must be a vbi_jax.Actuator, got {type(actuator).__name__}")
    if is_concrete(actuator.force_limit) and actuator.force_limit is not None and np.ndim(actuator.force_limit):
        raise ValueError(f"{owner}.actuator.force_limit must be one scalar limit [N]")
