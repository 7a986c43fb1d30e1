"""The actuator behind an active controller: saturation, rate limit, lag, control period, bump stop.

An :class:`Actuator` is a pytree (its limits and lag are leaves, so they can be differentiated,
vmapped or tuned; the period and the lag's order are static: they set a whole number of steps and a
state size).  Every active controller carries one (``PID(kp, ki, kd, actuator=Actuator(force_limit=1e3,
tau=5e-3))``); the simulator applies it the same way for all of them:

* the controller's demand ``D`` is held between control updates (every ``period``),
* saturated at ``±force_limit``,
* slew-limited: the lag's input ``D̃`` moves towards the saturated demand by at most
  ``rate_limit · dt`` per time step (a digital rate limiter at the simulation rate; ``None``: none),
* and followed by the force with the exact response of the lag over each step, the input held:
  first order ``U(h) = D̃ + (U₀ − D̃)·e^{−h/τ}``; second order (two such lags in series, critically
  damped) ``u₁(h) = D̃ + (u₁₀ − D̃)·e^{−h/τ}``, ``U(h) = D̃ + (U₀ − D̃ + (u₁₀ − D̃)·h/τ)·e^{−h/τ}``
  (``U = D̃`` without lag).

A :class:`BumpStop` on the actuator is part of the plant: a stiff, damped contact on the actuator's
stroke beyond ``±clearance`` (the rattle space), acting along the actuator's line between the same two
bodies (:mod:`vbi_jax.coupled`); ``Passive`` carries an actuator for it too (unpowered).

The defaults reproduce the paper: no limit, no lag, control at every step, no bump stop.

>>> import vbi_jax as vj
>>> a = vj.Actuator(force_limit=1000.0, tau=5e-3)
>>> round(a.bandwidth(1e-4)["bandwidth_hz"], 2)   # the lag's corner 1/(2πτ)
31.83
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass, static_field
from .validate import NONNEGATIVE, POSITIVE, Range, check_ranges, check_real, check_scalar, is_concrete

LIMIT = Range(lower=0.0, lower_open=True, allow_inf=True)
"""A limit: > 0, or +inf (none)."""


@pytree_dataclass
class BumpStop:
    """A stiff, damped contact on each actuator's stroke ``s`` beyond ``±clearance``.

    The force along the actuator's line is ``−k·(|s| − s₀)₊·sgn(s) − c·ṡ·[|s| > s₀]`` (it pushes the
    stroke back inside; a spring only while in contact, so an undamped stop conserves energy).

    Attributes:
      clearance: ``s₀`` [m] > 0, the stroke from static equilibrium at which contact begins.
      stiffness: ``k`` [N/m] > 0 while in contact (default 2·10⁶: about 20× the paper's primary
        spring, a rubber stop).
      damping: ``c`` [N·s/m] ≥ 0 while in contact.
    """

    clearance: Any
    stiffness: Any = 2.0e6
    damping: Any = 2.0e3

    RANGES = {"clearance": POSITIVE, "stiffness": POSITIVE, "damping": NONNEGATIVE}

    def __post_init__(self) -> None:
        check_ranges(self)
        check_scalar("BumpStop.clearance", self.clearance, "one stroke limit [m] for all actuators")
        check_scalar("BumpStop.stiffness", self.stiffness, "one stiffness [N/m] for all actuators")
        check_scalar("BumpStop.damping", self.damping, "one damping [N·s/m] for all actuators")

    def force(self, stroke, rate):
        """The stop's force (n_u,) [N] along each actuator's line at ``stroke`` [m] and ``rate`` [m/s]."""
        excess = jnp.abs(stroke) - self.clearance
        contact = excess > 0
        spring = jnp.where(contact, excess, 0.0) * jnp.sign(stroke)
        return -self.stiffness * spring - self.damping * jnp.where(contact, rate, 0.0)

    def in_contact(self, stroke):
        """1.0 where ``|stroke| > clearance``, else 0.0 (same shape)."""
        return (jnp.abs(stroke) > self.clearance).astype(jnp.result_type(stroke, float))


LAG_ORDERS = (1, 2)


class ActuatorState(NamedTuple):
    """What an actuator carries from step to step (each (n_u,) [N]): the force ``U``, the inner lag's
    output ``u₁`` (second order; else ``None``) and the slew-limited input ``D̃`` (with a rate limit;
    else ``None``)."""

    force: Any
    inner: Any
    slewed: Any


@pytree_dataclass
class Actuator:
    """The force an actuator delivers.

    Attributes:
      force_limit: saturation ``|U| ≤ U_max`` [N], > 0, one for every actuator; ``math.inf`` says
        explicitly that there is none; ``None`` (the default): none.
      tau: lag time constant [s], ≥ 0, one for every actuator (0: no lag); each of the two stages'
        for a second-order lag.
      period: control period [s] (static), a positive whole multiple of the time step, or ``None``:
        the controller acts at every step.
      rate_limit: the largest rate of change of the lag's input [N/s], > 0; ``None``: none.
      bump_stop: a :class:`BumpStop` on the actuator's stroke, or ``None``.
      order: the lag's order (static): 1, or 2 (two lags ``τ`` in series: −3 dB at
        ``√(√2 − 1)/(2πτ) ≈ 0.644/(2πτ)``, −12 dB/octave beyond).
    """

    force_limit: Any = None
    tau: Any = 0.0
    period: float | None = static_field(default=None)
    rate_limit: Any = None
    bump_stop: BumpStop | None = None
    order: int = static_field(default=1)

    RANGES = {"force_limit": LIMIT, "tau": NONNEGATIVE, "rate_limit": LIMIT}

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.force_limit is not None:
            check_scalar("Actuator.force_limit", self.force_limit, "one limit [N] for all actuators")
        check_scalar("Actuator.tau", self.tau, "one time constant [s] for all actuators")
        if self.period is not None:
            if isinstance(self.period, bool) or not isinstance(self.period, (int, float, np.floating, np.integer)):
                raise ValueError(f"Actuator.period must be a number of seconds or None, got {self.period!r}")
            check_real("Actuator.period", self.period, lower=0.0, lower_open=True)
        if self.rate_limit is not None:
            check_scalar("Actuator.rate_limit", self.rate_limit, "one rate limit [N/s] for all actuators")
        if self.bump_stop is not None and not isinstance(self.bump_stop, BumpStop):
            raise ValueError(f"Actuator.bump_stop must be a vbi_jax.BumpStop or None, got {type(self.bump_stop).__name__}")
        if self.order not in LAG_ORDERS or isinstance(self.order, bool):
            raise ValueError(f"Actuator.order must be 1 or 2 (the lag's order), got {self.order!r}")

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

    def ramp(self, offsets):
        """``(h/τ)·exp(−h/τ)`` at ``offsets`` (...,) [s]: the second-order lag's coupling term (0 without lag)."""
        tau = jnp.asarray(self.tau, jnp.result_type(offsets))
        lagged = tau > 0
        scaled = offsets / jnp.where(lagged, tau, 1.0)
        return jnp.where(lagged, scaled * jnp.exp(-scaled), 0.0)

    def init(self, n: int, dtype) -> ActuatorState:
        """At rest: no force on any of the ``n`` actuators."""
        zero = jnp.zeros((n,), dtype)
        return ActuatorState(zero, zero if self.order == 2 else None, None if self.rate_limit is None else zero)

    def pack(self, state: ActuatorState):
        """``state`` as one vector ``[force, inner?, slewed?]`` (the time loop carries it, with the sensors'
        state after it, in one buffer)."""
        return jnp.concatenate([part for part in state if part is not None])

    def unpack(self, flat) -> ActuatorState:
        """The inverse of :meth:`pack`."""
        parts = jnp.split(flat, 1 + (self.order == 2) + (self.rate_limit is not None))
        inner = parts[1] if self.order == 2 else None
        return ActuatorState(parts[0], inner, parts[-1] if self.rate_limit is not None else None)

    def respond(self, state: ActuatorState, demand, offsets, dt):
        """The force at the step's stage instants and the state at its end.

        ``state`` at the step's start; ``demand`` (n_u,) [N] the held, unsaturated demand; ``offsets``
        (3,) [s] the stage instants ``0, dt/2, dt`` after the start.  Returns ``(forces (3, n_u) [N],
        state after dt)``.
        """
        target = self.saturate(demand)
        slewed = None
        if self.rate_limit is not None:
            step = self.rate_limit * dt
            target = slewed = state.slewed + jnp.clip(target - state.slewed, -step, step)
        decay = self.decay(offsets)
        if self.order == 1:
            forces = [target + (state.force - target) * decay[i] for i in range(3)]
            return forces, ActuatorState(forces[2], None, slewed)
        ramp = self.ramp(offsets)
        e_inner, e_outer = state.inner - target, state.force - target
        forces = [target + e_outer * decay[i] + e_inner * ramp[i] for i in range(3)]
        return forces, ActuatorState(forces[2], target + e_inner * decay[2], slewed)

    def bandwidth(self, dt: float) -> dict:
        """The actuator's bandwidth [Hz] at time step ``dt`` [s] (concrete values): the lag's −3 dB
        frequency (``1/(2πτ)`` first order, ``0.644/(2πτ)`` second; ``None``: no lag), the control rate's Nyquist frequency ``1/(2·period)`` and the
        smaller of the two (``bandwidth_hz``)."""
        tau = float(self.tau)
        stages = 1.0 if self.order == 1 else math.sqrt(math.sqrt(2.0) - 1.0)  # −3 dB of n equal lags in series
        corner = None if tau == 0 else stages / (2 * math.pi * tau)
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
