"""Observer-based state feedback: LQR on the exact state, LQG on what the sensors measure.

:class:`ObserverFeedback` is a pytree controller (its matrices are leaves: differentiable, tunable)
for a linear model of the vehicle on rigid track with its track input as states (:mod:`vbi_jax.lqg`
designs one).  The model's state, for one vehicle with ``n_b`` body DOFs and ``m`` wheels, is

    x = [r (n_b), ṙ (n_b), z (m), ż (m)]

(the body DOFs from static equilibrium, the wheels' vertical displacement and velocity), and for an
observer any further states of its model after them (:func:`vbi_jax.lqg.lqg` adds the sensors'
biases); the exact-state feedback reads the first ``2 n_b + 2 m`` columns of ``K``.

* With ``sensors=None`` it reads the exact :class:`~vbi_jax.Kinematics` — ``z`` and ``ż`` are the
  wheels' — and commands ``u = −K x`` (LQR).
* With a :class:`~vbi_jax.Sensors` set it reads the :class:`~vbi_jax.sensors.Measurement`
  ``y = [point_acc, stroke]`` and its load cells' force ``f``, and runs the Kalman predictor of
  python-control's ``dlqe`` at every control update (one sample period ``T``):
  ``x̂ ← A x̂ + B u_prev + L (y − C x̂ − D f)``, then ``u = −K x̂``.  The measurement it reads is one
  sample old (the sensors' default delay), which is what the predictor form assumes.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from .actuator import Actuator, check_actuator
from .pytree import pytree_dataclass
from .sensors import Sensors, check_sensors
from .validate import is_concrete

MATRICES = ("A", "B", "C", "D", "L", "K")


@pytree_dataclass
class ObserverFeedback:
    """``u = −K x̂`` with the Kalman predictor ``(A, B, C, D, L)`` of sample period ``T`` (see the module).

    Attributes:
      A: (n, n) the model's transition over one control period; B: (n, n_u) its input matrix.
      C: (p, n), D: (p, n_u): the measurement ``y = C x + D f`` (p = 2·n_u: accelerations, strokes).
      L: (n, p): the predictor's gain (python-control's ``dlqe``).
      K: (n_u, n): the state-feedback gain [N per state unit].
      actuator: the :class:`~vbi_jax.Actuator` (its period must be ``T``).
      sensors: ``None`` (LQR on the exact state; ``A`` … ``L`` unused) or the :class:`~vbi_jax.Sensors`.
    """

    A: Any
    B: Any
    C: Any
    D: Any
    L: Any
    K: Any
    actuator: Actuator = Actuator()
    sensors: Sensors | None = None

    def __post_init__(self) -> None:
        check_actuator("ObserverFeedback", self.actuator)
        check_sensors("ObserverFeedback", self.sensors)
        if is_concrete((self.A, self.B, self.C, self.D, self.L, self.K)):
            n = np.shape(self.A)[0]
            nu, p = np.shape(self.K)[0], np.shape(self.C)[0]
            want = {"A": (n, n), "B": (n, nu), "C": (p, n), "D": (p, nu), "L": (n, p), "K": (nu, n)}
            for name, shape in want.items():
                if np.shape(getattr(self, name)) != shape:
                    raise ValueError(f"ObserverFeedback.{name} must have shape {shape} (n = {n} states, "
                                     f"{nu} actuators, {p} measurements), got {np.shape(getattr(self, name))}")
                if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                    raise ValueError(f"ObserverFeedback.{name} must be finite")

    @property
    def n_states(self) -> int:
        return int(np.shape(self.A)[0])

    def init(self, ctx):
        dtype = jnp.result_type(ctx.dt, float)
        return jnp.zeros((self.n_states,), dtype), jnp.zeros((ctx.n_actuators,), dtype)

    def command(self, state, kin, ctx):
        if self.sensors is None:  # LQR: the exact state
            x = jnp.concatenate([kin.body_disp, kin.body_vel, kin.wheel_disp, kin.wheel_vel])
            return -self.K[:, :x.shape[0]] @ x, state
        x_hat, u_prev = state
        y = jnp.concatenate([kin.point_acc, kin.stroke])
        x_hat = self.A @ x_hat + self.B @ u_prev + self.L @ (y - self.C @ x_hat - self.D @ kin.force)
        u = -self.K @ x_hat
        return u, (x_hat, self.actuator.saturate(u))
